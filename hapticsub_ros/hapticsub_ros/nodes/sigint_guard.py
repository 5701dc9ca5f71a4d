"""Keep a Ctrl-C that arrives while the ROS wheels re-execute the interpreter.

The `ros-wheels-bootstrapper` wheel is a `.pth` hook: every Python of the virtual
environment runs it at start-up, and it `os.execve`s the interpreter again with
LD_LIBRARY_PATH set. The first interpreter has already installed Python's SIGINT handler
(before `site` runs), and that handler only sets a flag that the bytecode loop checks later.
A SIGINT that lands after the loop's last check and before the exec is therefore noted in a
process image that the exec throws away: the Ctrl-C is lost and the program runs on
(a node told to stop logs `ready` instead).

The fix sits at that depth. `install()` writes a one-line `.pth` that runs before the
bootstrapper's (site runs them in name order). In the interpreter that is about to be
replaced it blocks SIGINT, so the kernel keeps a Ctrl-C pending across the exec, and marks
the environment. In the interpreter after the exec it sees the mark and unblocks SIGINT with
the default action in place: a Ctrl-C held across the exec ends the process by SIGINT,
like any program interrupted before it started; then Python's own handler comes back. In
every interpreter of the environment Python's default handler is then replaced by one that
also counts the Ctrl-C (sys.SEEN) before it raises KeyboardInterrupt.
Nothing else changes, and a Python without the bootstrapper's `.pth` is left alone.

`./run setup` calls `python -m hapticsub_ros.nodes.sigint_guard install`.
"""
import os
import sys
import sysconfig

PTH_NAME = '00-hapticsub-sigint-guard.pth'
BOOTSTRAPPER_PTH = 'ros_wheels_bootstrapper.pth'
GUARD = '_ROS_WHEELS_BOOTSTRAP_COMPLETE'   # the bootstrapper's own "already re-executed"
HELD = '_HAPTICSUB_SIGINT_HELD'            # ours: SIGINT was blocked for the exec
# Counted by the guard's handler, as an attribute of sys (process-local), when a Ctrl-C came
# after the exec and before a node's runner took SIGINT over: Python drops a
# KeyboardInterrupt raised inside some callbacks (importlib's module-lock weakref callback),
# and runner.run ends such a start-up (nodes/runner.py). The package's own handler
# (hapticsub_ros/__init__.py) counts in the same place.
from hapticsub_ros import SIGINTS_SEEN as SEEN  # noqa: E402 - the one name of that count

# The code of the .pth line. `bootstrapper` is the absolute path of the bootstrapper's .pth:
# with that wheel gone, the line does nothing. A SIGINT that was ignored when the process
# started (a background job) stays ignored. HAPTICSUB_TEST_SIGINT_IN_BOOTSTRAP=1 sends the
# process a SIGINT inside the window, for the tests.
CODE = '''
def _seen(signum, frame, _sys=sys):
    setattr(_sys, {seen!r}, getattr(_sys, {seen!r}, 0) + 1)
    raise KeyboardInterrupt
if not os.environ.get({guard!r}):
    if os.path.exists({bootstrapper!r}):
        signal.pthread_sigmask(signal.SIG_BLOCK, {{signal.SIGINT}})
        os.environ[{held!r}] = '1'
        if os.environ.get('HAPTICSUB_TEST_SIGINT_IN_BOOTSTRAP') == '1':
            os.kill(os.getpid(), signal.SIGINT)
elif os.environ.pop({held!r}, None) == '1':
    previous = signal.getsignal(signal.SIGINT)
    if previous is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {{signal.SIGINT}})
    if previous is not None:
        signal.signal(signal.SIGINT, previous)
if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
    signal.signal(signal.SIGINT, _seen)
'''


def pth_text(site_dir):
    """The guard's .pth file text for the site-packages folder `site_dir`."""
    code = CODE.format(guard=GUARD, held=HELD, seen=SEEN,
                       bootstrapper=os.path.join(site_dir, BOOTSTRAPPER_PTH))
    # site exec()s a .pth line that starts with 'import'.
    return f'import os, signal, sys; exec({code!r})\n'



def install(site_dir=None):
    """Write the guard into `site_dir` (default: this interpreter's purelib) when the
    bootstrapper's .pth is there; returns the path written, or '' when not needed."""
    site_dir = site_dir or sysconfig.get_paths()['purelib']
    target = os.path.join(site_dir, PTH_NAME)
    if not os.path.exists(os.path.join(site_dir, BOOTSTRAPPER_PTH)):
        if os.path.exists(target):
            os.remove(target)
        return ''
    text = pth_text(site_dir)
    if not os.path.exists(target) or open(target, encoding='utf-8').read() != text:
        with open(target, 'w', encoding='utf-8') as fh:
            fh.write(text)
    return target


if __name__ == '__main__':
    if sys.argv[1:] != ['install']:
        print('usage: python -m hapticsub_ros.nodes.sigint_guard install', file=sys.stderr)
        sys.exit(2)
    path = install()
    print(f'[setup] SIGINT guard: {path or "not needed (no ros_wheels_bootstrapper.pth)"}',
          file=sys.stderr)
