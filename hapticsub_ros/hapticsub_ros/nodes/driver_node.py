"""The device driver node class: stylus/pose out; tissue/wrench and tissue/local_force_model
in.

Imported by `nodes/device_driver.py`'s main() only after `--help` (this module imports
rclpy). The hand's force loop runs in a process of its own (devices/force_process.py),
which this node feeds; the backend is chosen by devices/backends.py.
"""
import math
import os
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Joy
from std_srvs.srv import SetBool

from hapticsub_interfaces.msg import LocalForceModel
from hapticsub_ros.core.files.atomic_files import WriteError, write_json
from hapticsub_ros.devices import force_process as fp
from hapticsub_ros.devices.backends import backend_spec
from hapticsub_ros.nodes import convert, interface
from hapticsub_ros.nodes.driver_diagnostics import DriverDiagnostics
from hapticsub_ros.nodes.driver_health import DEAF_AFTER_ANSWERS, Deafness, Health
from hapticsub_ros.nodes.interface import FORCE_MODEL_TOPIC
from hapticsub_ros.nodes.params import check_changes, declare, declare_common
from hapticsub_ros.nodes.runner import until_shutdown
from hapticsub_ros.nodes.stats import RateMeter, RoundTrips

# Run-time changes that the force loop takes at its next tick (docs/safety.md), by the
# name ForceProcess.configure gives them.
SAFETY = {'max_force_n': 'max_force', 'wrench_timeout_s': 'timeout_s',
          'ramp_down_s': 'ramp_s'}


class DeviceDriver(Deafness, DriverDiagnostics, Node):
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
        self.health = Health(declare(self, 'deaf_after_s'))
        self.last_pose_ns = 0
        self.rebuild_reason = None
        self.deaf, self.deaf_after = False, int(os.environ.get(DEAF_AFTER_ANSWERS, '0'))
        if carry is not None:
            for key, value in carry.state.items():
                setattr(self, key, value)
            self.deaf_after = 0     # the fault a test injects is spent
            self.get_logger().warning(f'new participant {self.health.rebuilds} is up; the '
                                      'force loop ran on meanwhile')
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
        self.model_sub = self.create_subscription(LocalForceModel, FORCE_MODEL_TOPIC,
                                                  self.on_model, best_effort, raw=True)
        self.frame = convert.frame_id(self.get_namespace(), declare(self, 'base_frame'))
        self.pose_out = convert.pose_bytes(self.frame)
        self.force_out = convert.wrench_bytes(self.frame)
        self.create_service(SetBool, '~/enable_force', self.on_enable_force)

    def on_enable_force(self, request, response):
        """std_srvs/SetBool: false ramps the force to zero over ramp_down_s and holds it
        there; true follows the simulation again, ramped in over ramp_down_s (never a step).
        Any peer on the domain may call it (no authentication without DDS Security)."""
        self.loop.set_enabled(request.data)
        response.success = True
        response.message = 'force enabled' if request.data else \
            'force disabled: ramping to zero'
        self.get_logger().info(response.message)
        return response

    def on_parameters(self, params):
        """The safety values take effect at the force loop's next tick (docs/safety.md);
        read-only parameters are refused by rclpy with the reason; names outside the
        interface table (use_sim_time) and a limit raised above its start value by
        `check_changes`."""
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
                self.force_model == 'echo' or self.model_sub.get_publisher_count() > 0)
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
        """Ticks over 20 ms apart are stalls (counted, their time split: driver_health.py);
        one over 100 ms is logged: nothing of this process ran meanwhile."""
        gap_ms = self.health.tick(now_ns)
        if gap_ms is not None:
            # A publish could block inside Fast DDS when a peer was killed (shared memory,
            # docs/safety.md); the force loop's process went on.
            self.get_logger().warning(
                f'the ROS loop stalled for {gap_ms:.0f} ms (the force loop runs in its own '
                'process and ramps a stale model out on its own)')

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
        self.loop.set_wrench(force)     # stamped there with the loop's monotonic clock

    def on_model(self, data):
        parsed = convert.LocalModelBytes.parse(data)
        self.take_model(*(parsed if parsed is not None else (None, 0.0)))

    def take_model(self, values, valid_for_s):
        """A force model's FIELDS values (None: malformed bytes) to the force loop, which
        checks the values themselves (LocalForceModel.from_list,
        core/local_model.py)."""
        if not self._heard():
            return
        if values is None:
            self.bad_models += 1
            return
        # Monotonic, as the loop's own stamp (force_process.py): the ROS clock is a peer's
        # to move (use_sim_time and /clock), the system clock NTP's.
        self.last_model_ns = time.monotonic_ns()
        self.loop.set_model(values, valid_for_s=valid_for_s)

    def _write_stats(self, counts):
        """The run's statistics into `stats_file` (JSON); a failure is one logged line."""
        try:
            write_json(self.stats_file, {
                'round_trip_us': self.round_trips.all, 'answered': self.round_trips.count,
                'poses': self.poses.count, 'wrenches': self.wrenches.count,
                'peak_wrench_n': self.peak_wrench, **self.health.stats(),
                'force_model': self.force_model, 'lost_samples': self.loop.lost_samples,
                **counts})
        except WriteError as exc:   # the force is zeroed already; the clean-up goes on
            self.get_logger().error(str(exc))

    def destroy_node(self):
        if self.loop is not None:
            c = self.counts()
            self.loop.close()     # the loop zeroes the force and closes the device
            if self.stats_file:
                self._write_stats(c)
        return super().destroy_node()
