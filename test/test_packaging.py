"""The package builds with colcon into an install space where `ros2 run` would find it."""
import os
import shutil
import subprocess
import sys

import pytest

from ros_helpers import ROOT

NODES = ['device_driver', 'simulation', 'calibration']
SKIP = {'.venv', '.git', 'build', 'install', 'log', 'out', '.pytest_cache', '__pycache__'}


def _copy_package(dst):
    def ignore(_folder, names):
        return [n for n in names if n in SKIP or n.endswith('.egg-info') or n.endswith('.pyc')]
    shutil.copytree(ROOT, dst, ignore=ignore)


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    ws = tmp_path_factory.mktemp('ws')
    _copy_package(ws / 'src' / 'hapticsub_ros')
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix)
    colcon = os.path.join(os.path.dirname(sys.executable), 'colcon')
    result = subprocess.run(
        [colcon, 'build', '--base-paths', 'src', '--build-base', 'build',
         '--install-base', 'install', '--event-handlers', 'console_direct-'],
        cwd=ws, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return ws / 'install'


@pytest.mark.slow
@pytest.mark.parametrize('node', NODES)
def test_colcon_installs_node_where_ros2_run_looks(colcon_install, node):
    script = colcon_install / 'hapticsub_ros' / 'lib' / 'hapticsub_ros' / node
    assert script.is_file() and os.access(script, os.X_OK)


@pytest.mark.slow
def test_ament_index_finds_the_installed_package(colcon_install):
    prefix = str(colcon_install / 'hapticsub_ros')
    env = dict(os.environ, AMENT_PREFIX_PATH=f'{prefix}:{sys.prefix}')
    code = ('from ament_index_python.packages import get_package_prefix, '
            'get_package_share_directory as share;'
            "print(get_package_prefix('hapticsub_ros'));"
            "print(share('hapticsub_ros'))")
    result = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    found_prefix, found_share = result.stdout.split()
    assert found_prefix == prefix
    assert os.path.isfile(os.path.join(found_share, 'package.xml'))


@pytest.mark.slow
def test_installed_executable_runs_from_the_install_space(colcon_install):
    """What `ros2 run hapticsub_ros simulation --help` executes after sourcing setup.bash."""
    prefix = colcon_install / 'hapticsub_ros'
    site = next(prefix.glob('lib/python3*/site-packages'))
    env = dict(os.environ, AMENT_PREFIX_PATH=f'{prefix}:{sys.prefix}',
               PYTHONPATH=str(site))
    script = prefix / 'lib' / 'hapticsub_ros' / 'simulation'
    result = subprocess.run([sys.executable, str(script), '--help'], cwd='/', env=env,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert 'ros2 run hapticsub_ros simulation' in result.stdout
