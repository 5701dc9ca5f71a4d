"""One instrument's endpoints on the simulation node: its pose and buttons in, its wrench and
local force model out, its own stamp gate, counts and watchdog.

Instrument `left` reads `left/stylus/pose` and `left/stylus/buttons` and answers
`left/tissue/wrench` and `left/tissue/local_force_model` (frame `left/stylus_base` under the
node's namespace); the unnamed instrument (the default) keeps today's topics. The physics of
every instrument is one `core.simulator.Simulator` (`Simulator.step(..., instrument=i)`).
"""
import time

from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Joy

from hapticsub_interfaces.msg import LocalForceModel

from hapticsub_ros.nodes import convert
from hapticsub_ros.nodes.interface import FORCE_MODEL_TOPIC
from hapticsub_ros.nodes.runner import until_shutdown
from hapticsub_ros.nodes.stamp_gate import StampGate
from hapticsub_ros.nodes.stats import RateMeter

#: The stylus button that closes the grasper (`sensor_msgs/Joy.buttons` index).
GRASP_BUTTON = 0


class InstrumentPort:
    """The topics of instrument `index` (named `name`) on `node` (the simulation node: its
    `on_pose(data, port)` steps the tissue)."""

    def __init__(self, node, index, name, *, pose_qos, base_frame, stale_ns):
        self.node, self.index, self.name = node, index, name
        prefix = f'{name}/' if name else ''
        namespace = node.get_namespace().rstrip('/') + (f'/{name}' if name else '')
        self.frame = convert.frame_id(namespace, base_frame)
        best_effort = qos_profile_sensor_data
        self.wrench_pub = node.create_publisher(WrenchStamped, prefix + 'tissue/wrench',
                                                best_effort)
        self.model_pub = node.create_publisher(LocalForceModel, prefix + FORCE_MODEL_TOPIC,
                                               best_effort)
        self.wrench_out = convert.wrench_bytes(self.frame)
        self.model_out = convert.LocalModelBytes(self.frame)
        # Raw: the pose is read from its CDR bytes (convert.read_pose), no message object.
        node.create_subscription(PoseStamped, prefix + 'stylus/pose',
                                 until_shutdown(self.on_pose), pose_qos, raw=True)
        node.create_subscription(Joy, prefix + 'stylus/buttons',
                                 until_shutdown(self.on_buttons),
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.gate = StampGate(stale_ns)
        self.poses = RateMeter()
        self.malformed = 0
        self.bad_buttons = 0
        self.button = False
        self.last_pose_s = None     # monotonic time of its last pose [s]
        self.live = False           # poses within the watchdog's time

    def on_pose(self, data):
        self.node.on_pose(data, self)

    def arrived(self, now_s):
        """A pose arrived at `now_s` (monotonic [s]); True when it revives the port."""
        self.last_pose_s = now_s
        revived = not self.live
        self.live = True
        return revived

    def quiet_for(self, now_s):
        """How long its poses have stopped [s] (inf before the first)."""
        return float('inf') if self.last_pose_s is None else now_s - self.last_pose_s

    def on_buttons(self, msg):
        """The first button closes the grasper (`Simulator.set_grasp`); a message without
        it is said in one line (the first time) and counted, and changes nothing."""
        node = self.node
        if len(msg.buttons) <= GRASP_BUTTON:
            self.bad_buttons += 1
            if self.bad_buttons == 1:
                node.get_logger().warning(
                    f"instrument '{self.name}': a stylus/buttons message with "
                    f'{len(msg.buttons)} buttons (the grasper is button {GRASP_BUTTON}): '
                    'ignored, counted in bad_button_messages')
            return
        closed = bool(msg.buttons[GRASP_BUTTON])
        if closed == self.button:
            return
        self.button = closed
        event = node.sim.set_grasp(self.index, closed)
        node.record_input(self, event, list(msg.buttons))
        if event:
            node.on_grasp_event(self, event)

    def stats(self, sim, now_ns):
        """This instrument's counts for /diagnostics and the stats file."""
        inst = sim.instruments[self.index]
        c = inst.counts
        return {'pose_rate_hz': self.poses.rate(now_ns), 'live': self.live,
                'in_contact': inst.touching, 'grasped': inst.grasp is not None,
                'steps': c.steps, 'dropped_inputs': c.dropped_inputs, 'jumps': c.jumps,
                'reanchors': c.reanchors, 'grasps': c.grasps, 'slips': c.slips,
                'released_when_quiet': c.releases,
                'stale_or_reordered_poses': self.gate.refused,
                'malformed_poses': self.malformed, 'bad_button_messages': self.bad_buttons}


def now_s():
    """The watchdog's clock [s] (monotonic)."""
    return time.monotonic()


class InstrumentEvents:
    """The simulation node's words on its instruments: grasps, slips and quiet ones (a
    mixin of `simulation_node.Simulation`: its `sim`, `ports` and logger)."""

    @staticmethod
    def _who(port):
        return f"instrument '{port.name}': " if port.name else ''

    def on_grasp_event(self, port, event):
        """Say a grasp, its opening or its slip (a slip as a warning)."""
        inst = self.sim.instruments[port.index]
        if event == 'slip':
            self.get_logger().warning(
                f'{self._who(port)}the grasp slipped: its force passed grasp_max_force_n = '
                f'{self.sim.grasp_max_force:g} N (slip {inst.counts.slips})')
        else:
            self.get_logger().info(f'{self._who(port)}{event} at coarse node '
                                   f'{inst.tracker.node}')

    def watch_instruments(self):
        """An instrument whose poses stopped for instrument_timeout_s is released (its
        contact and grasp end, the tissue relaxes) and no longer shares the haptic
        period."""
        now = now_s()
        for port in self.ports:
            if port.live and port.quiet_for(now) > self.quiet_after_s:
                port.live = False
                touching = self.sim.instruments[port.index].touching
                self.sim.release(port.index)
                self.record_input(port, 'quiet')
                self.get_logger().warning(
                    f"instrument '{port.name}': no pose for {self.quiet_after_s:g} s"
                    + (': its contact released' if touching else ''))
