"""The console scripts start and exit cleanly: --help, a short --ros-args run, SIGINT."""
import re
import subprocess
import sys
import time

import pytest

from ros_helpers import executable, start, stop, wait_for

NODES = ['device_driver', 'simulation', 'calibration']


def _run(args, timeout=60):
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout)


def test_hapticsub_help_lists_every_subcommand():
    result = _run([executable('hapticsub'), '--help'])
    assert result.returncode == 0, result.stderr
    for sub in ('demo', 'calibrate', 'replay', 'bench', 'report'):
        assert sub in result.stdout


@pytest.mark.parametrize('sub', ['demo', 'calibrate', 'replay', 'bench', 'report'])
def test_hapticsub_subcommand_help_exits_zero(sub):
    result = _run([executable('hapticsub'), sub, '--help'])
    assert result.returncode == 0, result.stderr
    assert 'usage: hapticsub' in result.stdout


@pytest.mark.parametrize('node', NODES)
def test_node_help_exits_zero_without_starting_ros(node):
    result = _run([executable(node), '--help'])
    assert result.returncode == 0, result.stderr
    assert f'ros2 run hapticsub_ros {node}' in result.stdout


@pytest.mark.dds
@pytest.mark.parametrize('node', ['device_driver', 'simulation'])
def test_node_short_run_exits_zero(node):
    result = _run([executable(node), '--ros-args', '-p', 'run_duration_s:=0.3'])
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize('node', ['device_driver', 'simulation'])
def test_malformed_ros_args_are_one_line_not_a_traceback(node):
    """`-p scene:=` (no value) is refused by rcl; the node says so in one line, exit 1."""
    result = _run([executable(node), '--ros-args', '-p', 'scene:='])
    assert result.returncode == 1, result.stderr
    assert f"{node}: failed to initialize rcl: Couldn't parse parameter override rule" \
        in result.stderr
    assert 'Traceback' not in result.stderr


def wait_in_graph(context, names, timeout_s=90.0):
    """Wait until every node name in `names` is in the ROS graph (a loaded machine can take
    seconds to get there; a fixed sleep would signal it before its main() runs)."""
    import rclpy
    probe = rclpy.create_node('graph_probe', context=context)
    try:
        return wait_for(lambda: set(names) <= set(probe.get_node_names()),
                        timeout_s=timeout_s, period_s=0.05)
    finally:
        probe.destroy_node()


@pytest.mark.dds
@pytest.mark.parametrize('node', ['device_driver', 'simulation'])
def test_node_exits_zero_on_sigint(node, ros_context):
    proc = start([executable(node)])
    assert wait_in_graph(ros_context, [node]), proc.communicate()
    code, _out, err = stop(proc, timeout_s=60.0)
    assert code == 0, err


@pytest.mark.dds
@pytest.mark.parametrize('node', ['device_driver', 'simulation'])
def test_ctrl_c_at_any_moment_of_start_up_ends_the_process(node):
    """A Ctrl-C at any moment from exec to shutdown ends the process, never "runs on" (a
    node that logs ready after it). Once our code runs (the node's main()) the exit is 0
    with no traceback through it; before that (the interpreter's start-up, the imports of
    the console script) Python's own default applies: death by SIGINT, or
    KeyboardInterrupt out of the interpreter's start-up (exit 1)."""
    import signal
    for delay in (0.0, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.45, 0.6, 0.8, 1.2):
        proc = start([executable(node)])
        time.sleep(delay)
        # The 60 s allow for a loaded machine's shutdown; a lost signal never ends.
        code, _out, err = stop(proc, timeout_s=60.0)
        assert code != -signal.SIGKILL, f'Ctrl-C at {delay} s was lost: {err[-2000:]}'
        # A traceback through the node's main() means our code let it through; one from the
        # console script's import of the module (before main() is called, whatever functions
        # that import runs) is Python's default.
        ours = re.search(r'hapticsub_ros/nodes/\w+\.py", line \d+, in main\b', err) is not None
        # Python's start-up interrupted: KeyboardInterrupt, or a failed init stage
        # ('Fatal Python error: init_sys_streams: ...', seen once under load).
        before_ours = code == -signal.SIGINT or (code == 1 and (
            'KeyboardInterrupt' in err or 'Fatal Python error: init_' in err))
        assert code == 0 or (before_ours and not ours), (delay, code, err[-2000:])
        assert 'Traceback' not in err or not ours, (delay, err[-2000:])


def test_a_ctrl_c_during_the_wheels_re_exec_is_kept(tmp_path):
    """The ROS wheels' bootstrapper re-executes every venv Python (os.execve); a SIGINT
    that Python's handler noted just before the exec was thrown away with the old process
    image, and the program ran on. The guard .pth (nodes/sigint_guard.py, installed by
    ./run setup) holds SIGINT blocked across the exec: here a SIGINT sent inside the
    window ends the process by SIGINT instead of letting it run."""
    import os
    import signal
    import subprocess
    import sysconfig
    from hapticsub_ros.nodes.sigint_guard import BOOTSTRAPPER_PTH, PTH_NAME
    site = sysconfig.get_paths()['purelib']
    if not os.path.exists(os.path.join(site, BOOTSTRAPPER_PTH)):
        pytest.skip('no ros_wheels_bootstrapper in this environment (a full ROS install)')
    assert os.path.exists(os.path.join(site, PTH_NAME)), './run setup did not install it'
    env = {k: v for k, v in os.environ.items()
           if k not in ('_ROS_WHEELS_BOOTSTRAP_COMPLETE', 'LD_LIBRARY_PATH')}
    marker = tmp_path / 'ran'
    script = f'open({str(marker)!r}, "w").close()'
    result = subprocess.run([os.path.join(os.path.dirname(sys.executable), 'python'), '-c',
                             script], env=dict(env, HAPTICSUB_TEST_SIGINT_IN_BOOTSTRAP='1'),
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == -signal.SIGINT, (result.returncode, result.stderr)
    assert not marker.exists()
    # Without a Ctrl-C the same start runs the program, and leaves SIGINT unblocked with
    # Python's handler in place, as the guard's: it raises KeyboardInterrupt as Python's and
    # notes the Ctrl-C (sigint_guard.SEEN) for a node's runner.
    check = ('import signal; assert signal.SIGINT not in signal.pthread_sigmask('
             'signal.SIG_BLOCK, []); assert signal.getsignal(signal.SIGINT).__name__ == '
             '"_seen"; ' + script)
    result = subprocess.run([os.path.join(os.path.dirname(sys.executable), 'python'), '-c',
                             check], env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert marker.exists()
