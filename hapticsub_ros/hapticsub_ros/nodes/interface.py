"""Each node's interface declared once: parameters and topics, with units, ranges, choices,
QoS, rate and run-time effect.

The tables feed `params.declare` (descriptor, range, choices, read-only), the run-time
checks, `--help`, and the tables of docs/nodes.md (`python -m hapticsub_ros.nodes.interface
docs/nodes.md` rewrites them; test_interface.py fails when the page and the code disagree).
"""
from dataclasses import dataclass
import sys

from hapticsub_ros.core.files.atomic_files import write_text
from hapticsub_ros.core.choices import AUTO_RINGS, CONTACTS, FORCE_MODES, INTEGRATORS
from hapticsub_ros.devices.backends import KINDS
from hapticsub_ros.devices.scripted import SCENE_DEFAULTS, TRAJECTORIES


@dataclass(frozen=True)
class Param:
    """One parameter. `default` None: computed at start-up, as `default_text` says.
    `runtime` empty: read-only (refused at run time with the reason); else what a change
    does while the node runs. `looser` (LOOSER, LOOSER_OFF) marks a safety limit and the
    direction that loosens it: its start value is then a ceiling at run time
    (params.check_ceiling)."""

    name: str
    default: object
    description: str
    unit: str = ''
    low: float = None
    high: float = None
    choices: tuple = ()
    runtime: str = ''
    default_text: str = ''
    looser: str = ''

    @property
    def effect(self):
        """What a run-time change does, with the ceiling of a safety limit (`looser`)."""
        if not self.looser:
            return self.runtime
        what = '' if self.looser == LOOSER else ', 0 (off) the loosest'
        return (f'{self.runtime}; a safety limit (a higher value is looser{what}): it may '
                'be lowered, and raised again up to its start value, never beyond (refused '
                'with the reason)')

    def shown_default(self):
        if self.default is None:
            return self.default_text
        return repr(self.default) if isinstance(self.default, str) else str(self.default)

    def allowed(self):
        if self.choices:
            return ' / '.join(self.choices)
        if self.low is not None:
            return f'{self.low:g} .. {self.high:g}'
        return ''


@dataclass(frozen=True)
class Topic:
    """One topic a node publishes (`out`) or subscribes to (`in`)."""

    name: str
    type: str
    direction: str
    qos: str
    rate: str


# The direction that loosens a safety limit (Param.looser): a higher value; a higher
# value with 0 meaning off, the loosest.
LOOSER, LOOSER_OFF = 'higher', 'higher, 0 = off'

# The device-side force model's topic (hapticsub_interfaces/msg/LocalForceModel), relative.
FORCE_MODEL_TOPIC = 'tissue/local_force_model'

COMMON = (
    Param('run_duration_s', 0.0, 'stop after this long; 0 runs until shut down', 's', 0.0, 1e9),
    Param('executor', 'events', 'EventsExecutor, or SingleThreadedExecutor for comparison',
          choices=('events', 'single')),
)

SENSOR = 'best effort, keep last (sensor data QoS)'

DEVICE_DRIVER = (
    Param('backend', 'scripted', 'stylus backend', choices=KINDS),
    Param('rate_hz', 1000.0, 'pose rate', 'Hz', 1.0, 10000.0),
    Param('scene', 'flat_patch', "scene whose device section and contact node set the script "
          "('' = none; scripted)"),
    Param('trajectory', None, 'scripted trajectory (grasp: press, close the first button, '
          'lift depth above the surface, hold, open)', choices=TRAJECTORIES,
          default_text=f"the scene's, else {SCENE_DEFAULTS['trajectory']!r}"),
    Param('depth', None, 'scripted depth below the surface', 'm', 0.0, 1.0,
          default_text=f"the scene's, else {SCENE_DEFAULTS['depth']}"),
    Param('ramp_s', None, 'scripted ramp duration', 's', 1e-3, 1e4,
          default_text=f"the scene's, else {SCENE_DEFAULTS['ramp_s']}"),
    Param('hold_s', None, 'scripted hold duration', 's', 0.0, 1e5,
          default_text=f"the scene's, else {SCENE_DEFAULTS['hold_s']}"),
    Param('seed', 0, 'random-walk seed (scripted)'),
    Param('press_at_m', None, 'where the script presses: a point on the rest surface, pressed '
          "along the normal there (scripted; two drivers press two places)", 'm',
          default_text="the scene's contact node at rest"),
    Param('device_name', 'Default Device', 'OpenHaptics device to open (openhaptics)'),
    Param('device_offset_m', [0.0, 0.0, 0.0], "where the device's origin (the centre of its "
          'workspace) lies in base_frame (openhaptics; default: on the tissue surface at the '
          "patch's centre, as in the paper's set-up)", 'm'),
    Param('workspace_scale', 1.0, 'device motion to stylus motion (openhaptics; position '
          'only, forces are rendered as computed)', '', 0.01, 100.0),
    Param('bag_path', '', 'rosbag2 folder to replay (bag)'),
    Param('bag_rate', 1.0, 'bag replay speed factor', '', 1e-3, 1e3),
    Param('bag_pace', 'sequence', 'sequence: every recorded pose once, in order (a late tick '
          'delays the rest); clock: the latest pose due, as a live device', choices=(
              'sequence', 'clock')),
    Param('max_force_n', 8.0, "force clamp (with openhaptics: at most the device's nominal peak "
          'force)', 'N', 0.0, 100.0,
          runtime='the commanded force respects it at the next tick', looser=LOOSER),
    Param('wrench_timeout_s', 0.05, 'a wrench or force model older than this is stale (its '
          "age on the force loop's monotonic clock, from its arrival: no peer's clock or "
          'stamp enters it)', 's', 1e-3, 10.0,
          runtime='the next staleness test uses it', looser=LOOSER),
    Param('ramp_down_s', 0.1, 'ramp of a stale (or disabled) force to zero, and of the force '
          'back in after enable_force', 's', 1e-3, 10.0,
          runtime='the next ramp uses it (longer leaves a stale force on longer)',
          looser=LOOSER),
    Param('force_model', 'local', 'local: each tick renders the last local force model at the '
          "device's position now (no round trip in the loop); echo: the last wrench as it "
          'came', choices=FORCE_MODES),
    Param('passivity', True, 'passivity observer and controller on the hand (the energy given '
          'to the hand never exceeds what it put in)'),
    Param('passivity_max_damping', 5.0, "the passivity controller's damping bound", 'N s/m',
          0.0, 100.0),
    Param('force_log', '', "append every tick's time [ns], position [m] and commanded force "
          "[N] there, 7 little-endian values (int64, 6 float64) ('' = no); the time is wall "
          "time read at the loop's start and carried on by the monotonic clock"),
    Param('wait_subscribers', 1, 'hold a finite script until this many stylus/pose '
          'subscribers and a tissue/wrench publisher (with force_model local: and a '
          'tissue/local_force_model one) are matched; 0: no hold', '', 0, 100),
    Param('wait_timeout_s', 20.0, 'start the script anyway after this long', 's', 0.0, 3600.0),
    Param('deaf_after_s', 4.0, 'a simulation matched both ways that answers none of the '
          'poses for this long means this participant went deaf: reported, and the ROS side '
          'recreated (the force loop runs on at zero force); doubled after each rebuild '
          'that did not help, up to 60 s. Longer than the participant lease of the '
          "package's transport (3 s), so that a killed simulation is unmatched first", 's',
          0.2, 600.0),
    Param('base_frame', 'stylus_base', 'frame of poses, buttons and force commands, under the '
          "node's namespace (left/stylus_base)"),
    Param('stats_file', '', "write round-trip latencies and counts there at exit ('' = no)"),
) + COMMON

DEVICE_DRIVER_TOPICS = (
    Topic('stylus/pose', 'geometry_msgs/msg/PoseStamped', 'out', SENSOR, 'rate_hz (1 kHz)'),
    Topic('stylus/buttons', 'sensor_msgs/msg/Joy', 'out', 'reliable, depth 10', 'on change'),
    Topic('stylus/force_command', 'geometry_msgs/msg/WrenchStamped', 'out', SENSOR,
          '100 Hz echo of the commanded force'),
    Topic('tissue/wrench', 'geometry_msgs/msg/WrenchStamped', 'in', SENSOR, 'one per pose'),
    Topic(FORCE_MODEL_TOPIC, 'hapticsub_interfaces/msg/LocalForceModel', 'in', SENSOR,
          'one per pose'),
    Topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 'out', 'reliable, depth 10',
          '1 Hz'),
)

SIMULATION = (
    Param('scene', 'flat_patch', 'scene name or file'),
    Param('tissue', '', "tissue name or file ('' = the scene's, or the tissue file given "
          'with --params-file)'),
    Param('rings', -1, "rings subdivided around the contact (-1 = the scene's, "
          f"{AUTO_RINGS} = auto: chosen from the contact's depth and the tool's size)", '',
          AUTO_RINGS, 6),
    Param('integrator', '', "'' = the scene's", choices=('',) + INTEGRATORS),
    Param('contact', '', "'' = the scene's; point: the surface point under the tip is held "
          '(a slide has no bumps); node: the nearest node (the paper)',
          choices=('',) + CONTACTS),
    Param('tool_radius_m', -1.0, "radius of a ball-tipped tool (-1 = the scene's "
          'tool.radius, else 0: a point); with subdivision the tissue needs a table for '
          'it (hapticsub calibrate --tool-radius)', 'm', -1.0, 1.0),
    Param('instruments', [''], "the instruments on the tissue, a namespace each: 'left' "
          'reads left/stylus/pose and left/stylus/buttons, answers left/tissue/wrench and '
          "left/tissue/local_force_model; [''] = one stylus on the node's own topics"),
    Param('instrument_timeout_s', 0.1, 'a named instrument whose poses stopped this long is '
          'released (its contact and grasp end) and no longer shares the haptic period',
          's', 1e-3, 60.0),
    Param('mesh_rate_hz', 30.0, 'tissue/mesh rate while subscribed', 'Hz', 0.1, 240.0),
    Param('record_bag', '', "record every haptic step, pose and wrench into this new bag "
          "folder ('' = no)"),
    Param('record_storage', 'mcap', 'bag storage', choices=('mcap', 'sqlite3')),
    Param('max_jump_m', 0.05, 'a pose further than this from the last accepted one (more '
          'than 5 m/s allows) is a jump', 'm', 1e-4, 1.0,
          runtime='the next pose is judged with it', looser=LOOSER),
    Param('stale_s', 0.0, "drop poses older than this, by the host's system clock against "
          "the pose's stamp, never the node's ROS clock (0 = off; needs the hosts' clocks "
          'in sync)', 's', 0.0, 10.0, runtime='the next pose is judged with it',
          looser=LOOSER_OFF),
    Param('pose_queue_depth', 5, 'stylus/pose queue (raise it for a regression replay on a '
          'loaded machine)', '', 1, 100000),
    Param('base_frame', 'stylus_base', "frame of wrenches and meshes, under the node's "
          'namespace'),
    Param('stats_file', '', "write step times, events and counters there at exit ('' = no)"),
) + COMMON

SIMULATION_TOPICS = (
    Topic('stylus/pose', 'geometry_msgs/msg/PoseStamped', 'in', SENSOR + ', pose_queue_depth',
          '1 kHz'),
    Topic('stylus/buttons', 'sensor_msgs/msg/Joy', 'in', 'reliable, depth 10',
          'on change: button 0 closes the grasper (grasp_max_force_n: it slips)'),
    Topic('tissue/wrench', 'geometry_msgs/msg/WrenchStamped', 'out', SENSOR,
          'one per pose, stamped with it (each instrument: under its namespace)'),
    Topic(FORCE_MODEL_TOPIC, 'hapticsub_interfaces/msg/LocalForceModel', 'out', SENSOR,
          'one per pose, with its wrench (below)'),
    Topic('tissue/mesh', 'visualization_msgs/msg/Marker', 'out',
          'reliable, transient local, depth 1', 'mesh_rate_hz, only while subscribed'),
    Topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 'out', 'reliable, depth 10',
          '1 Hz'),
)

TISSUE = tuple(
    Param(f'tissue.{key}', None, f'{what}, from the tissue file', unit,
          default_text='the tissue file\'s')
    for key, what, unit in (('name', 'tissue name', ''), ('home_stiffness', 'Kh', 'N/m'),
                            ('mesh_stiffness', 'Km', 'N/m'), ('node_mass', 'node mass', 'kg'),
                            ('damping', 'velocity damping per node', 'N s/m'),
                            ('grasp_max_force_n', 'a grasp slips above this force', 'N'),
                            ('home_stiffening', 'home-spring stiffening b_h (0: linear)', '1/m'),
                            ('mesh_stiffening', 'mesh-spring stiffening b_m (0: linear)', ''),
                            ('relaxed_home_stiffness', 'Kh_inf (= Kh: no relaxation)', 'N/m'),
                            ('relaxation_time_s', 'relaxation time tau', 's')))
SIMULATION = SIMULATION + TISSUE

CALIBRATION = (
    Param('tissue', '', "tissue name or file ('' = paper_default, or the tissue file given "
          'with --params-file)'),
    Param('scene', 'flat_patch', 'scene name or file'),
    Param('output', '', "parameter file to write ('' = the tissue file itself in a source "
          'checkout; from an install space $ROS_HOME/hapticsub_ros/tissues/, never '
          'install/share, which the next colcon build overwrites)'),
    Param('report_dir', '', "also write CSV tables and figures there ('' = no)"),
    Param('rings', [1, 2, 3], 'ring counts to tabulate'),
    Param('points', 50, 'x/L grid points', '', 40, 1000),
    Param('ratio', 'paper', "K'm/K'h: paper (Km/Kh), shape, or a number"),
    Param('tool_radius', ['0'], "ball tools to calibrate tables for too: radii in metres or "
          "multiples of the scene's element size ('0.5L', 'L/3'); '0' = the point only"),
) + TISSUE

NODES = {
    'device_driver': (DEVICE_DRIVER, DEVICE_DRIVER_TOPICS),
    'simulation': (SIMULATION, SIMULATION_TOPICS),
    'calibration': (CALIBRATION, ()),
}


def table(node_name):
    """{name: Param} of a node."""
    return {p.name: p for p in NODES[node_name][0]}


def help_text(node_name):
    """The parameter lines of `--help`."""
    import textwrap
    lines = []
    for p in NODES[node_name][0]:
        unit = f' [{p.unit}]' if p.unit else ''
        allowed = f'; {p.allowed()}' if p.allowed() else ''
        effect = f'; run time: {p.effect}' if p.runtime else '; read-only'
        lines += textwrap.wrap(f'{p.description}{unit} (default {p.shown_default()}'
                               f'{allowed}{effect})', width=99,
                               initial_indent=f'  {p.name:<23} ', subsequent_indent=' ' * 26)
    return '\n'.join(lines)


def markdown(node_name):
    """The docs/nodes.md tables of a node (parameters, then topics)."""
    params, topics = NODES[node_name]
    out = [f'<!-- generated: {node_name} (hapticsub_ros/nodes/interface.py) -->',
           '| parameter | default | unit | allowed | at run time | what |',
           '| --- | --- | --- | --- | --- | --- |']
    for p in params:
        out.append(f'| `{p.name}` | {p.shown_default()} | {p.unit} | {p.allowed()} | '
                   f'{p.effect or "read-only"} | {p.description} |')
    if topics:
        out += ['', '| topic | type | in/out | QoS | rate |', '| --- | --- | --- | --- | --- |']
        out += [f'| `{t.name}` | {t.type} | {t.direction} | {t.qos} | {t.rate} |'
                for t in topics]
    out.append(f'<!-- end: {node_name} -->')
    return '\n'.join(out)


def rewrite(page):
    """`page` with every generated block replaced by the current tables."""
    for name in NODES:
        start, end = f'<!-- generated: {name} ', f'<!-- end: {name} -->'
        if start in page:
            a = page.index(start)
            b = page.index(end) + len(end)
            page = page[:a] + markdown(name) + page[b:]
    return page


if __name__ == '__main__':
    path = sys.argv[1] if len(sys.argv) > 1 else 'docs/nodes.md'
    with open(path) as fh:
        text = fh.read()
    write_text(path, rewrite(text))
