"""hapticsub_ros: teleoperated soft-tissue simulation with haptic subdivision."""
import signal as _signal
import sys as _sys
import threading as _threading

__version__ = '0.2.0'

# A Ctrl-C before a node's runner installs its own handler (nodes/runner.py) meets Python's
# default handler, whose KeyboardInterrupt is lost where it lands in a callback that Python
# ignores ("Exception ignored in ... _get_module_lock.<locals>.cb", during the console
# script's imports): the node then ran on. This handler raises the same KeyboardInterrupt
# and counts it in sys.SIGINTS_SEEN (process-local; the venv's guard .pth,
# nodes/sigint_guard.py, installs its twin before any import), so that runner.run ends a
# start-up whose Ctrl-C it could not catch. It replaces only Python's own default, in the
# main thread.
SIGINTS_SEEN = '_hapticsub_sigints'


def counting_default_handler(signum, frame):
    setattr(_sys, SIGINTS_SEEN, getattr(_sys, SIGINTS_SEEN, 0) + 1)
    raise KeyboardInterrupt


if (_threading.current_thread() is _threading.main_thread()
        and _signal.getsignal(_signal.SIGINT) is _signal.default_int_handler):
    _signal.signal(_signal.SIGINT, counting_default_handler)
