"""Running statistics for diagnostics: rates, percentiles, counters (no ROS)."""
import collections

import numpy as np

# np.percentile imports a part of numpy on its first call (17 ms measured): pay that at
# import, not in the first diagnostics tick, which runs between two haptic steps.
np.percentile(np.zeros(1), 50)


class Window:
    """The last `size` samples of a quantity, with percentiles."""

    def __init__(self, size=5000):
        self.values = collections.deque(maxlen=size)
        self.count = 0

    def add(self, value):
        self.values.append(float(value))
        self.count += 1

    def percentile(self, q):
        """The q-th percentile of the window (NaN when empty)."""
        return float(np.percentile(self.values, q)) if self.values else float('nan')


class RateMeter:
    """Events per second over the time since the last `rate()` call."""

    def __init__(self):
        self.count = 0
        self._last_count = 0
        self._last_ns = None

    def tick(self):
        self.count += 1

    def rate(self, now_ns):
        """Rate since the previous call [Hz]."""
        if self._last_ns is None:
            self._last_ns, self._last_count = now_ns, self.count
            return float('nan')
        dt = (now_ns - self._last_ns) * 1e-9
        r = (self.count - self._last_count) / dt if dt > 0 else float('nan')
        self._last_ns, self._last_count = now_ns, self.count
        return r
