"""The stylus backend protocol: the hardware side knows nothing of ROS."""
from dataclasses import dataclass, field
import math
from typing import Protocol

import numpy as np


@dataclass
class StylusSample:
    """One stylus reading in stylus_base.

    Attributes
    ----------
    stamp_ns : int
        Time of the reading [ns] (monotonic for scripted backends, recorded for bags).
    position : (3,) float64
        Tip position [m].
    orientation : (4,) float64
        Orientation quaternion (x, y, z, w).
    buttons : tuple of int
        Button states, 1 pressed.
    """

    stamp_ns: int
    position: np.ndarray
    orientation: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    buttons: tuple = (0, 0)


def finite(position):
    """True when the three coordinates of `position` are finite (a device sample to use)."""
    return math.isfinite(position[0]) and math.isfinite(position[1]) and \
        math.isfinite(position[2])


def blended(goal, held, elapsed_ns, ramp_ns):
    """The force [N] going linearly from `held` to `goal` over `ramp_ns`, `elapsed_ns` into
    the ramp; None once the ramp is over (the goal holds from then on)."""
    w = elapsed_ns / ramp_ns
    if w >= 1.0:
        return None
    w = max(0.0, w)
    return (w * goal[0] + (1.0 - w) * held[0], w * goal[1] + (1.0 - w) * held[1],
            w * goal[2] + (1.0 - w) * held[2])


class StylusBackend(Protocol):
    """What the device driver needs from a backend."""

    def read(self, now_ns: int) -> StylusSample | None:
        """The sample for time `now_ns`, or None when the backend has nothing (yet/any more)."""

    def command_force(self, force: np.ndarray) -> None:
        """Render `force` (3,) [N] in stylus_base on the device (clamped by the driver)."""

    def finished(self) -> bool:
        """True when a finite input (script, bag) has been played out."""

    def close(self) -> None:
        """Release the device (zero force first)."""


class ForceCommand:
    """Force sent to a hand: clamped, rate-limited, and ramped to zero when stale.

    Parameters
    ----------
    max_force : float
        Magnitude clamp [N].
    timeout_s : float
        A wrench older than this is stale [s]; the commanded force then ramps to zero.
    ramp_s : float
        Duration of the ramp from the last force to zero [s].
    max_rate : float
        Largest change of the commanded force per second [N/s] (limits jolts).

    All times are one monotonic clock's [ns] (the force loop's: devices/force_process.py).
    """

    def __init__(self, *, max_force=10.0, timeout_s=0.05, ramp_s=0.1, max_rate=2000.0):
        self.max_force = float(max_force)
        self.timeout_ns = int(timeout_s * 1e9)
        self.ramp_ns = max(1, int(ramp_s * 1e9))
        self.max_rate = float(max_rate)
        self.output = np.zeros(3)
        self.last_wrench_ns = None
        self.valid_ns = 0          # the last input's own validity [ns]; 0: the timeout's
        self.last_update_ns = None
        self.stale_since_ns = None
        self._target = (0.0, 0.0, 0.0)
        self._out = (0.0, 0.0, 0.0)
        self._stale_from = (0.0, 0.0, 0.0)
        self.clamped = 0
        self.dropped = 0
        self.enabled = True
        self._enabled_at = None    # (time [ns], force then): an enable, ramped in

    def configure(self, *, max_force=None, timeout_s=None, ramp_s=None):
        """Change the clamp [N], the stale timeout [s] or the ramp [s] while running. A
        lower clamp applies to the force being commanded at the next `update`, not only to
        the next wrench."""
        if max_force is not None:
            self.max_force = float(max_force)
            self._target = self._clamp(*self._target, count=False)
        if timeout_s is not None:
            self.timeout_ns = int(timeout_s * 1e9)
        if ramp_s is not None:
            self.ramp_ns = max(1, int(ramp_s * 1e9))

    def set_enabled(self, enabled, now_ns):
        """Disabled, the force ramps to zero over the ramp time and stays there, whatever
        the wrenches say, until enabled again; then it goes from the force it commanded to
        the one the wrenches ask for linearly over the ramp time, never as a step."""
        if self.enabled and not enabled:
            self.stale_since_ns = now_ns
            self._stale_from = self._out
            self._enabled_at = None
        elif enabled and not self.enabled:
            self._enabled_at = (None, None)      # from the first fresh tick on
        self.enabled = bool(enabled)

    def _clamp(self, fx, fy, fz, *, count=True):
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        if norm > self.max_force:
            k = self.max_force / norm
            fx, fy, fz = fx * k, fy * k, fz * k
            self.clamped += count
        return fx, fy, fz

    def set_wrench(self, force, now_ns):
        """A new wrench from the simulation; non-finite ones are dropped and counted."""
        if self.set_target(force):
            self.fresh(now_ns)

    def set_target(self, force):
        """The force to follow, without making it fresh (the local force model sets one
        every tick; its age is the model's, `fresh`). False when non-finite (dropped and
        counted)."""
        fx, fy, fz = (float(v) for v in force)
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
            self.dropped += 1
            return False
        self._target = self._clamp(fx, fy, fz)
        return True

    def fresh(self, now_ns, valid_for_s=0.0):
        """New input from the simulation arrived at `now_ns` (it ends a stale ramp). It is
        stale after the timeout, or after `valid_for_s` when that is shorter (0: no
        limit of its own)."""
        self.last_wrench_ns = now_ns
        self.valid_ns = int(valid_for_s * 1e9)
        if self.enabled:
            self.stale_since_ns = None

    def update(self, now_ns):
        """The force to command at `now_ns` [N] (plain floats: this runs at 1 kHz)."""
        window = min(self.timeout_ns, self.valid_ns) if self.valid_ns > 0 else self.timeout_ns
        # An input stamped more than a window after now came from another clock (the
        # loop's is monotonic, its arrivals too: microseconds apart at most): not fresh.
        fresh = self.enabled and self.last_wrench_ns is not None and \
            -window <= now_ns - self.last_wrench_ns <= window
        out = self._out
        if fresh:
            goal = self._target
            if self._enabled_at is not None:
                goal = self._ramped_in(goal, now_ns)
        else:
            if self.stale_since_ns is None:
                self.stale_since_ns = now_ns
                self._stale_from = out
            frac = max(0.0, 1.0 - (now_ns - self.stale_since_ns) / self.ramp_ns)
            goal = tuple(v * frac for v in self._stale_from)
            if frac == 0.0:
                out = goal = (0.0, 0.0, 0.0)
        if self.last_update_ns is None:
            out = (0.0, 0.0, 0.0)
        else:
            limit = self.max_rate * max(0.0, (now_ns - self.last_update_ns) * 1e-9)
            sx, sy, sz = goal[0] - out[0], goal[1] - out[1], goal[2] - out[2]
            norm = math.sqrt(sx * sx + sy * sy + sz * sz)
            if norm > limit:
                k = limit / norm
                sx, sy, sz = sx * k, sy * k, sz * k
            out = (out[0] + sx, out[1] + sy, out[2] + sz)
        # The clamp holds at once, also after it was lowered at run time: never more force
        # than max_force, rate limit or not (a lower force is never the unsafe direction).
        out = self._clamp(*out, count=False)
        self._out = out
        self.last_update_ns = now_ns
        self.output = np.array(out)
        return self.output

    def _ramped_in(self, goal, now_ns):
        """`goal` blended, over the ramp time, from the force commanded at the first fresh
        tick after force was enabled."""
        start, held = self._enabled_at
        if start is None:
            start, held = now_ns, self._out
            self._enabled_at = (start, held)
        out = blended(goal, held, now_ns - start, self.ramp_ns)
        if out is None:
            self._enabled_at = None
            return goal
        return out
