"""The simulator's input filter: which stylus poses are stepped, and when it re-anchors.

A pose is dropped when it is not a finite (3,) position, or when it jumped: further from the
last accepted pose than `max_jump` [m], or than `max_speed` [m/s] allows since that pose's
time (after a burst of lost poses the stylus is where the hand took it). A jump that
`reanchor_after` poses in a row confirm (each within `max_jump` of the one before) is where
the stylus now is (a re-homed device, a gap in a bag): the filter re-anchors there.

It also keeps whether a contact may start (`armed`): not after a re-anchor or a reset from
outside, until the tip has been outside the tissue, so that a stylus re-appearing inside it
does not grab it at depth. All of its state is set in `reset`.
"""
import math

import numpy as np

DROPPED, JUMPED, ACCEPTED, REANCHORED = 'dropped', 'jumped', 'accepted', 'reanchored'


class InputFilter:
    """Decides, pose by pose, what the simulator steps (see the module docstring)."""

    def __init__(self, *, max_jump=0.05, max_speed=5.0, reanchor_after=3):
        self.max_jump = float(max_jump)
        self.max_speed = float(max_speed)
        self.reanchor_after = int(reanchor_after)
        self.reset()

    def reset(self, *, armed=True):
        """Forget every pose seen; `armed` is whether a contact may start at once."""
        self.last_tip = None       # (x, y, z) of the last accepted pose [m]
        self.last_time = None      # its time [s], or None
        self.jump = None           # (x, y, z, count): the place a run of jumps agrees on
        self.armed = armed

    def accept(self, tip, t=None, *, reanchor=False):
        """(verdict, tip as a (3,) float array): DROPPED (not a finite (3,) position), JUMPED
        (dropped as a jump), ACCEPTED, or REANCHORED (the filter re-anchored first: when
        told to, or when jumps confirmed it). `t` is the pose's time
        [s], None for one step after the last."""
        tip = np.asarray(tip, dtype=np.float64)
        if tip.shape != (3,):
            return DROPPED, tip
        # Checks on plain floats: numpy's per-call overhead on 3-vectors costs more than
        # the arithmetic.
        x, y, z = float(tip[0]), float(tip[1]), float(tip[2])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return DROPPED, tip
        verdict = ACCEPTED
        if reanchor:
            self.reset(armed=False)
            verdict = REANCHORED
        elif self._jumped(x, y, z, t):
            if not self._confirms_jump(x, y, z):
                return JUMPED, tip
            self.reset(armed=False)
            verdict = REANCHORED
        self.jump = None
        self.last_tip = (x, y, z)
        self.last_time = t
        return verdict, tip

    def _jumped(self, x, y, z, t):
        """True when (x, y, z) at time t is further from the last accepted tip than
        `max_jump`, or than `max_speed` allows since then."""
        last = self.last_tip
        if last is None:
            return False
        allowed = self.max_jump
        if t is not None and self.last_time is not None:
            allowed = max(allowed, self.max_speed * (t - self.last_time))
        return max(abs(x - last[0]), abs(y - last[1]), abs(z - last[2])) > allowed

    def _confirms_jump(self, x, y, z):
        """Count a jumped pose; True when `reanchor_after` in a row agree on one place."""
        j = self.jump
        if j is not None and max(abs(x - j[0]), abs(y - j[1]), abs(z - j[2])) <= self.max_jump:
            self.jump = (x, y, z, j[3] + 1)
        else:
            self.jump = (x, y, z, 1)
        return self.jump[3] >= self.reanchor_after
