"""The simulation node class: stylus/pose in, tissue/wrench and tissue/local_force_model out.

Imported by `nodes/simulation.py`'s main() only after `--help` (this module imports rclpy).
The physics is `core.simulator.Simulator`; this class converts messages and keeps counts.
"""
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from hapticsub_ros.core.contact.ball import check_radius
from hapticsub_ros.core.choices import AUTO_RINGS
from hapticsub_ros.core.files.atomic_files import WriteError, write_json
from hapticsub_ros.core.files.config import ConfigError, load_scene, load_tissue
from hapticsub_ros.core.sim.force_curve import ForceCurve, model_of
from hapticsub_ros.core.surface.mesh import MeshError
from hapticsub_ros.core.sim.simulator import build_simulator, missing_node_factors
from hapticsub_ros.nodes import convert, interface
from hapticsub_ros.nodes.interface import FORCE_MODEL_TOPIC
from hapticsub_ros.nodes.params import check_changes, declare, declare_common, \
    declare_tissue, resolve_tissue
from hapticsub_ros.nodes.stats import Window, health
from hapticsub_ros.nodes.runner import until_shutdown
from hapticsub_ros.nodes.instrument_port import InstrumentEvents, InstrumentPort, now_s


def port_names(ports):
    """True when the instruments are named (each then has its own diagnostics)."""
    return bool(ports[0].name)


def load_simulator(node):
    """Parameters -> (scene, tissue, a warmed-up Simulator), or SystemExit with the reason."""
    scene_name = declare(node, 'scene')
    tissue_name = declare(node, 'tissue')
    rings = declare(node, 'rings')
    integrator = declare(node, 'integrator')
    contact = declare(node, 'contact')
    radius = declare(node, 'tool_radius_m')
    instruments = [str(n) for n in declare(node, 'instruments')]
    tissue_name = resolve_tissue(node, tissue_name, sys.argv)
    try:
        scene = load_scene(scene_name)
        tissue = load_tissue(tissue_name or scene.tissue)
        sim = build_simulator(scene, tissue, rings=None if rings == -1 else rings,
                              method=integrator or None, contact_kind=contact or None,
                              tool_radius=None if radius == -1.0 else
                              check_radius(radius, 'tool_radius_m'),
                              instruments=instruments)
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


class Simulation(Node, InstrumentEvents):
    """One haptic step per pose of any instrument (each pose steps h / the instruments
    with poses coming, so the tissue keeps real time); each instrument's wrench out with
    its pose's stamp (`instrument_port.py`)."""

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
        max_jump = declare(self, 'max_jump_m')
        for inst in self.sim.instruments:
            inst.filter.max_jump = max_jump
        self.add_on_set_parameters_callback(self.on_parameters)
        self.step_us = Window(size=1000)
        self.all_steps = [] if self.stats_file else None
        self.missed = 0
        self.meshes_sent = 0
        self.get_logger().info(
            f'ready: scene {self.scene.name}, tissue {self.tissue.name}, '
            f'{self.sim.coarse.n_nodes} nodes, rings '
            f"{'auto' if self.sim.rings == AUTO_RINGS else self.sim.rings}, "
            f'integrator {self.sim.config.stepper.method}, contact '
            f'{self.sim.contact_kind}; force curve for the local '
            f'model in {curve_s:.2f} s' + (
                f"; instruments {', '.join(p.name for p in self.ports)}"
                if len(self.ports) > 1 or self.ports[0].name else ''))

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
        base_frame = declare(self, 'base_frame')
        self.frame = convert.frame_id(self.get_namespace(), base_frame)
        pose_qos = QoSProfile(depth=declare(self, 'pose_queue_depth'),
                              reliability=ReliabilityPolicy.BEST_EFFORT,
                              durability=DurabilityPolicy.VOLATILE)
        # Out-of-order and repeated stamps are always dropped; an absolute age only with
        # stale_s > 0 (it needs the hosts' clocks in sync). The pose is read from its CDR
        # bytes and the wrench published as bytes (convert.StampedBytes): no message
        # objects in the 1 kHz loop (docs/nodes.md).
        stale_ns = int(declare(self, 'stale_s') * 1e9)
        self.ports = [InstrumentPort(self, i, inst.name, pose_qos=pose_qos,
                                     base_frame=base_frame, stale_ns=stale_ns)
                      for i, inst in enumerate(self.sim.instruments)]
        self.gate = self.ports[0].gate
        self.shared = len(self.ports) > 1
        self.quiet_after_s = declare(self, 'instrument_timeout_s')
        if self.shared or self.ports[0].name:
            self.create_timer(0.02, until_shutdown(self.watch_instruments))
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

    def on_pose(self, data, port):
        t0 = time.perf_counter_ns()
        parsed = convert.read_pose(data)
        if parsed is None:  # malformed bytes from a broken peer: dropped, counted
            port.malformed += 1
            return
        sec, nanosec, tip = parsed
        stamp = sec * 1_000_000_000 + nanosec
        # Aged by the system clock the stamps come from, not the ROS clock (use_sim_time).
        if not port.gate.admit(stamp, time.time_ns() if port.gate.max_age_ns else 0):
            return   # out of order or too old: never integrated
        h = None
        if self.shared:   # the instruments' poses share the haptic period
            if port.arrived(now_s()):
                self.get_logger().info(f"instrument '{port.name}': poses coming")
                self.record_input(port, 'live')
            h = self.sim.h / max(1, sum(p.live for p in self.ports))
        force = self.sim.step(tip, stamp * 1e-9, instrument=port.index, h=h)
        if force is None:
            return  # dropped and counted by the simulator; the device ramps down
        event = self.sim.info.event
        if event == 'reanchor':
            after = self.sim.instruments[port.index].filter.reanchor_after
            self.get_logger().warning(
                f'{self._who(port)}the stylus jumped and {after} '
                f'poses confirmed it: re-anchored at ({tip[0]:.4f}, {tip[1]:.4f}, '
                f'{tip[2]:.4f}) m, contact released (re-anchor {self.sim.counters.reanchors})')
        elif event == 'slip':
            self.on_grasp_event(port, event)
        wrench = port.wrench_out.render(sec, nanosec, force[0], force[1], force[2])
        port.wrench_pub.publish(wrench)
        local = model_of(self.sim, self.curve, tip, force, stamp, port.index)
        model = port.model_out.render_model(local)
        port.model_pub.publish(model)
        dt_us = (time.perf_counter_ns() - t0) * 1e-3
        if self.recorder is not None:
            self.record(port, data, stamp, tip, wrench, force, dt_us, model)
        self.step_us.add(dt_us)
        if self.all_steps is not None:
            self.all_steps.append(dt_us)
        self.missed += dt_us > 1e6 * self.sim.h
        port.poses.tick()

    def on_parameters(self, params):
        ok, reason = check_changes(self, params, self.sim.contact >= 0)
        if not ok:
            return SetParametersResult(successful=False, reason=reason)
        for p in params:
            if p.name == 'stale_s':
                for port in self.ports:
                    port.gate.max_age_ns = int(p.value * 1e9)
            elif p.name == 'max_jump_m':
                for inst in self.sim.instruments:
                    inst.filter.max_jump = float(p.value)
        return SetParametersResult(successful=True)

    def on_reset(self, _request, response):
        """std_srvs/Trigger: back to the coarse mesh at rest, no contact, zero force; a new
        contact starts once the stylus has left the tissue."""
        self.sim.reset(from_outside=True)
        response.success = True
        response.message = 'reset to the rest state'
        self.get_logger().info(response.message)
        return response

    def record(self, port, pose, stamp, tip, wrench, force, dt_us, model):
        """`pose`, `wrench` and `model` are the serialised messages as received and sent,
        under the instrument's name in the bag (recording/hands.py)."""
        now = self.get_clock().now().nanoseconds
        prefix = f'{port.name}/' if port.name else ''
        self.record_step(self.recorder, self.sim, now, stamp, tip, force, dt_us, live=False,
                         prefix=prefix)
        bag = self.recorder.bag
        bag.write(prefix + 'stylus/pose', now, pose)
        bag.write(prefix + 'tissue/wrench', now, wrench)
        bag.write(prefix + FORCE_MODEL_TOPIC, now, model)

    def record_input(self, port, event, buttons=None):
        """Record what came between steps (recording/hands.py's input events: after the
        step count now), and a buttons message as it came."""
        if self.recorder is None:
            return
        now = self.get_clock().now().nanoseconds
        prefix = f'{port.name}/' if port.name else ''
        stamp = max(0, port.gate.last)
        if buttons is not None and port.name:
            self.recorder.buttons(now, stamp, buttons, prefix)
        if event:
            self.recorder.event(now, stamp, event, self.sim.instruments[port.index].tracker.node,
                                self.sim.mesh.n_nodes, self.sim.counters.steps, prefix=prefix)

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
        now = self.get_clock().now().nanoseconds
        return {'pose_rate_hz': sum(p.poses.rate(now) for p in self.ports),
                'step_p50_us': self.step_us.percentile(50),
                'step_p99_us': self.step_us.percentile(99),
                'missed_deadlines': self.missed, 'dropped_inputs': c.dropped_inputs,
                'stale_or_reordered_poses': sum(p.gate.refused for p in self.ports),
                'malformed_poses': sum(p.malformed for p in self.ports), 'jumps': c.jumps,
                'reanchors': c.reanchors,
                'subdivisions': c.subdivisions, 'coarsenings': c.coarsenings,
                'resets': c.resets, 'steps': c.steps, 'meshes_sent': self.meshes_sent}

    def publish_diagnostics(self):
        values = self.stats()
        steps = values['steps'] - self.reported[0]
        missed = values['missed_deadlines'] - self.reported[1]
        self.reported = (values['steps'], values['missed_deadlines'])
        # Poses are expected at the haptic rate (from each instrument) once they arrive.
        live = sum(p.live for p in self.ports) if self.shared else 1
        level, message = health(pose_rate_hz=values['pose_rate_hz'] if steps else None,
                                expected_hz=max(1, live) / self.sim.h, missed=missed,
                                steps=steps)
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        name = self.get_fully_qualified_name()
        msg.status = [convert.status(f'hapticsub: {name}', f'{name} ({self.scene.name})',
                                     values, level=level, message=message)]
        now = self.get_clock().now().nanoseconds
        for port in self.ports if port_names(self.ports) else ():
            values = port.stats(self.sim, now)
            quiet = self.shared and not values['live']
            msg.status.append(convert.status(
                f'hapticsub: {name}/{port.name}', f'{name} instrument {port.name}', values,
                level=1 if quiet else 0, message='no poses' if quiet else 'ok'))
        self.diag_pub.publish(msg)

    def destroy_node(self):
        if self.recorder is not None:
            self.recorder.close()
        if self.stats_file:
            data = self.stats()
            data['events'] = self.sim.events
            if port_names(self.ports):
                now = self.get_clock().now().nanoseconds
                data['instruments'] = {p.name: p.stats(self.sim, now) for p in self.ports}
            data['step_us'] = self.all_steps
            _write_stats(self.get_logger(), self.stats_file, data)
        return super().destroy_node()


def _write_stats(logger, path, data):
    """The run's statistics into `path` (JSON); a failure is one logged line and the node's
    clean-up goes on."""
    try:
        write_json(path, data, default=float)
    except WriteError as exc:
        logger.error(str(exc))
