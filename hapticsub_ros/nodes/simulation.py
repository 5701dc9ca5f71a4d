"""simulation: runs the subdivided mass-spring model and answers poses with wrenches."""
import json
import sys
import time

from hapticsub_ros.nodes import interface
from hapticsub_ros.nodes.runner import run

DOC = ('Loads a scene and a tissue file, runs one haptic step per stylus/pose and publishes\n'
       'tissue/wrench (stamped with the pose it answers), tissue/mesh (only while someone\n'
       'subscribes) and diagnostics. A bad scene or tissue file ends it with a message naming\n'
       'the file and key, before any topic is advertised.')


def load_simulator(node, declare):
    """Parameters -> a ready Simulator (kernels compiled), or SystemExit with the reason."""
    from hapticsub_ros.core.config import ConfigError, load_scene, load_tissue
    from hapticsub_ros.core.mesh import MeshError
    from hapticsub_ros.core.simulator import build_simulator

    scene_name = declare(node, 'scene')
    tissue_name = declare(node, 'tissue')
    rings = declare(node, 'rings')
    integrator = declare(node, 'integrator')
    from hapticsub_ros.nodes.params import declare_tissue, resolve_tissue
    tissue_name = resolve_tissue(node, tissue_name, sys.argv)
    try:
        scene = load_scene(scene_name)
        tissue = load_tissue(tissue_name or scene.tissue)
        sim = build_simulator(scene, tissue, rings=None if rings < 0 else rings,
                              method=integrator or None)
    except (ConfigError, MeshError, ValueError) as exc:
        raise SystemExit(str(exc)) from None
    declare_tissue(node, tissue)
    factors = getattr(sim.scales, 'by_node', None)
    if sim.rings and factors is not None and sim.rings not in factors:
        node.get_logger().warning(
            f"the table of '{scene.name}' in {tissue.path} has no node factors for "
            f'{sim.rings} rings (it has them for {sorted(factors) or "none"}): away from the '
            'calibrated nodes the force may be off by 1-7% (docs/calibration.md); calibrate '
            'with the scene set to these rings')
    warm_up(sim)
    return scene, tissue, sim


def warm_up(sim):
    """Compile (or load from cache) every kernel and build the contact configurations, so
    that the first contact never stalls the haptic loop."""
    import numpy as np
    if sim.coarse.n_nodes <= 2000:
        sim.precompute()
    node = int(np.argmax(sim.coarse.node_rest[:, 2]))
    tip = sim.coarse.node_rest[node] - 1e-4 * sim.coarse_normals[node]
    for target in (tip, tip + 1e-3 * sim.coarse_normals[node]):
        for _ in range(3):
            sim.step(target)
            sim.energy()  # recorded with every step when recording
    sim.reset()
    sim.counters = type(sim.counters)()


def make_node():
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, \
        qos_profile_sensor_data
    from std_srvs.srv import Trigger
    from visualization_msgs.msg import Marker

    from hapticsub_ros.nodes import convert, interface
    from hapticsub_ros.nodes.params import declare_common, declare
    from hapticsub_ros.stats import RateMeter, Window, health

    class Simulation(Node):
        """One haptic step per pose; wrench out with the pose's stamp."""

        def __init__(self):
            super().__init__('simulation')
            self.interface = interface.table('simulation')
            self.scene, self.tissue, self.sim = load_simulator(self, declare)
            self.mesh_rate = declare(self, 'mesh_rate_hz')
            self.stats_file = declare(self, 'stats_file')
            self.recorder = None
            bag = declare(self, 'record_bag')
            storage = declare(self, 'record_storage')
            if bag:
                from hapticsub_ros.bags import BagError
                from hapticsub_ros.session import SessionWriter, record_step
                self.record_step = record_step  # the session module only when recording
                try:
                    # Written from a thread: a segment's close never stalls a step. The
                    # thread holds the GIL for up to the switch interval (5 ms by default,
                    # stalls of 5-14 ms were measured at segment closes); 0.2 ms bounds it.
                    self.recorder = SessionWriter(bag, self.scene, self.tissue,
                                                  storage=storage, background=True)
                    sys.setswitchinterval(2e-4)
                except BagError as exc:
                    raise SystemExit(str(exc)) from None
            declare_common(self)
            # The device's local force model (core/local_model.py): with every wrench, the
            # force, the pose, the surface and the static stiffness there. Computed before
            # any endpoint exists, so that the driver sees them all at once.
            from std_msgs.msg import Float64MultiArray
            from hapticsub_ros.core.local_model import ForceCurve, model_of
            started = time.perf_counter()
            self.curve = ForceCurve.of_node(self.sim.coarse, self.scene.contact_node)
            self.model_of = model_of
            curve_s = time.perf_counter() - started
            best_effort = qos_profile_sensor_data
            self.wrench_pub = self.create_publisher(WrenchStamped, 'tissue/wrench',
                                                    best_effort)
            self.model_pub = self.create_publisher(Float64MultiArray, 'tissue/contact_model',
                                                   best_effort)
            self.model_out = convert.ModelBytes()
            depth = declare(self, 'pose_queue_depth')
            pose_qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT,
                                  durability=DurabilityPolicy.VOLATILE)
            # Raw: the pose is read from its CDR bytes and the wrench published as bytes
            # (convert.StampedBytes), about 10 us less a step than message objects.
            self.create_subscription(PoseStamped, 'stylus/pose', self.on_pose, pose_qos,
                                     raw=True)
            # Absolute: aggregators listen on /diagnostics, whatever the node's namespace.
            self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
            self.reported = (0, 0)   # steps and missed deadlines at the last diagnostics
            self.create_timer(1.0, self.publish_diagnostics)
            self.mesh_pub = None
            self.marker_templates = {}
            if self.scene.outputs.get('mesh', True):
                # Latched: a late RViz gets the last mesh at once.
                latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
                self.mesh_pub = self.create_publisher(Marker, 'tissue/mesh', latched)
                self.create_timer(1.0 / self.mesh_rate, self.publish_mesh)
            base = declare(self, 'base_frame')
            self.frame = convert.frame_id(self.get_namespace(), base)
            self.wrench_out = convert.wrench_bytes(self.frame)
            self.create_service(Trigger, '~/reset', self.on_reset)
            self.last_stamp = -1
            self.stale = 0
            self.malformed = 0
            # Absolute age needs the two hosts' clocks in sync (chrony/PTP): off by default;
            # out-of-order and repeated stamps are always dropped.
            self.stale_ns = int(declare(self, 'stale_s') * 1e9)
            self.sim.max_jump = declare(self, 'max_jump_m')
            self.add_on_set_parameters_callback(self.on_parameters)
            self.step_us = Window(size=1000)
            self.all_steps = [] if self.stats_file else None
            self.poses = RateMeter()
            self.missed = 0
            self.meshes_sent = 0
            self.get_logger().info(
                f'ready: scene {self.scene.name}, tissue {self.tissue.name}, '
                f'{self.sim.coarse.n_nodes} nodes, rings {self.sim.rings}, '
                f'integrator {self.sim.config.stepper.method}; force curve for the local '
                f'model in {curve_s:.2f} s')

        def on_pose(self, data):
            t0 = time.perf_counter_ns()
            parsed = convert.read_pose(data)
            if parsed is None:  # malformed bytes from a broken peer: dropped, counted
                self.malformed += 1
                return
            sec, nanosec, tip = parsed
            stamp = sec * 1_000_000_000 + nanosec
            if stamp <= self.last_stamp or (self.stale_ns and self.get_clock().now().nanoseconds
                                            - stamp > self.stale_ns):
                self.stale += 1  # out of order or too old: never integrated
                return
            self.last_stamp = stamp
            force = self.sim.step(tip, stamp * 1e-9)
            if force is None:
                return  # dropped and counted by the simulator; the device ramps down
            if self.sim.info.event == 'reanchor':
                self.get_logger().warning(
                    f'the stylus jumped and {self.sim.reanchor_after} poses confirmed it: '
                    f're-anchored at ({tip[0]:.4f}, {tip[1]:.4f}, {tip[2]:.4f}) m, contact '
                    f'released (re-anchor {self.sim.counters.reanchors})')
            wrench = self.wrench_out.render(sec, nanosec, force[0], force[1], force[2])
            self.wrench_pub.publish(wrench)
            model = self.model_out.render(
                self.model_of(self.sim, self.curve, tip, force, stamp).to_list())
            self.model_pub.publish(model)
            dt_us = (time.perf_counter_ns() - t0) * 1e-3
            if self.recorder is not None:
                self.record(data, stamp, tip, wrench, force, dt_us, model)
            self.step_us.add(dt_us)
            if self.all_steps is not None:
                self.all_steps.append(dt_us)
            self.missed += dt_us > 1e6 * self.sim.h
            self.poses.tick()

        def on_parameters(self, params):
            from rcl_interfaces.msg import SetParametersResult
            from hapticsub_ros.nodes.params import check_changes
            ok, reason = check_changes(self, params, self.sim.contact >= 0)
            if not ok:
                return SetParametersResult(successful=False, reason=reason)
            for p in params:
                if p.name == 'stale_s':
                    self.stale_ns = int(p.value * 1e9)
                elif p.name == 'max_jump_m':
                    self.sim.max_jump = float(p.value)
            return SetParametersResult(successful=True)

        def on_reset(self, _request, response):
            """std_srvs/Trigger: back to the coarse mesh at rest, no contact, zero force; a
            new contact starts once the stylus has left the tissue."""
            self.sim.reset(from_outside=True)
            response.success = True
            response.message = 'reset to the rest state'
            self.get_logger().info(response.message)
            return response

        def record(self, pose, stamp, tip, wrench, force, dt_us, model):
            """`pose`, `wrench` and `model` are the serialised messages as received and
            sent."""
            now = self.get_clock().now().nanoseconds
            self.record_step(self.recorder, self.sim, now, stamp, tip, force, dt_us,
                             live=False)
            self.recorder.bag.write('stylus/pose', now, pose)
            self.recorder.bag.write('tissue/wrench', now, wrench)
            self.recorder.bag.write('tissue/contact_model', now, model)

        def publish_mesh(self):
            if self.mesh_pub.get_subscription_count() == 0:
                return
            mesh = self.sim.mesh
            template = self.marker_templates.get(id(mesh))
            if template is None:
                template = convert.MarkerBytes(mesh.tri_nodes, mesh.node_level,
                                               frame=self.frame)
                self.marker_templates[id(mesh)] = template
            self.mesh_pub.publish(template.render(mesh.node_pos,
                                                  self.get_clock().now().to_msg()))
            self.meshes_sent += 1

        def stats(self):
            c = self.sim.counters
            return {'pose_rate_hz': self.poses.rate(self.get_clock().now().nanoseconds),
                    'step_p50_us': self.step_us.percentile(50),
                    'step_p99_us': self.step_us.percentile(99),
                    'missed_deadlines': self.missed, 'dropped_inputs': c.dropped_inputs,
                    'stale_or_reordered_poses': self.stale,
                    'malformed_poses': self.malformed, 'jumps': c.jumps,
                    'reanchors': c.reanchors,
                    'subdivisions': c.subdivisions, 'coarsenings': c.coarsenings,
                    'resets': c.resets, 'steps': c.steps, 'meshes_sent': self.meshes_sent}

        def publish_diagnostics(self):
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

    return Simulation()


def main(args=None):
    raise SystemExit(run(make_node, name='simulation', doc=DOC, args=args))
