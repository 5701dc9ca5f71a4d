"""The console scripts start and exit cleanly: --help, a short --ros-args run, SIGINT."""
import subprocess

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
