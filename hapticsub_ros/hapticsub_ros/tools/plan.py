"""The bring-up plan: which node processes a bring-up starts, in which namespace, with which
parameters. One plan for both starters: `hapticsub bringup` turns each entry into argv
(`entry_argv`), `launch/hapticsub.launch.py` into `launch_ros.actions.Node` keyword
arguments (`node_kwargs`); every inconsistency of the choices is refused here, with one line,
before either starts anything.

No rclpy and no `launch` here: the plan is data (parameters typed as the nodes declare them:
a list stays a list).
"""
from dataclasses import dataclass, field

from hapticsub_ros.core.errors import InputError
from hapticsub_ros.devices.backends import KINDS

PACKAGE = 'hapticsub_ros'

# The arguments of launch/hapticsub.launch.py: (name, default, description, choices or
# None). `hapticsub bringup` takes the same choices (its options with '-' for '_').
LAUNCH_ARGUMENTS = (
    ('namespace', '', 'ROS namespace of the device pair (/left, /right): topics, frames and '
     'services go under it', None),
    ('backend', 'scripted', 'stylus backend of the device driver', list(KINDS)),
    ('bag_path', '', 'rosbag2 folder to replay with backend:=bag', None),
    ('params_file', '', 'a ROS parameter file for the simulation, e.g. a tissue file '
     '(config/tissues/NAME.yaml); empty: none', None),
    ('tissue', '', "tissue name or file ('' = the scene's, or the params_file's tissue)", None),
    ('scene', 'flat_patch', 'scene name (flat_patch, hemisphere, organ_cap, haptics_only) or '
     'file', None),
    ('rviz', 'false', 'also start RViz with config/hapticsub.rviz', ['true', 'false']),
    ('instruments', '', "several instruments on one tissue, names separated by spaces "
     "('left right'); empty: one stylus", None),
    ('device_names', '', 'with backend:=openhaptics: the device of each instrument (of the '
     'one stylus without instruments), separated by spaces', None),
)


@dataclass(frozen=True)
class PlannedNode:
    """One node process of a bring-up."""

    executable: str
    """The package's console script (`simulation`, `device_driver`)."""
    namespace: str
    """ROS namespace ('' = the root)."""
    parameters: dict = field(default_factory=dict)
    """Parameter name -> value, typed as the node declares it (lists as lists) [SI]."""
    params_file: str = ''
    """A ROS parameter file read before `parameters` ('' = none)."""
    instrument: str = ''
    """The instrument a driver serves ('' = the single stylus, or the simulation)."""

    @property
    def label(self):
        """The name its output is prefixed with: `device_driver/left`, `simulation`."""
        return f'{self.executable}/{self.instrument}' if self.instrument else self.executable


def bringup_plan(*, scene='flat_patch', tissue='', backend='scripted', bag_path='',
                 namespace='', params_file='', instruments=(), device_names=()):
    """The processes of a bring-up: the simulation first, then one device driver, or one
    per instrument in `namespace`/NAME, one simulation serving them all.

    A scripted instrument k presses the rest vertex nearest to 2 k element sizes along x
    from the scene's contact node (`press_place`); with `backend` openhaptics instrument k
    opens `device_names[k]`. `tissue` '' leaves it to the simulation (the params file's
    tissue, else the scene's).

    Returns
    -------
    list of PlannedNode

    Raises
    ------
    InputError
        One line naming the inconsistent choice: an unknown backend, a device-name count
        other than one per instrument, device names or a bag without their backend, an
        instrument name that is not a namespace or repeats.
    """
    instruments, device_names = list(instruments), list(device_names)
    _check(backend, bag_path, instruments, device_names)
    sim_params = {'scene': scene}
    if instruments:
        sim_params['instruments'] = instruments
    if tissue:
        sim_params['tissue'] = tissue
    plan = [PlannedNode('simulation', namespace, sim_params, params_file=params_file)]
    base = {'scene': scene, 'backend': backend}
    if bag_path:
        base['bag_path'] = bag_path
    if not instruments:
        single = dict(base, **({'device_name': device_names[0]} if device_names else {}))
        return plan + [PlannedNode('device_driver', namespace, single)]
    for k, name in enumerate(instruments):
        params = dict(base)
        if backend == 'scripted':
            params['press_at_m'] = press_place(scene, k)
        elif backend == 'openhaptics':
            params['device_name'] = device_names[k]
        plan.append(PlannedNode('device_driver', f"{namespace.rstrip('/')}/{name}", params,
                                instrument=name))
    return plan


def _check(backend, bag_path, instruments, device_names):
    """InputError, one line, for choices that do not fit together."""
    # Imported here: core.instruments pulls in the contact stack (numpy, numba kernels),
    # which a launch file's import of this module does not need.
    from hapticsub_ros.core.sim.instruments import check_instruments
    if backend not in KINDS:
        raise InputError(f"backend must be one of {', '.join(KINDS)}, got {backend!r}")
    if instruments:
        check_instruments(instruments)
    if bag_path and backend != 'bag':
        raise InputError(f'a bag path is for backend bag, not {backend}')
    if backend == 'bag' and not bag_path:
        raise InputError('backend bag needs a bag path')
    if device_names and backend != 'openhaptics':
        raise InputError(f'device names are for backend openhaptics, not {backend}')
    # One device name per instrument: required with openhaptics and instruments; for
    # the one stylus at most one (else its default device).
    wanted = len(instruments) if instruments else 1
    needed = backend == 'openhaptics' and bool(instruments)
    if len(device_names) > wanted or needed and len(device_names) != wanted:
        who = f"instruments {', '.join(instruments)}" if instruments else 'one stylus'
        raise InputError(f'{len(device_names)} device name(s) for {who}: give '
                         'one device name per instrument')


def press_place(scene_name, k):
    """Where scripted instrument k presses [m]: the rest vertex nearest to the contact
    node's rest position plus 2 k L along x, as a list of 3 floats."""
    import numpy as np
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    scene = load_scene(scene_name)
    coarse = scene.build_mesh(load_tissue(scene.tissue))
    goal = coarse.node_rest[scene.contact_node] + [2 * k * coarse.element_size(), 0.0, 0.0]
    node = int(np.argmin(np.linalg.norm(coarse.node_rest - goal, axis=1)))
    return [round(float(v), 9) for v in coarse.node_rest[node]]


def launch_choices(config):
    """`bringup_plan`'s keyword arguments from a launch context's configurations (strings;
    names separated by spaces)."""
    return dict(scene=config.get('scene', 'flat_patch'), tissue=config.get('tissue', ''),
                backend=config.get('backend', 'scripted'), bag_path=config.get('bag_path', ''),
                namespace=config.get('namespace', ''),
                params_file=config.get('params_file', ''),
                instruments=config.get('instruments', '').split(),
                device_names=config.get('device_names', '').split())


def node_kwargs(entry):
    """`launch_ros.actions.Node` keyword arguments of a planned node: the params file first,
    then the planned parameters over it."""
    files = [entry.params_file] if entry.params_file else []
    return dict(package=PACKAGE, executable=entry.executable, name=entry.executable,
                namespace=entry.namespace, output='screen',
                parameters=files + [dict(entry.parameters)])


def argument_value(value):
    """A parameter value as `-p name:=VALUE` text: booleans as true/false, a list as
    `[a, b]` (YAML, which rcl parses back to the list's type)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(argument_value(v) for v in value) + ']'
    return str(value)


def entry_argv(entry):
    """The arguments after the console script: `--ros-args -p k:=v ... -r __ns:=NS
    --params-file F`."""
    argv = ['--ros-args']
    for key, value in entry.parameters.items():
        argv += ['-p', f'{key}:={argument_value(value)}']
    if entry.namespace:
        argv += ['-r', f'__ns:={entry.namespace}']
    if entry.params_file:
        argv += ['--params-file', entry.params_file]
    return argv
