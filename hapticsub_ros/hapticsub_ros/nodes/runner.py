"""The main-function pattern shared by the package's nodes (ros2/examples style)."""
import functools
import gc
import os
import signal
import sys

from hapticsub_ros.core.errors import HapticsubError

INTERRUPTED = 'interrupted during start-up'   # the line of a start-up a Ctrl-C cut short

USAGE = """usage: ros2 run hapticsub_ros {name} [--ros-args -p NAME:=VALUE ...]

{doc}
Parameters (all declared with descriptions; `ros2 param describe` lists them):
{params}
"""


def wants_help(argv):
    """Return True when --help/-h comes before any --ros-args block."""
    user = argv[1:argv.index('--ros-args')] if '--ros-args' in argv else argv[1:]
    return '--help' in user or '-h' in user


class Interrupts:
    """SIGINT handler that remembers: during start-up it raises KeyboardInterrupt as
    Python's does, and counts. A KeyboardInterrupt raised inside a finaliser (`__del__`, a
    weakref callback), a ctypes callback or under a bare `except:` is printed or dropped by
    Python, not propagated; during start-up (imports, kernel compiles, the garbage
    collector) that lost the Ctrl-C and the node ran on. The count is checked after each
    stage instead. Once the node spins, it only counts (`raising` False): the spin loop
    stops at the count, so that no KeyboardInterrupt is raised inside a callback of the
    executor (which logs it as FATAL with a traceback)."""

    def __init__(self):
        self.count = 0
        self.raising = True

    def __call__(self, _signum, _frame):
        self.count += 1
        if self.raising:
            raise KeyboardInterrupt


_CURRENT = None   # the running node's Interrupts


def interrupted():
    """True once a Ctrl-C (SIGINT) reached the node that `run` runs: for a callback that
    works long (the calibration) to stop at its next step."""
    return bool(_CURRENT is not None and _CURRENT.count)


def wants_debug(argv):
    """True with --debug before any --ros-args block, or HAPTICSUB_DEBUG=1."""
    user = argv[1:argv.index('--ros-args')] if '--ros-args' in argv else argv[1:]
    return '--debug' in user or os.environ.get('HAPTICSUB_DEBUG') == '1'


def run(node_factory, *, name, doc, args=None):
    """Initialise rclpy, spin the node built by `node_factory()` and shut down cleanly.

    Parameters
    ----------
    node_factory : callable
        Builds the node; it may raise SystemExit with a message, or a HapticsubError, for a
        configuration error: printed in one line (a HapticsubError with its traceback under
        --debug), a non-zero exit before anything is advertised.
    name, doc : str
        Executable name and one-paragraph description for --help; the parameter lines come
        from the node's interface table, built only when --help asks (nothing of ours runs
        while the console script imports the module, so a Ctrl-C then is Python's default).
    """
    argv = sys.argv if args is None else args
    if wants_help(argv):
        from .interface import help_text
        print(USAGE.format(name=name, doc=doc, params=help_text(name)))
        return 0
    interrupts = Interrupts()
    global _CURRENT
    _CURRENT = interrupts
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, interrupts)
    from hapticsub_ros import SIGINTS_SEEN
    # A Ctrl-C during the interpreter's start-up or the console script's imports, lost there
    # (counted by the venv's guard or the package's handler)
    if getattr(sys, SIGINTS_SEEN, 0):
        setattr(sys, SIGINTS_SEEN, 0)
        print(f'{name}: {INTERRUPTED}', file=sys.stderr)
        return 0
    try:
        from hapticsub_ros.nodes import transport
        transport.configure()   # before rcl reads the environment: UDPv4, unless the user chose
    except KeyboardInterrupt:   # a Ctrl-C this early: nothing started, nothing to clean up
        return 0
    started = _init(name, argv, interrupts)
    if started is not True:
        return started
    import rclpy
    if interrupts.count:
        rclpy.try_shutdown()
        return 0
    return spin_node(node_factory, name, argv, interrupts)


def _init(name, argv, interrupts):
    """rclpy.init: True once it ran, else the exit code (0 after a Ctrl-C, 1 for bad
    --ros-args, said in one line)."""
    try:
        import rclpy
        import rclpy.executors  # noqa: F401 - imported here, under the Ctrl-C guard
        import rclpy.experimental  # noqa: F401

        # rclpy's own handler (installed here) calls the one above before it shuts down.
        rclpy.init(args=argv)
    except KeyboardInterrupt:  # Ctrl-C before anything started: nothing to clean up
        return 0
    except Exception as exc:  # noqa: BLE001 - rclpy's RCLError: bad --ros-args
        if interrupts.count:
            # A Ctrl-C inside the import of rclpy's C extension comes out as the ImportError
            # rclpy wraps every failed load in: an interrupted start-up, not a crash.
            print(f'{name}: {INTERRUPTED}', file=sys.stderr)
            return 0
        if wants_debug(argv) or type(exc).__name__ != 'RCLError':
            raise
        print(f'{name}: {exc}'.split(', at ')[0], file=sys.stderr)
        return 1
    return True


# What rclpy raises from a call made after its context was shut down under it (a Ctrl-C's
# own handler does that): the type names, and the words of the messages that wrap them.
# NotInitializedException: rclpy.try_shutdown replaces a shut default context by a new,
# uninitialised one, so a node created just after the Ctrl-C finds "rclpy.init() has not
# been called".
SHUTDOWN_ERRORS = ('RCLError', 'InvalidHandle', 'ExternalShutdownException',
                   'NotInitializedException')
SHUTDOWN_WORDS = ('context is invalid', 'context is not valid', 'rcl_shutdown',
                  'context must be initialized', 'context was shutdown',
                  'has been shutdown', 'destruction was requested')


def caused_by_shutdown(exc):
    """True for an error that rclpy raises because its context went down: one of
    SHUTDOWN_ERRORS, or a message (our own one-line report of a failed rclpy call) that
    carries one of SHUTDOWN_WORDS."""
    text = str(exc.code if isinstance(exc, SystemExit) else exc).lower()
    return type(exc).__name__ in SHUTDOWN_ERRORS or any(w in text for w in SHUTDOWN_WORDS)


def until_shutdown(callback):
    """`callback` as an executor runs it: an error it raises because rclpy's context is
    shut down (a Ctrl-C's handler shuts it down while the executor still runs callbacks, a
    timer's publish then fails) ends that call quietly, and the spin loop stops at
    `rclpy.ok()`; the executor would log it as FATAL with a traceback. Any other error
    propagates."""
    import rclpy

    @functools.wraps(callback)
    def call(*args):
        try:
            return callback(*args)
        except Exception as exc:
            if caused_by_shutdown(exc) and not rclpy.ok():
                return None
            raise
    return call


def spin_node(node_factory, name, argv, interrupts):
    """Build the node, spin it until it finishes or a Ctrl-C, clean up; the exit code.

    Exit 0: the node finished, a Ctrl-C, or an error that the Ctrl-C caused inside rclpy
    (`caused_by_shutdown`, after a Ctrl-C). Any other error is one line and exit 1 (the
    traceback with --debug): a node's configuration error, or a bug.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    node = executor = None
    code = 0
    try:
        node = node_factory()
        if interrupts.count:
            raise KeyboardInterrupt
        from hapticsub_ros.nodes.transport import APPLIED
        node.get_logger().info(os.environ.get(APPLIED, 'DDS transport: not configured'))
        # Start-up objects (meshes, configurations, modules) go to the permanent generation:
        # the garbage collector's pauses in the haptic loop then scan only what the loop
        # itself allocates.
        gc.collect()
        gc.freeze()
        executor = _executor(node)
        interrupts.raising = False
        while rclpy.ok() and not getattr(node, 'finished', False) and not interrupts.count:
            executor.spin_once(timeout_sec=0.1)
            if getattr(node, 'rebuild_reason', None) and not interrupts.count:
                carry = node.hand_over()
                _shut_down(node, executor, final=False)
                node = executor = None
                node, executor = _rebuilt(node_factory, argv, carry)
        code = 0 if interrupts.count else getattr(node, 'exit_code', 0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SystemExit as exc:
        if not isinstance(exc.code, str):
            code = exc.code or 0
        else:
            code = _report(name, exc, exc.code, interrupts)
    except Exception as exc:  # noqa: BLE001 - every error ends in one line and a code
        if wants_debug(argv):
            raise
        text = str(exc) if isinstance(exc, HapticsubError) else f'{type(exc).__name__}: {exc}'
        code = _report(name, exc, text, interrupts)
    finally:
        _shut_down(node, executor)
    return code


def _executor(node):
    """EventsExecutor by default: it cut the pose-to-wrench round trip against
    SingleThreadedExecutor here (docs/benchmarks/latency.md); `executor:=single` keeps the
    other for comparison."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    single = getattr(node, 'executor_kind', 'events') == 'single'
    executor = SingleThreadedExecutor() if single else EventsExecutor()
    executor.add_node(node)
    return executor


def _rebuilt(node_factory, argv, carry):
    """A fresh participant for a node whose ROS side went deaf (the device driver's
    watch, docs/safety.md). The caller took `carry = node.hand_over()` (what outlives the
    node: the force loop process, counters, the current parameter values) and destroyed
    the node and rclpy's default context (rclpy.try_shutdown replaces a shut default
    context by a new one). Here the new one is initialised with the same arguments and
    `node_factory(carry=carry)` builds the node again on it; if that fails, `carry.close()`
    ends what it holds (the driver zeroes the force) before the error goes on. The signal
    handlers stay installed: a Ctrl-C meanwhile is counted and ends the spin loop."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
        node = node_factory(carry=carry)
    except BaseException:
        carry.close()
        raise
    return node, _executor(node)


def _report(name, exc, text, interrupts):
    """Say how a start-up or a spin ended by `exc` in one line; its exit code."""
    if _interrupted(interrupts) and caused_by_shutdown(exc):
        print(f'{name}: {INTERRUPTED}', file=sys.stderr)
        return 0
    print(f'{name}: {text}', file=sys.stderr)
    return 1


def _interrupted(interrupts):
    """True after a Ctrl-C: ours counted it, or rclpy's handler shut the context down (a
    KeyboardInterrupt raised inside a ctypes callback, numba's cache loader, is dropped)."""
    import rclpy
    return bool(interrupts.count) or not rclpy.ok()


def _shut_down(node, executor, final=True):
    """Destroy the node and shut its context down; a second Ctrl-C cannot cut the final
    clean-up short (`final` False: a rebuild, which goes on spinning)."""
    import rclpy
    if final:
        # A second Ctrl-C (or a relayed SIGINT) must not cut the clean-up short: the
        # device driver zeroes the force and files are closed here.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if executor is not None:
        # Take the node out of the executor before its entities go: an event that Fast DDS
        # delivers late (a killed peer's lease running out during shutdown) then finds no
        # handler, instead of a destroyed one (a segfault in EventHandler.__exit__,
        # docs/safety.md).
        try:
            if node is not None:
                executor.remove_node(node)
            executor.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001 - the context may be gone already (Ctrl-C)
            pass
    if node is not None:
        node.destroy_node()
    rclpy.try_shutdown()
