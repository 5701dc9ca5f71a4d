"""Parameter declaration helpers: every parameter declared once, with a descriptor.

`declare` records each parameter's kind and range on the node (`node.parameter_specs`), so
that one check (`check_value`) serves the start-up value and every run-time change: a float
parameter takes an integer literal (`-p max_force_n:=5`, `ros2 param set ... 5`), a value of
the wrong kind or out of range gets one line naming the parameter and what is allowed.
"""
import math

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from hapticsub_ros.nodes.interface import LOOSER_OFF


def kind_of(default):
    if isinstance(default, bool):
        return 'bool'
    if isinstance(default, int):
        return 'int'
    if isinstance(default, float):
        return 'float'
    if isinstance(default, str):
        return 'string'
    if default and all(isinstance(v, float) for v in default):
        return 'floats'
    return 'list'


def check_value(name, value, spec):
    """(ok, reason, value as the node uses it) for `value` of the parameter `name`;
    `spec` = (kind, low, high[, choices])."""
    kind, low, high = spec[:3]
    choices = spec[3] if len(spec) > 3 else ()
    if kind == 'float':
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not math.isfinite(value):
            return False, f"parameter '{name}' must be a finite number, got {value!r}", value
        value = float(value)
    elif kind == 'floats':
        if isinstance(value, (str, bytes)) or not hasattr(value, '__len__') or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in value):
            return False, f"parameter '{name}' must be a list of finite numbers, got " \
                f'{value!r}', value
        value = [float(v) for v in value]
    elif kind == 'int':
        if isinstance(value, bool) or not isinstance(value, int):
            return False, f"parameter '{name}' must be an integer, got {value!r}", value
    elif kind == 'bool' and not isinstance(value, bool):
        return False, f"parameter '{name}' must be true or false, got {value!r}", value
    elif kind == 'string' and not isinstance(value, str):
        return False, f"parameter '{name}' must be a string, got {value!r}", value
    if choices and value not in choices:
        shown = ', '.join(repr(c) if c == '' else c for c in choices)
        return False, f"parameter '{name}' must be one of {shown}, got {value!r}", value
    if low is not None and not low <= value <= high:
        return False, f"parameter '{name}' must be in [{low:g}, {high:g}], got {value!r}", value
    return True, '', value


_FROM_TABLE = object()


def declare(node, name, default=_FROM_TABLE):
    """Declare `name` with a ParameterDescriptor and return its checked current value.

    Everything comes from the node's `interface` table (nodes/interface.py): description,
    unit, range, choices and read-only; `default` is given only where the table says it is
    computed at start-up. Float parameters are dynamically typed so that an
    integer literal is accepted (rclpy refuses it otherwise, with a traceback at start-up);
    their range is then enforced here rather than by rclpy, which checks a float range on
    floats only. A bad value raises SystemExit with one line naming the parameter and what
    is allowed.
    """
    entry = node.interface[name]   # KeyError: a parameter missing from the table
    default = entry.default if default is _FROM_TABLE else default
    unit = f' [{entry.unit}]' if entry.unit else ''
    low, high, choices = entry.low, entry.high, entry.choices
    kind = kind_of(default)
    desc = ParameterDescriptor(description=f'{entry.description}{unit}',
                               read_only=not entry.runtime,
                               dynamic_typing=kind in ('float', 'floats'))
    if choices:
        desc.additional_constraints = 'one of: ' + ', '.join(repr(c) for c in choices)
    if low is not None and kind == 'float':
        desc.floating_point_range = [FloatingPointRange(from_value=low, to_value=high)]
    elif low is not None and kind == 'int':
        desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
    spec = (kind, low, high, choices)
    if not hasattr(node, 'parameter_specs'):
        node.parameter_specs = {}
        node.parameter_start = {}
    node.parameter_specs[name] = spec
    try:
        value = node.declare_parameter(name, default, desc).value
    except Exception as exc:  # noqa: BLE001 - rclpy's type and range errors at start-up
        # Our own line for the value given (rclpy's names the parameter three times).
        given = getattr(node, '_parameter_overrides', {}).get(name)
        ok, reason, _ = (True, '', None) if given is None else \
            check_value(name, given.value, spec)
        raise SystemExit(reason if not ok else f"parameter '{name}': {exc}") from None
    ok, reason, value = check_value(name, value, spec)
    if not ok:
        raise SystemExit(reason)
    node.parameter_start.setdefault(name, value)   # a rebuilt node keeps the first run's
    return value


# Declared by rclpy on every node, outside the interface tables. use_sim_time would put the
# node's clock in the hands of whoever publishes /clock.
NOT_AT_RUN_TIME = {'use_sim_time': "'use_sim_time' cannot change at run time: the node's "
                   'clock is not for a peer to set (restart the node to run on /clock)'}


def check_changes(node, params, in_contact=False):
    """(ok, reason) for a run-time change of `params` (rclpy Parameters) on `node`: a name
    outside its interface table (`use_sim_time` among them), a value out of its range, or
    a safety limit raised above its start value is refused with a one-line reason."""
    for p in params:
        if p.name not in node.interface:
            return False, NOT_AT_RUN_TIME.get(p.name, f"'{p.name}' is not a parameter of "
                                              f'{node.get_name()}: refused at run time')
        spec = getattr(node, 'parameter_specs', {}).get(p.name)
        if spec is not None:
            ok, reason, _value = check_value(p.name, p.value, spec)
            if not ok:
                return False, reason
        ok, reason = check_runtime_change(p.name, p.value, in_contact)
        if not ok:
            return False, reason
        ok, reason = check_ceiling(node.interface[p.name], p.value,
                                   getattr(node, 'parameter_start', {}).get(p.name))
        if not ok:
            return False, reason
    return True, ''


def check_ceiling(param, value, start):
    """(ok, reason) for setting the safety limit `param` (interface.Param) to `value`
    while the node runs: its start value `start` is a ceiling in the direction
    `param.looser` names ('higher'; 'higher, 0 = off': 0 is the loosest of all). A change
    may tighten the limit, and loosen it again up to `start`, never beyond."""
    if not param.looser or start is None:
        return True, ''
    value = float(value)
    off = param.looser == LOOSER_OFF
    if off and start == 0.0:
        return True, ''                 # started off: nothing looser exists
    unit = f' {param.unit}' if param.unit else ''
    if off and value == 0.0:
        return False, (f"'{param.name}' cannot be turned off (0) at run time: it started "
                       f'at {start:g}{unit}, its ceiling (restart the node to loosen it)')
    if value > start:
        return False, (f"'{param.name}' cannot rise above its start value {start:g}{unit} "
                       f'at run time, got {value:g}{unit} (a ceiling: restart the node to '
                       'raise it)')
    return True, ''


def declare_common(node):
    """Declare `run_duration_s` (when > 0, the spin ends after that long) and `executor`."""
    duration = declare(node, 'run_duration_s')
    node.finished = False
    node.exit_code = 0
    node.executor_kind = declare(node, 'executor')
    if duration > 0.0:
        def _stop():
            node.finished = True
        node.create_timer(duration, _stop)
    return duration


def _runtime_ranges():
    from hapticsub_ros.nodes.interface import NODES
    return {p.name: (p.low, p.high, True) for params, _topics in NODES.values()
            for p in params if p.runtime}


# name: (low, high, allowed while in contact), from the interface tables.
RUNTIME = _runtime_ranges()
UNSAFE_IN_CONTACT = ('rings', 'integrator', 'contact', 'tissue', 'scene')


def check_runtime_change(name, value, in_contact):
    """(ok, reason) for setting parameter `name` to `value` while the node runs.

    Stiffness, rings, integrator, scene and tissue change the physics under the hand: they
    are read-only (declared so) and refused here with a reason; bounded safety parameters
    take effect at the next step.
    """
    if name in UNSAFE_IN_CONTACT:
        state = 'while in contact' if in_contact else 'at run time'
        return False, f"'{name}' cannot change {state}: restart the node with the new value"
    if name not in RUNTIME:
        return True, ''
    low, high, _ = RUNTIME[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not (low <= float(value) <= high):
        return False, f"'{name}' must be a number in [{low:g}, {high:g}], got {value!r}"
    return True, ''


def params_files(argv):
    """The `--params-file PATH` arguments inside the --ros-args blocks of `argv`."""
    out, in_ros = [], False
    for i, arg in enumerate(argv):
        if arg == '--ros-args':
            in_ros = True
        elif arg == '--':
            in_ros = False
        elif in_ros and arg == '--params-file' and i + 1 < len(argv):
            out.append(argv[i + 1])
    return out


def tissue_from_params_files(argv):
    """The last --params-file that is a tissue file (it holds tissue.home_stiffness under
    some node key), or ''. Its constants arrive as parameter overrides; the node loads the
    same file to get its tables too."""
    import yaml
    found = ''
    for path in params_files(argv):
        try:
            with open(path, encoding='utf-8') as fh:
                doc = yaml.safe_load(fh)
        except (OSError, yaml.YAMLError):
            continue   # rcl has already refused a file it cannot read
        for entry in (doc or {}).values() if isinstance(doc, dict) else ():
            params = entry.get('ros__parameters', {}) if isinstance(entry, dict) else {}
            if isinstance(params, dict) and isinstance(params.get('tissue'), dict) and \
                    'home_stiffness' in params['tissue']:
                found = path
    return found


def resolve_tissue(node, name, argv):
    """The tissue to load: the `tissue` parameter's name or path, or a tissue file given
    with --params-file; both naming different tissues is an error naming the two."""
    import os
    from hapticsub_ros.core.files.config import resolve
    from_file = tissue_from_params_files(argv)
    if from_file and name and os.path.abspath(resolve('tissue', name)) != \
            os.path.abspath(from_file):
        raise SystemExit(f"parameter 'tissue' is {name!r} but --params-file {from_file} is "
                         'another tissue file: give one of the two')
    return from_file or name


def declare_tissue(node, tissue):
    """The loaded tissue's constants as read-only parameters (`ros2 param get
    /simulation tissue.home_stiffness`); a -p override that disagrees with the file is an
    error (the file is the single source of the tissue)."""
    law = tissue.law    # stiffening and relaxation (core/laws.py): linear, elastic if absent
    laws = {'home_stiffening': float(law.home_b), 'mesh_stiffening': float(law.mesh_b),
            'relaxed_home_stiffness': tissue.relaxed_stiffness(),
            'relaxation_time_s': float(law.relax_tau)}
    for key in ('name', 'home_stiffness', 'mesh_stiffness', 'node_mass', 'damping',
                'grasp_max_force_n') + tuple(laws):
        value = laws[key] if key in laws else getattr(tissue, key)
        got = declare(node, f'tissue.{key}', value)
        if got != value:
            raise SystemExit(f"parameter 'tissue.{key}' = {got!r} disagrees with "
                             f'{tissue.path} ({value!r}): change the tissue file instead')
