"""Parameter declaration helpers: every parameter declared once, with a descriptor."""
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor


def declare(node, name, default, description, *, low=None, high=None, read_only=False):
    """Declare `name` with a ParameterDescriptor and return its current value."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if low is not None and isinstance(default, float):
        desc.floating_point_range = [FloatingPointRange(from_value=low, to_value=high)]
    return node.declare_parameter(name, default, desc).value


def declare_common(node):
    """Declare `run_duration_s` (when > 0, the spin ends after that long) and `executor`."""
    duration = declare(node, 'run_duration_s', 0.0,
                       'stop after this many seconds [s]; 0 runs until shut down',
                       low=0.0, high=1e9, read_only=True)
    node.finished = False
    node.exit_code = 0
    node.executor_kind = declare(node, 'executor', 'events',
                                 'events (EventsExecutor) or single (SingleThreadedExecutor)',
                                 read_only=True)
    if node.executor_kind not in ('events', 'single'):
        raise SystemExit(f"parameter 'executor' must be events or single, got "
                         f'{node.executor_kind!r}')
    if duration > 0.0:
        def _stop():
            node.finished = True
        node.create_timer(duration, _stop)
    return duration


RUNTIME = {
    # name: (low, high, allowed while in contact)
    'stale_s': (0.0, 10.0, True),
    'max_jump_m': (1e-4, 1.0, True),
    'mesh_rate_hz': (0.1, 240.0, True),
    'max_force_n': (0.0, 100.0, True),
    'wrench_timeout_s': (1e-3, 10.0, True),
    'ramp_down_s': (1e-3, 10.0, True),
}
UNSAFE_IN_CONTACT = ('rings', 'integrator', 'tissue', 'scene')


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
