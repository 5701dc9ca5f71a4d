"""Bag replay stylus: plays stylus/pose from a rosbag2 file at the recorded pace."""
import numpy as np

from hapticsub_ros.recording.bags import read_poses
from hapticsub_ros.core.errors import InputError
from hapticsub_ros.devices.base import StylusSample

PACES = ('sequence', 'clock')


class BagStylus:
    """A StylusBackend replaying recorded poses, paced by their log times / `rate`.

    pace='sequence' (the default, for regression replays): every recorded pose comes out
    once, in order, at most one per read and never before its (scaled) recorded time; a late
    read makes the replay lag instead of skipping poses, so a simulation stepping once per
    pose sees exactly the recorded sequence.
    pace='clock' (a live device's behaviour): each read gives the latest pose whose time has
    come; poses between two late reads are skipped.
    """

    def __init__(self, path, *, rate=1.0, topic='stylus/pose', pace='sequence'):
        if not rate > 0:
            raise InputError(f'rate must be > 0, got {rate}')
        if pace not in PACES:
            raise InputError(f"pace must be one of {', '.join(PACES)}, got {pace!r}")
        self.log_ns, _stamps, self.positions = read_poses(path, topic)
        if len(self.log_ns) == 0:
            raise InputError(f'{path}: topic {topic!r} holds no poses')
        self.offsets = self.log_ns - self.log_ns[0]
        self.rate = float(rate)
        self.pace = pace
        self._t0 = None
        self.index = -1  # the recorded pose played last
        self._done = False
        self._last_read_ns = None
        self.forces = []

    def read(self, now_ns):
        """The next pose due (see the class doc); None if none is due or once played out."""
        if self._t0 is None:
            self._t0 = now_ns
        elapsed = (now_ns - self._t0) * self.rate
        last = len(self.offsets) - 1
        if self.pace == 'sequence':
            if self.index >= last:
                self._done = self._done or now_ns - self._last_read_ns > 1e7
                return None
            k = self.index + 1
            if self.offsets[k] > elapsed:
                return None
            self._last_read_ns = now_ns
        else:
            k = int(np.searchsorted(self.offsets, elapsed, side='right')) - 1
            if k >= last and elapsed > self.offsets[-1] + 1e7:
                self._done = True
                return None
            if k < 0 or k == self.index:
                return None
        self.index = k
        return StylusSample(now_ns, self.positions[k].copy())

    def command_force(self, force):
        """Forces are not rendered on a replay."""
        self.forces.append(np.asarray(force, dtype=np.float64))
        del self.forces[:-1000]

    def finished(self):
        """True once every recorded pose has been played."""
        return self._done

    def close(self):
        """Nothing to release."""
