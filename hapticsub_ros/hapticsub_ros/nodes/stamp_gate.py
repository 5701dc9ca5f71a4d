"""Poses in stamp order: which stamped poses the simulation node steps."""


class StampGate:
    """Poses in stamp order: a stamp not after the last admitted one, or (with `max_age_ns`
    > 0) older than that when it arrives, is refused and counted in `refused`.

    Absolute age needs the two hosts' clocks in sync (chrony/PTP), so it is off by default;
    out-of-order and repeated stamps are always refused (never integrated).
    """

    def __init__(self, max_age_ns=0):
        self.max_age_ns = int(max_age_ns)
        self.last = -1
        self.refused = 0

    def admit(self, stamp_ns, now_ns=0):
        """True for a pose to step; `now_ns` is read only when `max_age_ns` is set."""
        if stamp_ns <= self.last or (self.max_age_ns and now_ns - stamp_ns > self.max_age_ns):
            self.refused += 1
            return False
        self.last = stamp_ns
        return True
