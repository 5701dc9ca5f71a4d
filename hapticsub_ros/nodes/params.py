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
