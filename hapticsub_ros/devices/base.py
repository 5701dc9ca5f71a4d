"""The stylus backend protocol: the hardware side knows nothing of ROS."""
from dataclasses import dataclass, field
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
    """

    def __init__(self, *, max_force=10.0, timeout_s=0.05, ramp_s=0.1, max_rate=2000.0):
        self.max_force = float(max_force)
        self.timeout_ns = int(timeout_s * 1e9)
        self.ramp_ns = max(1, int(ramp_s * 1e9))
        self.max_rate = float(max_rate)
        self.target = np.zeros(3)
        self.output = np.zeros(3)
        self.last_wrench_ns = None
        self.last_update_ns = None
        self.stale_since_ns = None
        self.stale_from = np.zeros(3)
        self.clamped = 0
        self.dropped = 0

    def set_wrench(self, force, now_ns):
        """A new wrench from the simulation; non-finite ones are dropped and counted."""
        force = np.asarray(force, dtype=np.float64)
        if force.shape != (3,) or not np.isfinite(force).all():
            self.dropped += 1
            return
        norm = float(np.linalg.norm(force))
        if norm > self.max_force:
            force = force * (self.max_force / norm)
            self.clamped += 1
        self.target = force
        self.last_wrench_ns = now_ns
        self.stale_since_ns = None

    def update(self, now_ns):
        """The force to command at `now_ns` [N]."""
        fresh = self.last_wrench_ns is not None and now_ns - self.last_wrench_ns <= \
            self.timeout_ns
        if fresh:
            goal = self.target
        else:
            if self.stale_since_ns is None:
                self.stale_since_ns = now_ns
                self.stale_from = self.output.copy()
            frac = max(0.0, 1.0 - (now_ns - self.stale_since_ns) / self.ramp_ns)
            goal = self.stale_from * frac
        if self.last_update_ns is not None:
            dt = max(0.0, (now_ns - self.last_update_ns) * 1e-9)
            step = goal - self.output
            limit = self.max_rate * dt
            norm = float(np.linalg.norm(step))
            if norm > limit > 0.0:
                step = step * (limit / norm)
            elif limit == 0.0:
                step = np.zeros(3)
            self.output = self.output + step
        else:
            self.output = np.zeros(3)
        if not fresh and frac == 0.0:
            self.output = np.zeros(3)
        self.last_update_ns = now_ns
        return self.output
