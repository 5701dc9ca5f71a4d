"""Bag replay stylus: plays stylus/pose from a rosbag2 file at the recorded pace."""
import numpy as np

from hapticsub_ros.bags import read_poses
from hapticsub_ros.devices.base import StylusSample


class BagStylus:
    """A StylusBackend replaying recorded poses, paced by their log times / `rate`."""

    def __init__(self, path, *, rate=1.0, topic='stylus/pose'):
        if not rate > 0:
            raise ValueError(f'rate must be > 0, got {rate}')
        self.log_ns, _stamps, self.positions = read_poses(path, topic)
        if len(self.log_ns) == 0:
            raise ValueError(f'{path}: topic {topic!r} holds no poses')
        self.offsets = self.log_ns - self.log_ns[0]
        self.rate = float(rate)
        self._t0 = None
        self._index = -1
        self._done = False
        self.forces = []

    def read(self, now_ns):
        """The latest recorded pose whose (scaled) time has come; None once played out."""
        if self._t0 is None:
            self._t0 = now_ns
        elapsed = (now_ns - self._t0) * self.rate
        k = int(np.searchsorted(self.offsets, elapsed, side='right')) - 1
        if k >= len(self.offsets) - 1 and elapsed > self.offsets[-1] + 1e7:
            self._done = True
            return None
        if k < 0 or k == self._index:
            return None
        self._index = k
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
