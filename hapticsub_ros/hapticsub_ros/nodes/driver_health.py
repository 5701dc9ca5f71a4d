"""The device driver's ROS side watching itself (no rclpy): the gaps between its 1 kHz ticks
and where a stall's time went, the deafness watch, the participant rebuilds. One object,
carried over a rebuild (driver_health.Carry), so the counts cover the driver's whole run."""
import time

from hapticsub_ros.nodes.deaf_watch import DeafWatch
from hapticsub_ros.nodes.stats import SchedStat, StallCauses

STALL_NS = 20_000_000        # a tick this late after the one before is a stall (the target)
LOG_STALL_NS = 100_000_000   # one this late is logged
RECENT_REBUILD_NS = 10_000_000_000   # diagnostics say ERROR this long after a rebuild

# What a rebuilt driver takes over from the one whose participant went deaf (hand_over).
CARRIED = ('started_ns', 'waiting', 'ticks', 'round_trips', 'poses', 'wrenches', 'buttons',
           'peak_wrench', 'bad_models', 'last_model_ns', 'health', 'parameter_start')
# A test's way to make the ROS side deaf on purpose (test_hand_dds.py): after this many
# answers it drops every wrench and model, as a participant that no longer hears its peer
# does, until the participant is rebuilt. Not a parameter: no user should set it.
DEAF_AFTER_ANSWERS = 'HAPTICSUB_TEST_DEAF_AFTER_ANSWERS'


class Carry:
    """What outlives a rebuilt driver node: the force loop process (the hand's force never
    stops being commanded), the parameters as they are now, the counters."""

    def __init__(self, loop, parameters, state):
        self.loop, self.parameters, self.state = loop, parameters, state

    def close(self):
        """A rebuild that failed: the loop zeroes the force and closes the device."""
        self.loop.close()


class Health:
    """Stalls (ticks over 20 ms apart: counted, the longest kept, their time split by the
    kernel's schedstat of the ticking thread; over 100 ms: logged), and the deafness
    verdicts that rebuild the participant."""

    def __init__(self, deaf_after_s):
        self.stalls, self.longest_stall_ms, self.stalls_reported = 0, 0.0, 0
        self.longest_gap_ms, self.stalls_over_20ms = 0.0, 0
        self.schedstat, self.causes = SchedStat(), StallCauses()
        self.last_tick_ns = self.last_sched = None
        self.watch = DeafWatch(deaf_after_s)
        self.rebuilds, self.last_rebuild, self.last_rebuild_ns = 0, '', 0

    def tick(self, now_ns):
        """At every tick; the gap [ms] when it is one to log (over 100 ms), else None."""
        sched = self.schedstat.read()
        last, self.last_tick_ns = self.last_tick_ns, now_ns
        before, self.last_sched = self.last_sched, sched
        if last is None:
            return None
        gap = now_ns - last
        self.longest_gap_ms = max(self.longest_gap_ms, gap * 1e-6)
        if gap > STALL_NS:
            self.stalls_over_20ms += 1
            self.causes.add(gap, sched, before)
        if gap <= LOG_STALL_NS:
            return None
        self.stalls += 1
        self.longest_stall_ms = max(self.longest_stall_ms, gap * 1e-6)
        return gap * 1e-6

    def new_stall_ms(self):
        """The longest stall, when one over 100 ms came since the last call (diagnostics)."""
        stall = self.longest_stall_ms if self.stalls > self.stalls_reported else 0.0
        self.stalls_reported = self.stalls
        return stall

    def deaf(self, now_ns, *, matched, sending):
        """The reason to rebuild the participant now, or None (DeafWatch.check)."""
        reason = self.watch.check(now_ns, matched=matched, sending=sending)
        if reason is not None:
            self.rebuilds += 1
            self.last_rebuild, self.last_rebuild_ns = reason, now_ns
        return reason

    def recent_rebuild(self, now_ns):
        """The last rebuild's reason while it is recent, else ''."""
        return self.last_rebuild if self.rebuilds and \
            now_ns - self.last_rebuild_ns < RECENT_REBUILD_NS else ''

    def values(self):
        """The diagnostics' key-value pairs of this part."""
        return {'loop_stalls_over_100ms': self.stalls,
                'loop_stalls_over_20ms': self.stalls_over_20ms,
                'longest_stall_ms': self.longest_stall_ms,
                'longest_tick_gap_ms': self.longest_gap_ms,
                'participant_rebuilds': self.rebuilds,
                'last_rebuild_reason': self.last_rebuild}

    def stats(self):
        """The stats file's entries of this part."""
        return {'stalls': self.stalls, 'longest_stall_ms': self.longest_stall_ms,
                'stalls_over_20ms': self.stalls_over_20ms,
                'longest_tick_gap_ms': self.longest_gap_ms,
                'stall_causes_ms': self.causes.totals(), 'worst_stalls_ms': self.causes.worst,
                'participant_rebuilds': self.rebuilds}


class Deafness:
    """The device driver's side of the deafness watch (a mixin of driver_node.DeviceDriver,
    which has the endpoints, `health`, `loop`, `last_pose_ns` and the fault flags)."""

    def _heard(self):
        """Note an answer for the deafness watch; False while a test's fault drops it."""
        if self.deaf_after:
            self.deaf_after -= 1
            self.deaf = self.deaf_after == 0
        if self.deaf:
            return False
        self.health.watch.answered(time.monotonic_ns())
        return True

    def watch_deafness(self):
        """Four times a second: a simulation matched both ways that answers none of the
        poses going out means this participant no longer hears it (or it no longer hears
        us): say so on /diagnostics and in the log, and have the runner build a fresh
        participant (nodes/runner.py); the force loop goes on, at zero force by then."""
        now = time.monotonic_ns()
        matched = self.pose_pub.get_subscription_count() > 0 and (
            self.wrench_sub.get_publisher_count() > 0 or
            self.model_sub.get_publisher_count() > 0)
        sending = now - self.last_pose_ns < 500_000_000
        reason = self.health.deaf(now, matched=matched, sending=sending)
        if reason is None:
            return
        self.get_logger().error(f'deaf: {reason}; recreating the ROS participant '
                                f'(rebuild {self.health.rebuilds}); the force stays at zero')
        self.publish_diagnostics()
        self.rebuild_reason = reason

    def hand_over(self):
        """Carry for the rebuilt node; this one's destroy_node then leaves the loop open."""
        self.health.watch.rebuilt()
        params = list(self.get_parameters_by_prefix('').values())
        carry = Carry(self.loop, params, {k: getattr(self, k) for k in CARRIED})
        self.loop = None
        return carry
