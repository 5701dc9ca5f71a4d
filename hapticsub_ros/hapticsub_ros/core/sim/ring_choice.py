"""Rings chosen from depth (`rings: auto`): the paper's future work, "make the number of
rings depend on the ratio between contact node displacement and average polygon size".

The reach of a contact is r = (x + R) / L: its depth x below the coarse rest surface and the
tool's radius R (0 for the point), over the coarse element size L. The ring count is 1
while r < RISE[0], 2 while r < RISE[1], else MAX_RINGS: a deeper press, or a larger tool,
deforms a wider part of the surface, which a wider subdivided area follows. A count rises
as soon as r passes its threshold and falls only once r is HYSTERESIS below it, so that a
press held near a threshold does not switch back and forth (each switch is a configuration
switch: a state transfer, core/sim/configurations.py). Every count has its calibrated table,
so the force does not depend on which one is chosen (within the tables' 0.5%).
"""

#: The `rings` value that asks for the choice (declared with the other choices).
from hapticsub_ros.core.choices import AUTO_RINGS as AUTO  # noqa: F401

MAX_RINGS = 3
#: Reach (x + R) / L at which 2 and then 3 rings are taken.
RISE = (0.3, 0.6)
#: How far below its threshold the reach must fall before a count falls [reach].
HYSTERESIS = 0.05


class RingChooser:
    """The ring count of a contact from its reach, with hysteresis (`choose`)."""

    def __init__(self, radius_over_l=0.0, *, rise=RISE, hysteresis=HYSTERESIS):
        self.radius_over_l = float(radius_over_l)
        self.rise, self.hysteresis = tuple(rise), float(hysteresis)
        self._two, self._three = (float(t) for t in self.rise)
        self.rings = 0         # 0 between contacts

    def choose(self, x_over_l):
        """The ring count for a contact at depth x / L (updates the current one). Plain
        comparisons: it runs every haptic step (a sum over a generator cost 2 us)."""
        reach = (x_over_l if x_over_l > 0.0 else 0.0) + self.radius_over_l
        rings = 3 if reach >= self._three else 2 if reach >= self._two else 1
        if rings < self.rings:
            # Fall only as far as the reach has gone HYSTERESIS below the thresholds.
            held = reach + self.hysteresis
            kept = 3 if held >= self._three else 2 if held >= self._two else 1
            rings = min(max(rings, kept), self.rings)
        self.rings = rings
        return rings

    def follow(self, tracker, tip, element_size):
        """The count for the contact `tracker` (contacts.ContactTracker) holds at `tip`
        (its depth over `element_size` [m]); reset when there is none."""
        if tracker.node < 0:
            self.reset()
            return self.rings or MAX_RINGS
        return self.choose(tracker.depth(tracker.node, tip) / element_size)

    def reset(self):
        """The contact ended: the next one starts from its own reach."""
        self.rings = 0
