"""Running statistics for diagnostics: rates, percentiles, counters (no ROS)."""
import collections
import os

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


OK, WARN, ERROR = 0, 1, 2   # diagnostic_msgs/DiagnosticStatus levels


def health(*, pose_rate_hz=None, expected_hz=None, missed=0, steps=0, wrench_stale=False,
           stall_ms=0.0, deaf=''):
    """(level, message) of one diagnostics period (the last second) from real thresholds.

    - pose rate below 90% of the expected rate: WARN (below 50%: ERROR); a NaN or absent
      rate (nothing to compare yet) is no verdict;
    - more than 1% of the period's steps missed their deadline: WARN;
    - the wrench is stale (the force is ramping to zero or held at zero): WARN;
    - the loop stalled for more than 100 ms: ERROR;
    - `deaf` (the device driver's reason, nodes/deaf_watch.py, while it rebuilds or just
      rebuilt its participant): ERROR.
    """
    level, reasons = OK, []
    if pose_rate_hz is not None and expected_hz and pose_rate_hz == pose_rate_hz:
        if pose_rate_hz < 0.9 * expected_hz:
            level = max(level, ERROR if pose_rate_hz < 0.5 * expected_hz else WARN)
            reasons.append(f'pose rate {pose_rate_hz:.0f} Hz < 90% of {expected_hz:.0f} Hz')
    if steps and missed > 0.01 * steps:
        level = max(level, WARN)
        reasons.append(f'{missed} of {steps} steps missed their deadline')
    if wrench_stale:
        level = max(level, WARN)
        reasons.append('wrench stale: force ramped to zero')
    if stall_ms > 100.0:
        level = max(level, ERROR)
        reasons.append(f'loop stalled for {stall_ms:.0f} ms')
    if deaf:
        level = max(level, ERROR)
        reasons.append(f'deaf, participant recreated: {deaf}')
    return level, '; '.join(reasons) or 'ok'


class RoundTrips:
    """Pose-to-wrench round trips [us]: when each pose (by its stamp) was sent, and the time
    until the wrench carrying that stamp came back.

    At most `pending` unanswered stamps are kept (a lost answer never grows the table);
    percentiles are over the last `window` round trips (a percentile of more would stall a
    1 kHz loop for milliseconds), and with `keep_all` every one is kept for a stats file.
    """

    def __init__(self, *, window=1000, pending=2000, keep_all=False):
        self.pending = int(pending)
        self.sent_ns = {}
        self.window = Window(size=window)
        self.all = [] if keep_all else None

    def sent(self, stamp, now_ns):
        """The pose stamped `stamp` left at `now_ns` (a monotonic clock)."""
        self.sent_ns[stamp] = now_ns
        if len(self.sent_ns) > self.pending:
            self.sent_ns.pop(next(iter(self.sent_ns)))

    def answered(self, stamp, now_ns):
        """A wrench stamped `stamp` arrived at `now_ns`: its round trip [us], or None for a
        stamp not (or no longer) pending."""
        sent = self.sent_ns.pop(stamp, None)
        if sent is None:
            return None
        rtt = (now_ns - sent) * 1e-3
        self.window.add(rtt)
        if self.all is not None:
            self.all.append(rtt)
        return rtt

    @property
    def count(self):
        """Round trips measured so far."""
        return self.window.count

    def percentile(self, q):
        """The q-th percentile of the last `window` round trips [us] (NaN before any)."""
        return self.window.percentile(q)


class SchedStat:
    """The calling thread's kernel scheduler counters (/proc/thread-self/schedstat): ns on a
    CPU, ns runnable but waiting for one. About 2 us a read; (0, 0) where there is none."""

    def __init__(self):
        try:
            self.fd = os.open('/proc/thread-self/schedstat', os.O_RDONLY)
        except OSError:
            self.fd = None

    def read(self):
        if self.fd is None:
            return (0, 0)
        fields = os.pread(self.fd, 64, 0).split()
        return (int(fields[0]), int(fields[1]))


class StallCauses:
    """Where the time of each stall went [ms], from the schedstat before and after it:
    `running` (the thread's own work, the garbage collector included), `runqueue` (runnable
    but the CPUs were taken: the machine's load), `blocked` (neither: a lock such as the
    GIL held by another thread, or a system call). Totals, and the `keep` longest stalls."""

    def __init__(self, keep=10):
        self.sums = {'running': 0.0, 'runqueue': 0.0, 'blocked': 0.0}
        self.worst, self.keep = [], keep

    def add(self, gap_ns, now, before):
        running = (now[0] - before[0]) * 1e-6
        runqueue = (now[1] - before[1]) * 1e-6
        parts = {'gap': gap_ns * 1e-6, 'running': running, 'runqueue': runqueue,
                 'blocked': max(0.0, gap_ns * 1e-6 - running - runqueue)}
        for key in self.sums:
            self.sums[key] += parts[key]
        self.worst = sorted(self.worst + [{k: round(v, 1) for k, v in parts.items()}],
                            key=lambda p: -p['gap'])[:self.keep]

    def totals(self):
        return {k: round(v, 1) for k, v in self.sums.items()}
