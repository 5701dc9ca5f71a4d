"""The workspace's two packages build with colcon into an install space where `ros2 run` would
find the nodes and a ROS install the messages."""
import os
import shutil
import subprocess
import sys

import pytest

from ros_helpers import INTERFACES_DIR, PACKAGE_DIR, ROOT

NODES = ['device_driver', 'simulation', 'calibration']
SKIP = {'.venv', '.git', '.build', 'build', 'install', 'log', 'out', '.pytest_cache',
        '__pycache__'}


def _copy_workspace(dst):
    def ignore(_folder, names):
        return [n for n in names if n in SKIP or n.endswith('.egg-info') or n.endswith('.pyc')]
    shutil.copytree(ROOT, dst, ignore=ignore)


def _site(prefix):
    return str(next(prefix.glob('lib/python3*/site-packages')))


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """`colcon build` of the repository as a lab's workspace (src/ holding the clone), each
    package in its own prefix, as colcon does by default: the interfaces first, since
    hapticsub_ros <depend>s on them. The ROS underlay is the venv (the wheels)."""
    ws = tmp_path_factory.mktemp('ws')
    _copy_workspace(ws / 'src' / 'hapticsub')
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix, CMAKE_PREFIX_PATH=sys.prefix,
               PATH=f'{os.path.dirname(sys.executable)}:{os.environ.get("PATH", "")}')
    colcon = os.path.join(os.path.dirname(sys.executable), 'colcon')
    result = subprocess.run(
        [colcon, 'build', '--base-paths', 'src', '--build-base', 'build',
         '--install-base', 'install', '--event-handlers', 'console_direct-',
         '--cmake-args', '-DBUILD_TESTING=OFF', f'-DPython3_EXECUTABLE={sys.executable}'],
        cwd=ws, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert result.stdout.index('Finished <<< hapticsub_interfaces') < \
        result.stdout.index('Starting >>> hapticsub_ros'), result.stdout[-3000:]
    return ws / 'install'


def _installed_env(install, **extra):
    """What sourcing install/setup.bash gives a process, for both packages."""
    ours = [install / 'hapticsub_ros', install / 'hapticsub_interfaces']
    return dict(os.environ, AMENT_PREFIX_PATH=':'.join([*map(str, ours), sys.prefix]),
                PYTHONPATH=':'.join(_site(p) for p in ours), **extra)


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
    env = _installed_env(colcon_install)
    script = prefix / 'lib' / 'hapticsub_ros' / 'simulation'
    result = subprocess.run([sys.executable, str(script), '--help'], cwd='/', env=env,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert 'ros2 run hapticsub_ros simulation' in result.stdout


def test_launch_file_parses_and_imports_launch_only_inside_its_function():
    """`launch` is not installable here: check the file's syntax, that it starts RViz and
    the bring-up plan's nodes, and that `launch`/`launch_ros` are imported only inside
    generate_launch_description (the plan stays importable without them)."""
    import ast
    path = os.path.join(PACKAGE_DIR, 'launch', 'hapticsub.launch.py')
    tree = ast.parse(open(path).read())
    names = {(pkg.value.value, kw.value.value) for node in ast.walk(tree)
             if isinstance(node, ast.Call)
             for kw in node.keywords if kw.arg == 'executable'
             for pkg in node.keywords if pkg.arg == 'package'}
    assert names == {('rviz2', 'rviz2')}
    top = {n.module for n in tree.body if isinstance(n, ast.ImportFrom)}
    assert top == {'hapticsub_ros.tools.plan'}, top
    assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description'
               for n in tree.body)


@pytest.mark.slow
def test_installed_share_holds_config_bags_and_launch_and_the_messages(colcon_install):
    share = colcon_install / 'hapticsub_ros' / 'share' / 'hapticsub_ros'
    for rel in ('config/tissues/paper_default.yaml', 'config/scenes/flat_patch.yaml',
                'config/meshes/organ_cap.obj', 'bags/press_flat_patch/metadata.yaml',
                'launch/hapticsub.launch.py'):
        assert (share / rel).is_file(), rel
    share = colcon_install / 'hapticsub_interfaces' / 'share' / 'hapticsub_interfaces'
    for name in ('HapticFrame', 'LocalForceModel', 'SubdivisionEvent'):
        for ext in ('msg', 'idl', 'json'):   # the definition, its IDL, its type description
            assert (share / 'msg' / f'{name}.{ext}').is_file(), (name, ext)


@pytest.mark.slow
def test_the_installed_messages_import_and_serialise(colcon_install):
    """The generated Python classes and their C type supports load from the install space
    (not from the venv, which holds the set-up's own build)."""
    code = ('import hapticsub_interfaces.msg as m, rclpy.serialization as s;'
            'x = m.LocalForceModel(kind=m.LocalForceModel.KIND_PLANE, stiffness=250.0);'
            'y = s.deserialize_message(s.serialize_message(x), m.LocalForceModel);'
            'assert y.kind == 1 and y.stiffness == 250.0;'
            'print(m.__file__)')
    result = subprocess.run([sys.executable, '-c', code], cwd='/',
                            env=_installed_env(colcon_install), capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().startswith(str(colcon_install / 'hapticsub_interfaces'))


def test_installed_package_finds_its_share_files(colcon_install):
    prefix = colcon_install / 'hapticsub_ros'
    env = _installed_env(colcon_install)
    code = ('import hapticsub_ros, os;'
            'from hapticsub_ros.core.files.config import load_scene, load_tissue, package_root;'
            'from hapticsub_ros.recording.bags import typestore;'
            "s = load_scene('organ_cap'); t = load_tissue(s.tissue); s.build_mesh(t);"
            "assert 'hapticsub_interfaces/msg/HapticFrame' in typestore().types;"
            'print(os.path.dirname(hapticsub_ros.__file__)); print(package_root())')
    result = subprocess.run([sys.executable, '-c', code], cwd='/', env=env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    module_dir, root = result.stdout.split()
    assert module_dir.startswith(str(prefix)) and root.startswith(str(prefix))


# rosdep key of each third-party module the package or its tests import.
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'yaml': 'python3-yaml', 'scipy': 'python3-scipy',
               'numba': 'python3-numba', 'matplotlib': 'python3-matplotlib',
               'mpl_toolkits': 'python3-matplotlib', 'rosbags': 'python3-rosbags-pip',
               'pytest': 'python3-pytest', 'hypothesis': 'python3-hypothesis'}
OPTIONAL = set()   # imports that need no rosdep key (none now: libHD is loaded by ctypes)


def _imports(folder):
    import ast
    names = set()
    for dirpath, _dirs, files in os.walk(folder):
        for name in files:
            if name.endswith('.py'):
                with open(os.path.join(dirpath, name)) as fh:
                    tree = ast.parse(fh.read())
                for node in ast.walk(tree):
                    if isinstance(node, ast.Import):
                        names |= {a.name.split('.')[0] for a in node.names}
                    elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                        names.add(node.module.split('.')[0])
    return names - set(sys.stdlib_module_names)


def test_package_xml_declares_every_third_party_import_and_a_matching_license():
    """package.xml declares every third-party module the package imports (numba, rosbags,
    matplotlib, ament_index_python, rcl_interfaces, ...), so rosdep installs them, and its
    license has its LICENSE file."""
    import xml.etree.ElementTree as ET
    root = ET.parse(os.path.join(PACKAGE_DIR, 'package.xml')).getroot()
    exec_deps = {e.text for e in root.findall('exec_depend') + root.findall('depend')}
    test_deps = {e.text for e in root.findall('test_depend')} | exec_deps
    local = {'hapticsub_ros', 'kernels', 'meshes', 'ros_helpers', 'conftest',
             'test_executables', 'test_nodes', 'test_ball', 'test_point_spread'}
    for folder, declared in (('hapticsub_ros/hapticsub_ros', exec_deps),
                             ('hapticsub_ros/launch', exec_deps), ('test', test_deps)):
        for module in sorted(_imports(os.path.join(ROOT, folder)) - local - OPTIONAL):
            key = ROSDEP_KEYS.get(module, module)   # ROS packages are their own keys
            assert key in declared, f'{folder}/ imports {module}: package.xml lacks {key}'
    assert root.find('license').text == 'Apache-2.0'
    interfaces = ET.parse(os.path.join(INTERFACES_DIR, 'package.xml')).getroot()
    assert interfaces.find('license').text == 'Apache-2.0'
    assert {e.text for e in interfaces.findall('member_of_group')} == \
        {'rosidl_interface_packages'}
    with open(os.path.join(ROOT, 'LICENSE')) as fh:
        text = fh.read()
    assert 'Apache License' in text and 'Version 2.0, January 2004' in text


def test_the_launch_file_takes_the_choices_of_bringup_each_described():
    """launch/hapticsub.launch.py takes namespace, backend, bag_path,
    params_file, tissue and scene like `hapticsub bringup`, each with a description, the
    backend with its choices (the launch file declares tools/plan.py's LAUNCH_ARGUMENTS)."""
    from hapticsub_ros.tools.cli import build_parser
    from hapticsub_ros.tools.plan import LAUNCH_ARGUMENTS
    by_name = {name: (default, text, choices)
               for name, default, text, choices in LAUNCH_ARGUMENTS}
    bringup = next(a for a in build_parser()._subparsers._group_actions[0].choices.values()
                   if a.prog.endswith('bringup'))
    options = {a.dest: a for a in bringup._actions if a.dest != 'help'}
    assert set(options) <= set(by_name), set(options) - set(by_name)
    for name, (default, text, choices) in by_name.items():
        assert len(text) > 10, name
        if name in options and options[name].choices:
            assert list(choices) == list(options[name].choices), name
    assert os.path.exists(os.path.join(PACKAGE_DIR, 'config', 'hapticsub.rviz'))


@pytest.mark.slow
def test_calibration_from_an_install_space_writes_to_the_users_folder(colcon_install,
                                                                      tmp_path):
    """Calibrating from an install space never writes into install/share, which the next
    `colcon build` overwrites: the table goes to $ROS_HOME/hapticsub_ros/tissues/ (said in
    the log), and the tissue's name finds it there from then on."""
    prefix = colcon_install / 'hapticsub_ros'
    share_file = prefix / 'share' / 'hapticsub_ros' / 'config' / 'tissues' / 'soft_fat.yaml'
    before = share_file.read_bytes()
    scene = tmp_path / 'small_patch.yaml'
    scene.write_text('scene:\n  name: small_patch\n  geometry: {type: flat_patch, rings: 3, '
                     'element_size: 0.03}\n  tissue: soft_fat\n  rings: 1\n')
    env = _installed_env(colcon_install, ROS_HOME=str(tmp_path / 'ros_home'))
    code = ('from hapticsub_ros.calibration.job import calibrate_tissue;'
            'from hapticsub_ros.core.files.config import load_tissue;'
            f"calibrate_tissue('soft_fat', {str(scene)!r}, rings=(1,), points=40);"
            "print('FOUND', load_tissue('soft_fat').path)")
    result = subprocess.run([sys.executable, '-c', code], cwd='/', env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    mine = tmp_path / 'ros_home' / 'hapticsub_ros' / 'tissues' / 'soft_fat.yaml'
    assert mine.is_file() and 'install space' in result.stdout
    assert f'FOUND {mine}' in result.stdout
    assert share_file.read_bytes() == before
