"""The calibration's progress: where it is (ring count, depth, node), how much is done, and
the time left.

On a terminal it is one bar redrawn in place (stderr); in a log (no TTY, a ROS node) it is
a line every LOG_EVERY_S seconds through the job's `log`. Work is counted in press solves
(one depth of one ring count at one node); the time left is the time per solve so far
times the solves left.
"""
import sys
import time

LOG_EVERY_S = 3.0     # a log line at most this often
DRAW_EVERY_S = 0.1    # the bar redrawn at most this often
BAR_WIDTH = 28


class Interrupted(KeyboardInterrupt):
    """Progress.cancelled said stop (handled as a Ctrl-C: nothing is written)."""


def _duration(seconds):
    if seconds < 60.0:
        return f'{seconds:.0f} s'
    return f'{int(seconds // 60)} min {int(seconds % 60):02d} s'


class Progress:
    """Progress of one calibration.

    Parameters
    ----------
    log : callable
        Where log lines go (print, a ROS logger's info).
    bar : bool or None
        Draw a bar on `stream` (default: when `stream` is a terminal and `log` is print).
    clock : callable
        Seconds, monotonic (tests pass their own).
    cancelled : callable or None
        Asked at every step: True raises Interrupted (a ROS node's Ctrl-C, which rclpy's
        executor does not raise inside a callback).
    """

    def __init__(self, log=print, *, bar=None, stream=None, clock=time.monotonic,
                 cancelled=None):
        self.cancelled = cancelled
        self.log = log
        self.stream = sys.stderr if stream is None else stream
        if bar is None:
            bar = log is print and hasattr(self.stream, 'isatty') and self.stream.isatty()
        self.bar = bool(bar)
        self.clock = clock
        self.total = 0.0
        self.done = 0.0
        self.where = ''
        self.start = clock()
        self._last_log = self.start
        self._last_draw = 0.0
        self._drawn = False

    def plan(self, solves):
        """Add `solves` to the work planned."""
        self.total += float(solves)

    def advance(self, solves, where=None):
        """`solves` more done; `where` says what is being solved now."""
        if self.cancelled is not None and self.cancelled():
            raise Interrupted('the calibration was interrupted')
        self.done = min(self.total, self.done + float(solves))
        if where:
            self.where = where
        now = self.clock()
        if self.bar:
            if now - self._last_draw >= DRAW_EVERY_S:
                self._draw(now)
        elif now - self._last_log >= LOG_EVERY_S:
            self._last_log = now
            self.log(f'calibration {self.percent():.0f}%: {self.where}; {self.left_text(now)}')

    def percent(self):
        return 100.0 * self.done / self.total if self.total else 0.0

    def left_s(self, now=None):
        """Seconds left (None before anything is done)."""
        now = self.clock() if now is None else now
        if self.done <= 0.0:
            return None
        return (now - self.start) * (self.total - self.done) / self.done

    def left_text(self, now=None):
        left = self.left_s(now)
        return 'time left unknown yet' if left is None else f'about {_duration(left)} left'

    def _draw(self, now):
        self._last_draw = now
        filled = int(round(BAR_WIDTH * self.done / self.total)) if self.total else 0
        line = (f'\r[{"#" * filled}{"." * (BAR_WIDTH - filled)}] {self.percent():3.0f}% '
                f'{self.where}; {self.left_text(now)}')
        self.stream.write(line[:119].ljust(120))
        self.stream.flush()
        self._drawn = True

    def finish(self, what='calibrated'):
        """Close the bar and say how long it took."""
        if self._drawn:
            self.stream.write('\r' + ' ' * 120 + '\r')
            self.stream.flush()
        self.log(f'{what} in {_duration(self.clock() - self.start)}')

    def abandon(self):
        """Close the bar without a verdict (an interrupted or failed run)."""
        if self._drawn:
            self.stream.write('\n')
            self.stream.flush()
            self._drawn = False
