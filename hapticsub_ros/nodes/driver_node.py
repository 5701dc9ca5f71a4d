"""The device driver node class: stylus/pose out; tissue/wrench and tissue/force_model in.

Imported by `nodes/device_driver.py`'s main() only after `--help` (this module imports
rclpy). The hand's force loop runs in a process of its own (devices/force_process.py),
which this node feeds; the backend is chosen by devices/backends.py.
"""
import json
import math
import os
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Joy
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool

from hapticsub_ros.core.local_model import FIELDS, LABEL
from hapticsub_ros.devices import force_process as fp
from hapticsub_ros.devices.backends import backend_spec
from hapticsub_ros.nodes import convert, interface
from hapticsub_ros.nodes.deaf_watch import DeafWatch
from hapticsub_ros.nodes.deprecated import FORCE_MODEL_TOPIC, OldModelSubscription
from hapticsub_ros.nodes.params import check_changes, declare, declare_common
from hapticsub_ros.nodes.runner import until_shutdown
from hapticsub_ros.nodes.stats import RateMeter, RoundTrips, SchedStat, StallCauses, health

# Run-time changes that the force loop takes at its next tick (docs/safety.md), by the
# name ForceProcess.configure gives them.
SAFETY = {'max_force_n': 'max_force', 'wrench_timeout_s': 'timeout_s',
          'ramp_down_s': 'ramp_s'}
# What a rebuilt driver takes over from the one whose participant went deaf (hand_over).
CARRIED = ('started_ns', 'waiting', 'ticks', 'round_trips', 'poses', 'wrenches', 'buttons',
           'peak_wrench', 'bad_models', 'last_model_ns', 'stalls', 'longest_stall_ms',
           'stalls_reported', 'longest_gap_ms', 'stalls_over_20ms', 'stall_causes', 'watch',
           'rebuilds',
           'last_rebuild', 'last_rebuild_ns')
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


class DeviceDriver(Node):
    """Stylus poses out, wrenches and force models in; the force loop in its process."""

    def __init__(self, carry=None):
        super().__init__('device_driver',
                         parameter_overrides=carry.parameters if carry is not None else None)
        self.interface = interface.table('device_driver')
        self.loop = None
        spec = backend_spec(lambda name, *default: declare(self, name, *default))
        self.rate_hz = declare(self, 'rate_hz')
        self.max_force = declare(self, 'max_force_n')
        self.force_model = declare(self, 'force_model')
        settings = dict(rate_hz=self.rate_hz, mode=self.force_model,
                        passivity=declare(self, 'passivity'),
                        max_damping=declare(self, 'passivity_max_damping'),
                        max_force=self.max_force, timeout_s=declare(self, 'wrench_timeout_s'),
                        ramp_s=declare(self, 'ramp_down_s'),
                        force_log=declare(self, 'force_log'))
        self.loop = carry.loop if carry is not None else fp.ForceProcess(spec, **settings)
        # The device's nominal peak force wins over a larger max_force_n.
        self.device_peak = self.loop.info.get('peak_force_n', math.inf)
        self.loop.configure(max_force=min(self.max_force, self.device_peak))
        encoders = self.loop.info.get('encoder_calibration', 'ok')
        if encoders != 'ok' and carry is None:
            self.get_logger().warning(f'OpenHaptics calibration: {encoders}')
        self.stats_file = declare(self, 'stats_file')
        self.wait_subscribers = declare(self, 'wait_subscribers')
        self.wait_timeout_s = declare(self, 'wait_timeout_s')
        self.started_ns = time.monotonic_ns()
        self.waiting = spec[0] != 'openhaptics'
        declare_common(self)
        self._endpoints()
        # The commanded force is echoed at 100 Hz for monitoring (not part of the loop).
        self.force_every = max(1, int(round(self.rate_hz / 100.0)))
        self.ticks = 0
        self.round_trips = RoundTrips(keep_all=bool(self.stats_file))
        self.poses, self.wrenches = RateMeter(), RateMeter()
        self.buttons = None
        self.peak_wrench = 0.0
        self.bad_models = 0
        self.last_model_ns = None
        self.last_tick_ns = None
        self.stalls, self.longest_stall_ms = 0, 0.0
        self.stalls_reported = 0
        self.longest_gap_ms, self.stalls_over_20ms = 0.0, 0
        self.schedstat, self.stall_causes, self.last_sched = SchedStat(), StallCauses(), None
        self.watch = DeafWatch(declare(self, 'deaf_after_s'))
        self.rebuilds, self.last_rebuild, self.last_rebuild_ns = 0, '', 0
        self.last_pose_ns = 0
        self.rebuild_reason = None
        self.deaf, self.deaf_after = False, int(os.environ.get(DEAF_AFTER_ANSWERS, '0'))
        if carry is not None:
            for key, value in carry.state.items():
                setattr(self, key, value)
            self.deaf_after = 0     # the fault a test injects is spent
            self.get_logger().warning(
                f'new participant {self.rebuilds} is up; the force loop ran on meanwhile')
        self.create_timer(1.0 / self.rate_hz, until_shutdown(self.tick))
        self.create_timer(1.0, until_shutdown(self.publish_diagnostics))
        self.create_timer(0.25, until_shutdown(self.watch_deafness))
        self.add_on_set_parameters_callback(self.on_parameters)

    def _endpoints(self):
        """Publishers, subscriptions and services."""
        best_effort = qos_profile_sensor_data
        self.pose_pub = self.create_publisher(PoseStamped, 'stylus/pose', best_effort)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.joy_pub = self.create_publisher(Joy, 'stylus/buttons', reliable)
        self.force_pub = self.create_publisher(WrenchStamped, 'stylus/force_command',
                                               best_effort)
        # Absolute: aggregators listen on /diagnostics, whatever the node's namespace.
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # Raw bytes both ways (convert.StampedBytes): the 1 kHz loop builds no messages.
        self.wrench_sub = self.create_subscription(WrenchStamped, 'tissue/wrench',
                                                   self.on_wrench, best_effort, raw=True)
        self.model_in = convert.ModelBytes()
        self.model_sub = self.create_subscription(Float64MultiArray, FORCE_MODEL_TOPIC,
                                                  self.on_model, best_effort, raw=True)
        self.old_model_sub = OldModelSubscription(self, best_effort, self.on_model, self.model_sub)
        self.frame = convert.frame_id(self.get_namespace(), declare(self, 'base_frame'))
        self.pose_out = convert.pose_bytes(self.frame)
        self.force_out = convert.wrench_bytes(self.frame)
        self.create_service(SetBool, '~/enable_force', self.on_enable_force)

    def on_enable_force(self, request, response):
        """std_srvs/SetBool: false ramps the force to zero over ramp_down_s and holds it
        there; true follows the simulation again."""
        self.loop.set_enabled(request.data)
        response.success = True
        response.message = 'force enabled' if request.data else \
            'force disabled: ramping to zero'
        self.get_logger().info(response.message)
        return response

    def on_parameters(self, params):
        """The safety values take effect at the force loop's next tick (docs/safety.md);
        read-only parameters are refused by rclpy with the reason."""
        ok, reason = check_changes(self, params)
        if not ok:
            return SetParametersResult(successful=False, reason=reason)
        values = {SAFETY[p.name]: float(p.value) for p in params if p.name in SAFETY}
        if 'max_force' in values:
            values['max_force'] = min(values['max_force'], self.device_peak)
        self.loop.configure(**values)
        return SetParametersResult(successful=True)

    def ready(self):
        """A finite script starts once the simulation (and recorders) are matched, so that
        discovery delays (up to seconds: docs/nodes.md, the hand's force loop) do not eat
        its beginning."""
        if self.waiting:
            # In local mode the models must be matched too: a press whose first models are
            # lost renders nothing, then gives the release back (energy created). Matched
            # to this node's own subscriptions, not only seen in the graph: under load the
            # match can come seconds after discovery, and a press run meanwhile gets no
            # answer at all.
            answers = self.wrench_sub.get_publisher_count() > 0 and (
                self.force_model == 'echo' or self.model_sub.get_publisher_count() > 0 or
                self.old_model_sub.matched())
            matched = self.wait_subscribers == 0 or (
                self.pose_pub.get_subscription_count() >= self.wait_subscribers and answers)
            late = time.monotonic_ns() - self.started_ns > self.wait_timeout_s * 1e9
            if matched or late:
                self.waiting = False
                if late and not matched:
                    self.get_logger().warning('no simulation matched: starting anyway')
        return not self.waiting

    def tick(self):
        started = time.monotonic_ns()
        self._watch_stalls(started)
        self.ticks += 1
        if self.ticks % 100 == 0 and not self.loop.alive():   # a waitpid: not every tick
            self.get_logger().error('the force loop process ended: stopping')
            self.exit_code = 1
            self.finished = True
            return
        if self.ready():
            self.loop.go()
        samples = self.loop.samples()
        if not samples and self.loop.finished():
            self.finished = True
        for sample in samples:
            self.publish_sample(sample)
        if self.ticks % self.force_every == 0:
            force = self.loop.output
            sec, nanosec = divmod(self.get_clock().now().nanoseconds, 1_000_000_000)
            self.force_pub.publish(self.force_out.render(sec, nanosec, float(force[0]),
                                                         float(force[1]), float(force[2])))

    def _watch_stalls(self, now_ns):
        """The longest gap between ticks, a count of those over 20 ms (the target with two
        busy processes, docs/benchmarks/latency.md), what the thread did meanwhile (the
        kernel's schedstat: on a CPU, runnable but waiting for one, or neither: blocked on
        a lock such as the GIL, or in a system call), and a log line for one over 100 ms
        (nothing of this process ran)."""
        sched = self.schedstat.read()
        if self.last_tick_ns is None:
            self.last_tick_ns, self.last_sched = now_ns, sched
            return
        gap = now_ns - self.last_tick_ns
        self.longest_gap_ms = max(self.longest_gap_ms, gap * 1e-6)
        if gap > 20_000_000:
            self.stalls_over_20ms += 1
            self.stall_causes.add(gap, sched, self.last_sched)
        self.last_sched = sched
        if gap > 100_000_000:
            # docs/safety.md: a publish can block inside Fast DDS when a peer is killed; the
            # force loop's process went on.
            gap_ms = (now_ns - self.last_tick_ns) * 1e-6
            self.stalls += 1
            self.longest_stall_ms = max(self.longest_stall_ms, gap_ms)
            self.get_logger().warning(
                f'the ROS loop stalled for {gap_ms:.0f} ms (the force loop runs in its own '
                'process and ramps a stale model out on its own)')
        self.last_tick_ns = now_ns

    def publish_sample(self, sample):
        """One stylus sample out as stylus/pose (and stylus/buttons when they changed)."""
        stamp = sample.stamp_ns
        sec, nanosec = divmod(stamp, 1_000_000_000)
        p, q = sample.position, sample.orientation
        self.pose_pub.publish(self.pose_out.render(
            sec, nanosec, float(p[0]), float(p[1]), float(p[2]), float(q[0]), float(q[1]),
            float(q[2]), float(q[3])))
        self.last_pose_ns = time.monotonic_ns()
        self.round_trips.sent(stamp, self.last_pose_ns)
        self.poses.tick()
        if sample.buttons != self.buttons:
            self.buttons = sample.buttons
            joy = Joy()
            joy.header.stamp.sec, joy.header.stamp.nanosec = sec, nanosec
            joy.header.frame_id = self.frame
            joy.buttons = [int(b) for b in sample.buttons]
            self.joy_pub.publish(joy)

    def _heard(self):
        """Note an answer for the deafness watch; False while a test's fault drops it."""
        if self.deaf_after:
            self.deaf_after -= 1
            self.deaf = self.deaf_after == 0
        if self.deaf:
            return False
        self.watch.answered(time.monotonic_ns())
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
        reason = self.watch.check(now, matched=matched, sending=sending)
        if reason is None:
            return
        self.rebuilds += 1
        self.last_rebuild, self.last_rebuild_ns = reason, now
        self.get_logger().error(f'deaf: {reason}; recreating the ROS participant '
                                f'(rebuild {self.rebuilds}); the force stays at zero')
        self.publish_diagnostics()
        self.rebuild_reason = reason

    def hand_over(self):
        """Carry for the rebuilt node; this one's destroy_node then leaves the loop open."""
        self.watch.rebuilt()
        params = [p for name, p in self._parameters.items()
                  if name != 'use_sim_time' or p.value]
        carry = Carry(self.loop, params, {k: getattr(self, k) for k in CARRIED})
        self.loop = None
        return carry

    def on_wrench(self, data):
        if not self._heard():
            return
        parsed = convert.read_wrench(data)
        if parsed is None:  # malformed bytes from a broken peer: dropped, counted
            self.bad_models += 1
            return
        sec, nanosec, force = parsed
        self.round_trips.answered(sec * 1_000_000_000 + nanosec, time.monotonic_ns())
        self.wrenches.tick()
        self.peak_wrench = max(self.peak_wrench, math.sqrt(
            force[0] * force[0] + force[1] * force[1] + force[2] * force[2]))
        self.loop.set_wrench(force, self.get_clock().now().nanoseconds)

    def on_model(self, data):
        if not self._heard():
            return
        parsed = self.model_in.parse(data)
        label, values = parsed if parsed is not None else ('', ())
        if label != LABEL or len(values) != len(FIELDS):
            self.bad_models += 1   # the loop checks the values themselves
            return
        self.last_model_ns = self.get_clock().now().nanoseconds
        self.loop.set_model(values, self.last_model_ns)

    def counts(self):
        loop = self.loop
        return {'clamped': loop.counter(fp.CLAMPED),
                'dropped': loop.counter(fp.DROPPED) + self.bad_models,
                'passivity_steps': loop.counter(fp.PASSIVE_STEPS),
                'energy_to_hand_j': loop.energy,
                'force_loop_ticks': loop.counter(fp.TICKS),
                'force_loop_longest_gap_ms': loop.longest_gap_ms}

    def diagnostic_values(self, now_ns):
        """The key-value pairs of one diagnostics message."""
        c = self.counts()
        values = {'pose_rate_hz': self.poses.rate(now_ns),
                  'wrench_rate_hz': self.wrenches.rate(now_ns),
                  'round_trip_p50_us': self.round_trips.percentile(50),
                  'round_trip_p99_us': self.round_trips.percentile(99),
                  'force_model': self.force_model,
                  'commanded_force_n': float(np.linalg.norm(self.loop.output)),
                  'clamped_ticks': c['clamped'],
                  'loop_stalls_over_100ms': self.stalls,
                  'loop_stalls_over_20ms': self.stalls_over_20ms,
                  'longest_tick_gap_ms': self.longest_gap_ms,
                  'participant_rebuilds': self.rebuilds,
                  'last_rebuild_reason': self.last_rebuild,
                  'longest_stall_ms': self.longest_stall_ms,
                  'dropped_wrenches_or_models': c['dropped'],
                  'energy_to_hand_j': c['energy_to_hand_j'],
                  'passivity_active_ticks': c['passivity_steps'],
                  'force_loop_longest_gap_ms': c['force_loop_longest_gap_ms']}
        for key in ('peak_force_n', 'continuous_force_n'):
            if key in self.loop.info:
                values[f'device_{key}'] = self.loop.info[key]
        if self.loop.info:
            values['device_servo_errors'] = self.loop.counter(fp.SERVO_ERRORS)
        return values

    def publish_diagnostics(self):
        self.old_model_sub.poll()
        now_ns = self.get_clock().now().nanoseconds
        values = self.diagnostic_values(now_ns)
        last = self.loop.counter(fp.WRENCH_NS) if self.force_model == 'echo' or \
            self.last_model_ns is None else self.last_model_ns
        stale = last > 0 and now_ns - last > self.loop.floats[fp.F_TIMEOUT] * 1e9
        stall = self.longest_stall_ms if self.stalls > self.stalls_reported else 0.0
        self.stalls_reported = self.stalls
        level, message = health(pose_rate_hz=values['pose_rate_hz'],
                                expected_hz=self.rate_hz, wrench_stale=stale, stall_ms=stall,
                                deaf=self.last_rebuild if time.monotonic_ns() -
                                self.last_rebuild_ns < 10_000_000_000 else '')
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [convert.status(f'hapticsub: {self.get_fully_qualified_name()}',
                                     self.get_fully_qualified_name(), values,
                                     level=level, message=message)]
        self.diag_pub.publish(msg)

    def destroy_node(self):
        if self.loop is not None:
            c = self.counts()
            self.loop.close()     # the loop zeroes the force and closes the device
            if self.stats_file:
                with open(self.stats_file, 'w') as fh:
                    json.dump({'round_trip_us': self.round_trips.all,
                               'answered': self.round_trips.count,
                               'poses': self.poses.count, 'wrenches': self.wrenches.count,
                               'peak_wrench_n': self.peak_wrench, 'stalls': self.stalls,
                               'longest_stall_ms': self.longest_stall_ms,
                               'stalls_over_20ms': self.stalls_over_20ms,
                               'longest_tick_gap_ms': self.longest_gap_ms,
                               'stall_causes_ms': self.stall_causes.totals(),
                               'worst_stalls_ms': self.stall_causes.worst,
                               'participant_rebuilds': self.rebuilds,
                               'force_model': self.force_model,
                               'lost_samples': self.loop.lost_samples, **c}, fh)
        return super().destroy_node()
