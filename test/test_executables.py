"""The console scripts start and exit cleanly: --help, a short --ros-args run, SIGINT."""
import re
import subprocess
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


@pytest.mark.dds
@pytest.mark.parametrize('node', ['device_driver', 'simulation'])
def test_node_exits_zero_on_sigint(node):
    proc = start([executable(node)])
    # Give rclpy time to install its signal handler: wait for the node's log-free start.
    assert not wait_for(lambda: proc.poll() is not None, timeout_s=2.0), proc.communicate()
    code, _out, err = stop(proc)
    assert code == 0, err


@pytest.mark.dds
@pytest.mark.parametrize('node', ['device_driver', 'simulation'])
def test_ctrl_c_at_any_moment_of_start_up_exits_zero_without_a_traceback(node):
    """A Ctrl-C while rclpy starts or the node is being built (a loaded machine makes that
    window long) is an interrupted start-up, not a crash. (Before the interpreter reaches
    the package, Python's own default applies: the process ends by SIGINT.)"""
    import signal
    for delay in (0.05, 0.15, 0.3, 0.45, 0.6, 0.8):
        proc = start([executable(node)])
        time.sleep(delay)
        code, _out, err = stop(proc)
        # A traceback through the node's main() means our code let it through; one from the
        # interpreter's imports before main() runs is Python's default, not ours.
        ours = re.search(r', in (main|run|make_node)\n', err) is not None
        assert code == 0 or (code == -signal.SIGINT and not ours), (delay, code, err[-2000:])
        assert 'Traceback' not in err or not ours, (delay, err[-2000:])
