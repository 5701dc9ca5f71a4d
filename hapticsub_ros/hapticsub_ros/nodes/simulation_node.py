"""The simulation node class: stylus/pose in, tissue/wrench and tissue/local_force_model out.

Imported by `nodes/simulation.py`'s main() only after `--help` (this module imports rclpy).
The physics is `core.simulator.Simulator`; this class converts messages and keeps counts.
"""
import json
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from hapticsub_interfaces.msg import LocalForceModel

from hapticsub_ros.core.ball import check_radius
from hapticsub_ros.core.config import ConfigError, load_scene, load_tissue
from hapticsub_ros.core.local_model import ForceCurve, model_of
from hapticsub_ros.core.mesh import MeshError
from hapticsub_ros.core.simulator import build_simulator, missing_node_factors
from hapticsub_ros.nodes import convert, interface
from hapticsub_ros.nodes.deprecated import FORCE_MODEL_TOPIC, OldModelPublisher
from hapticsub_ros.nodes.params import check_changes, declare, declare_common, \
    declare_tissue, resolve_tissue
from hapticsub_ros.nodes.stats import RateMeter, Window, health
from hapticsub_ros.nodes.runner import until_shutdown
from hapticsub_ros.nodes.stamp_gate import StampGate


def load_simulator(node):
    """Parameters -> (scene, tissue, a warmed-up Simulator), or SystemExit with the reason."""
    scene_name = declare(node, 'scene')
    tissue_name = declare(node, 'tissue')
    rings = declare(node, 'rings')
    integrator = declare(node, 'integrator')
    contact = declare(node, 'contact')
    radius = declare(node, 'tool_radius_m')
    tissue_name = resolve_tissue(node, tissue_name, sys.argv)
    try:
        scene = load_scene(scene_name)
        tissue = load_tissue(tissue_name or scene.tissue)
        sim = build_simulator(scene, tissue, rings=None if rings == -1 else rings,
                              method=integrator or None, contact_kind=contact or None,
                              tool_radius=None if radius == -1.0 else
                              check_radius(radius, 'tool_radius_m'))
    except (ConfigError, MeshError, ValueError) as exc:
        raise SystemExit(str(exc)) from None
    declare_tissue(node, tissue)
    present = missing_node_factors(sim)
    if present is not None:
        node.get_logger().warning(
            f"the table of '{scene.name}' in {tissue.path} has no node factors for "
            f'{sim.rings} rings (it has them for {present or "none"}): away from the '
            'calibrated nodes the force may be off by 1-7% (docs/calibration.md); calibrate '
            'with the scene set to these rings')
    sim.warm_up()
    return scene, tissue, sim


class Simulation(Node):
    """One haptic step per pose; wrench out with the pose's stamp."""

    def __init__(self):
        super().__init__('simulation')
        self.interface = interface.table('simulation')
        self.scene, self.tissue, self.sim = load_simulator(self)
        self.mesh_rate = declare(self, 'mesh_rate_hz')
        self.stats_file = declare(self, 'stats_file')
        self.recorder = self._recorder(declare(self, 'record_bag'),
                                       declare(self, 'record_storage'))
        declare_common(self)
        # The device's local force model (core/local_model.py): with every wrench, the
        # force, the pose, the surface and the static stiffness there. Computed before any
        # endpoint exists, so that the driver sees them all at once.
        started = time.perf_counter()
        self.curve = ForceCurve.of_simulator(self.sim, self.scene.contact_node)
        curve_s = time.perf_counter() - started
        self._endpoints()
        self.malformed = 0
        # Out-of-order and repeated stamps are always dropped; an absolute age only with
        # stale_s > 0 (it needs the hosts' clocks in sync).
        self.gate = StampGate(int(declare(self, 'stale_s') * 1e9))
        self.sim.filter.max_jump = declare(self, 'max_jump_m')
        self.add_on_set_parameters_callback(self.on_parameters)
        self.step_us = Window(size=1000)
        self.all_steps = [] if self.stats_file else None
        self.poses = RateMeter()
        self.missed = 0
        self.meshes_sent = 0
        self.get_logger().info(
            f'ready: scene {self.scene.name}, tissue {self.tissue.name}, '
            f'{self.sim.coarse.n_nodes} nodes, rings '
            f"{'auto' if self.sim.rings == -2 else self.sim.rings}, "
            f'integrator {self.sim.config.stepper.method}, contact '
            f'{self.sim.contact_kind}; force curve for the local '
            f'model in {curve_s:.2f} s')

    def _recorder(self, bag, storage):
        """The session writer of `record_bag` (None without one)."""
        if not bag:
            return None
        from hapticsub_ros.recording.bags import BagError
        from hapticsub_ros.recording.session import SessionWriter, record_step, sim_settings
        self.record_step = record_step  # the recording modules only when recording
        try:
            # Written from a thread: a segment's close never stalls a step. The thread
            # holds the GIL for up to the switch interval (5 ms by default); 0.2 ms bounds
            # what a segment's close can stall a step.
            recorder = SessionWriter(bag, self.scene, self.tissue, storage=storage,
                                     background=True, settings=sim_settings(self.sim))
            sys.setswitchinterval(2e-4)
        except BagError as exc:
            raise SystemExit(str(exc)) from None
        return recorder

    def _endpoints(self):
        """Publishers, subscriptions, timers and services."""
        best_effort = qos_profile_sensor_data
        self.wrench_pub = self.create_publisher(WrenchStamped, 'tissue/wrench', best_effort)
        self.frame = convert.frame_id(self.get_namespace(), declare(self, 'base_frame'))
        self.model_pub = self.create_publisher(LocalForceModel, FORCE_MODEL_TOPIC, best_effort)
        self.old_model_pub = OldModelPublisher(self, best_effort)
        self.model_out = convert.LocalModelBytes(self.frame)
        pose_qos = QoSProfile(depth=declare(self, 'pose_queue_depth'),
                              reliability=ReliabilityPolicy.BEST_EFFORT,
                              durability=DurabilityPolicy.VOLATILE)
        # Raw: the pose is read from its CDR bytes and the wrench published as bytes
        # (convert.StampedBytes): no message objects in the 1 kHz loop (docs/nodes.md).
        self.create_subscription(PoseStamped, 'stylus/pose', until_shutdown(self.on_pose),
                                 pose_qos, raw=True)
        # Absolute: aggregators listen on /diagnostics, whatever the node's namespace.
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.reported = (0, 0)   # steps and missed deadlines at the last diagnostics
        self.create_timer(1.0, until_shutdown(self.publish_diagnostics))
        self.mesh_pub = None
        self.marker_templates = {}
        if self.scene.outputs.get('mesh', True):
            # Latched: a late RViz gets the last mesh at once.
            latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.mesh_pub = self.create_publisher(Marker, 'tissue/mesh', latched)
            self.create_timer(1.0 / self.mesh_rate, until_shutdown(self.publish_mesh))
        self.wrench_out = convert.wrench_bytes(self.frame)
        self.create_service(Trigger, '~/reset', self.on_reset)

    def on_pose(self, data):
        t0 = time.perf_counter_ns()
        parsed = convert.read_pose(data)
        if parsed is None:  # malformed bytes from a broken peer: dropped, counted
            self.malformed += 1
            return
        sec, nanosec, tip = parsed
        stamp = sec * 1_000_000_000 + nanosec
        if not self.gate.admit(stamp, self.get_clock().now().nanoseconds
                               if self.gate.max_age_ns else 0):
            return   # out of order or too old: never integrated
        force = self.sim.step(tip, stamp * 1e-9)
        if force is None:
            return  # dropped and counted by the simulator; the device ramps down
        if self.sim.info.event == 'reanchor':
            self.get_logger().warning(
                f'the stylus jumped and {self.sim.filter.reanchor_after} poses confirmed it: '
                f're-anchored at ({tip[0]:.4f}, {tip[1]:.4f}, {tip[2]:.4f}) m, contact '
                f'released (re-anchor {self.sim.counters.reanchors})')
        wrench = self.wrench_out.render(sec, nanosec, force[0], force[1], force[2])
        self.wrench_pub.publish(wrench)
        local = model_of(self.sim, self.curve, tip, force, stamp)
        model = self.model_out.render_model(local)
        self.model_pub.publish(model)
        self.old_model_pub.publish(local)
        dt_us = (time.perf_counter_ns() - t0) * 1e-3
        if self.recorder is not None:
            self.record(data, stamp, tip, wrench, force, dt_us, model)
        self.step_us.add(dt_us)
        if self.all_steps is not None:
            self.all_steps.append(dt_us)
        self.missed += dt_us > 1e6 * self.sim.h
        self.poses.tick()

    def on_parameters(self, params):
        ok, reason = check_changes(self, params, self.sim.contact >= 0)
        if not ok:
            return SetParametersResult(successful=False, reason=reason)
        for p in params:
            if p.name == 'stale_s':
                self.gate.max_age_ns = int(p.value * 1e9)
            elif p.name == 'max_jump_m':
                self.sim.filter.max_jump = float(p.value)
        return SetParametersResult(successful=True)

    def on_reset(self, _request, response):
        """std_srvs/Trigger: back to the coarse mesh at rest, no contact, zero force; a new
        contact starts once the stylus has left the tissue."""
        self.sim.reset(from_outside=True)
        response.success = True
        response.message = 'reset to the rest state'
        self.get_logger().info(response.message)
        return response

    def record(self, pose, stamp, tip, wrench, force, dt_us, model):
        """`pose`, `wrench` and `model` are the serialised messages as received and sent."""
        now = self.get_clock().now().nanoseconds
        self.record_step(self.recorder, self.sim, now, stamp, tip, force, dt_us, live=False)
        self.recorder.bag.write('stylus/pose', now, pose)
        self.recorder.bag.write('tissue/wrench', now, wrench)
        self.recorder.bag.write(FORCE_MODEL_TOPIC, now, model)

    def publish_mesh(self):
        if self.mesh_pub.get_subscription_count() == 0:
            return
        mesh = self.sim.mesh
        template = self.marker_templates.get(id(mesh))
        if template is None:
            template = convert.MarkerBytes(mesh.tri_nodes, mesh.node_level, frame=self.frame)
            self.marker_templates[id(mesh)] = template
        self.mesh_pub.publish(template.render(mesh.node_pos, self.get_clock().now().to_msg()))
        self.meshes_sent += 1

    def stats(self):
        c = self.sim.counters
        return {'pose_rate_hz': self.poses.rate(self.get_clock().now().nanoseconds),
                'step_p50_us': self.step_us.percentile(50),
                'step_p99_us': self.step_us.percentile(99),
                'missed_deadlines': self.missed, 'dropped_inputs': c.dropped_inputs,
                'stale_or_reordered_poses': self.gate.refused,
                'malformed_poses': self.malformed, 'jumps': c.jumps,
                'reanchors': c.reanchors,
                'subdivisions': c.subdivisions, 'coarsenings': c.coarsenings,
                'resets': c.resets, 'steps': c.steps, 'meshes_sent': self.meshes_sent}

    def publish_diagnostics(self):
        self.old_model_pub.poll()
        values = self.stats()
        steps = values['steps'] - self.reported[0]
        missed = values['missed_deadlines'] - self.reported[1]
        self.reported = (values['steps'], values['missed_deadlines'])
        # Poses are expected at the haptic rate once they arrive at all.
        level, message = health(pose_rate_hz=values['pose_rate_hz'] if steps else None,
                                expected_hz=1.0 / self.sim.h, missed=missed, steps=steps)
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        name = self.get_fully_qualified_name()
        msg.status = [convert.status(f'hapticsub: {name}', f'{name} ({self.scene.name})',
                                     values, level=level, message=message)]
        self.diag_pub.publish(msg)

    def destroy_node(self):
        if self.recorder is not None:
            self.recorder.close()
        if self.stats_file:
            data = self.stats()
            data['events'] = self.sim.counters.events
            data['step_us'] = self.all_steps
            with open(self.stats_file, 'w') as fh:
                json.dump(data, fh, default=float)
        return super().destroy_node()
