"""The main-function pattern shared by the package's nodes (ros2/examples style)."""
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


class _Interrupts:
    """SIGINT handler that remembers: it raises KeyboardInterrupt as Python's does, and
    counts. A KeyboardInterrupt raised inside a finaliser (`__del__`, a weakref callback), a
    ctypes callback or under a bare `except:` is printed or dropped by Python, not
    propagated; during start-up (imports, kernel compiles, the garbage collector) that lost
    the Ctrl-C and the node ran on. The count is checked after each stage instead."""

    def __init__(self):
        self.count = 0

    def __call__(self, _signum, _frame):
        self.count += 1
        raise KeyboardInterrupt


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
    interrupts = _Interrupts()
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, interrupts)
    started = _init(name, argv, interrupts)
    if started is not True:
        return started
    import rclpy
    if interrupts.count:
        rclpy.try_shutdown()
        return 0
    return _spin(node_factory, name, argv, interrupts)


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
            # rclpy wraps every failed load in (seen once under load, CI): an interrupted
            # start-up, not a crash.
            print(f'{name}: {INTERRUPTED}', file=sys.stderr)
            return 0
        if wants_debug(argv) or type(exc).__name__ != 'RCLError':
            raise
        print(f'{name}: {exc}'.split(', at ')[0], file=sys.stderr)
        return 1
    return True


def _spin(node_factory, name, argv, interrupts):
    """Build the node, spin it until it finishes or a Ctrl-C, clean up; the exit code."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    node = executor = None
    code = 0
    try:
        node = node_factory()
        if interrupts.count:
            raise KeyboardInterrupt
        # Start-up objects (meshes, configurations, modules) go to the permanent generation:
        # the garbage collector's pauses in the haptic loop then scan only what the loop
        # itself allocates.
        gc.collect()
        gc.freeze()
        # EventsExecutor by default: it cut the pose-to-wrench round trip against
        # SingleThreadedExecutor here (docs/benchmarks/latency.md); `executor:=single` keeps
        # the other for comparison.
        kind = getattr(node, 'executor_kind', 'events')
        executor = SingleThreadedExecutor() if kind == 'single' else EventsExecutor()
        executor.add_node(node)
        while rclpy.ok() and not getattr(node, 'finished', False) and not interrupts.count:
            executor.spin_once(timeout_sec=0.1)
        code = 0 if interrupts.count else getattr(node, 'exit_code', 0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SystemExit as exc:
        if not isinstance(exc.code, str):
            code = exc.code or 0
        elif _interrupted(interrupts):
            # The node's own line for an rclpy call that failed under a Ctrl-C ("parameter
            # 'tissue.name': ... publisher's context is invalid", a CI run): interrupted.
            print(f'{name}: {INTERRUPTED}', file=sys.stderr)
        else:
            print(f'{name}: {exc.code}', file=sys.stderr)
            code = 1
    except HapticsubError as exc:
        # The package's own errors (a bad file, a failed solve): one line, unless --debug.
        if wants_debug(argv):
            raise
        if _interrupted(interrupts):
            print(f'{name}: {INTERRUPTED}', file=sys.stderr)
        else:
            print(f'{name}: {exc}', file=sys.stderr)
            code = 1
    except Exception:
        if not _interrupted(interrupts):
            raise
        # Ctrl-C while the node was being built: rclpy's handler shut the context down under
        # it, and its next rclpy call failed. An interrupted start-up, not a crash.
        print(f'{name}: {INTERRUPTED}', file=sys.stderr)
    finally:
        _shut_down(node, executor)
    return code


def _interrupted(interrupts):
    """True after a Ctrl-C: ours counted it, or rclpy's handler shut the context down (a
    KeyboardInterrupt raised inside a ctypes callback, numba's cache loader, is dropped)."""
    import rclpy
    return bool(interrupts.count) or not rclpy.ok()


def _shut_down(node, executor):
    """Destroy the node and shut rclpy down; a second Ctrl-C cannot cut it short."""
    import rclpy
    # A second Ctrl-C (or a relayed SIGINT) must not cut the clean-up short: the device
    # driver zeroes the force and files are closed here.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if executor is not None:
        # Take the node out of the executor before its entities go: an event that Fast DDS
        # delivers late (a killed peer's lease running out during shutdown) then finds no
        # handler, where it segfaulted in EventHandler.__exit__ (about 1 driver shutdown in
        # 10 after a kill, CI).
        try:
            if node is not None:
                executor.remove_node(node)
            executor.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001 - the context may be gone already (Ctrl-C)
            pass
    if node is not None:
        node.destroy_node()
    rclpy.try_shutdown()
