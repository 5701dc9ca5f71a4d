"""The bring-up plan (tools/plan.py): one plan for `hapticsub bringup` and the launch file,
its refusals the same line from both, and the one list of backend names."""
import ast
import importlib.util
import os
import sys
import types

import pytest
import yaml

from hapticsub_ros.core.errors import InputError
from hapticsub_ros.devices.backends import KINDS
from hapticsub_ros.tools.plan import LAUNCH_ARGUMENTS, bringup_plan, entry_argv, node_kwargs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE_DIR = os.path.join(ROOT, 'hapticsub_ros')
LAUNCH_FILE = os.path.join(PACKAGE_DIR, 'launch', 'hapticsub.launch.py')
MISMATCH = '1 device name(s) for instruments left, right: give one device name ' \
           'per instrument'


def test_the_plan_of_one_stylus_is_a_simulation_and_a_driver_in_the_namespace():
    sim, driver = bringup_plan(scene='hemisphere', namespace='/left', params_file='t.yaml')
    assert (sim.executable, sim.namespace, sim.params_file) == ('simulation', '/left', 't.yaml')
    assert sim.parameters == {'scene': 'hemisphere'}     # tissue: the file's, else the scene's
    assert (driver.executable, driver.namespace, driver.label) == \
        ('device_driver', '/left', 'device_driver')
    assert driver.parameters == {'scene': 'hemisphere', 'backend': 'scripted'}
    assert entry_argv(driver) == ['--ros-args', '-p', 'scene:=hemisphere', '-p',
                                  'backend:=scripted', '-r', '__ns:=/left']
    assert entry_argv(sim)[-2:] == ['--params-file', 't.yaml']


def test_two_scripted_instruments_get_a_driver_each_pressing_two_element_sizes_apart():
    sim, left, right = bringup_plan(instruments=['left', 'right'], tissue='soft_fat')
    assert sim.parameters == {'scene': 'flat_patch', 'instruments': ['left', 'right'],
                              'tissue': 'soft_fat'}
    assert [(d.namespace, d.label) for d in (left, right)] == \
        [('/left', 'device_driver/left'), ('/right', 'device_driver/right')]
    assert left.parameters['press_at_m'] == [0.0, 0.0, 0.0]
    assert right.parameters['press_at_m'] == pytest.approx([0.06, 0.0, 0.0])


def test_openhaptics_instruments_open_one_device_each():
    _sim, left, right = bringup_plan(backend='openhaptics', instruments=['left', 'right'],
                                     device_names=['Left Omni', 'Right Omni'])
    assert [d.parameters['device_name'] for d in (left, right)] == ['Left Omni', 'Right Omni']
    assert 'press_at_m' not in left.parameters
    _sim, one = bringup_plan(backend='openhaptics', device_names=['Omni'])
    assert one.parameters['device_name'] == 'Omni'


@pytest.mark.parametrize('choices, message', [
    (dict(backend='openhaptics', instruments=['left', 'right'], device_names=['a']), MISMATCH),
    (dict(backend='openhaptics', instruments=['left', 'right']),
     '0 device name(s) for instruments left, right'),
    (dict(backend='openhaptics', device_names=['a', 'b']),
     '2 device name(s) for one stylus'),
    (dict(device_names=['a']), 'device names are for backend openhaptics, not scripted'),
    (dict(bag_path='b'), 'a bag path is for backend bag, not scripted'),
    (dict(backend='bag'), 'backend bag needs a bag path'),
    (dict(backend='usb'), "backend must be one of scripted, bag, openhaptics, got 'usb'"),
    (dict(instruments=['left', 'left']), "instrument 'left': named twice"),
])
def test_choices_that_do_not_fit_together_are_refused_with_one_line(choices, message):
    with pytest.raises(InputError, match='^[^\n]*$') as info:
        bringup_plan(**choices)
    assert message in str(info.value)


class _Action:
    """A stand-in for a `launch` class: keeps what it was built with."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub_launch(monkeypatch):
    """`launch`, `launch_ros` and the ament index as stand-ins (none is a wheel)."""
    names = {'launch': ['LaunchDescription'],
             'launch.actions': ['DeclareLaunchArgument', 'EmitEvent', 'OpaqueFunction',
                                'RegisterEventHandler'],
             'launch.conditions': ['IfCondition'], 'launch.event_handlers': ['OnProcessExit'],
             'launch.events': ['Shutdown'], 'launch.substitutions': ['LaunchConfiguration'],
             'launch_ros': [], 'launch_ros.actions': ['Node'], 'ament_index_python': [],
             'ament_index_python.packages': []}
    for module, classes in names.items():
        stub = types.ModuleType(module)
        for name in classes:
            setattr(stub, name, type(name, (_Action,), {}))
        monkeypatch.setitem(sys.modules, module, stub)
    sys.modules['ament_index_python.packages'].get_package_share_directory = \
        lambda package: f'/share/{package}'


def _launch_nodes(monkeypatch, configurations):
    """The launch file's description, then the Node keyword arguments its OpaqueFunction
    returns for these launch configurations; also the declared arguments."""
    _stub_launch(monkeypatch)
    spec = importlib.util.spec_from_file_location('hapticsub_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    (actions,) = module.generate_launch_description().args
    opaque = next(a for a in actions if type(a).__name__ == 'OpaqueFunction')
    context = types.SimpleNamespace(launch_configurations=configurations)
    made = opaque.kwargs['function'](context)
    nodes = [a.kwargs for a in made if type(a).__name__ == 'Node']
    arguments = [(a.args, a.kwargs) for a in actions
                 if type(a).__name__ == 'DeclareLaunchArgument']
    return nodes, arguments


def test_the_launch_description_is_built_from_the_plan(monkeypatch):
    """The launch file's nodes are the plan's (`node_kwargs`), each stopping all on exit;
    press_at_m and instruments are lists there, and the same lists in the CLI's argv."""
    config = {'scene': 'flat_patch', 'tissue': '', 'backend': 'scripted', 'bag_path': '',
              'namespace': '/lab', 'params_file': '', 'instruments': 'left right',
              'device_names': '', 'rviz': 'false'}
    nodes, arguments = _launch_nodes(monkeypatch, config)
    plan = bringup_plan(namespace='/lab', instruments=['left', 'right'])
    assert nodes == [node_kwargs(entry) for entry in plan]
    assert [n['namespace'] for n in nodes] == ['/lab', '/lab/left', '/lab/right']
    right = nodes[2]['parameters'][0]['press_at_m']
    assert isinstance(right, list) and right == pytest.approx([0.06, 0.0, 0.0])
    argv = entry_argv(plan[2])
    value = argv[argv.index('-p', argv.index('backend:=scripted')) + 1].split(':=', 1)[1]
    assert yaml.safe_load(value) == right
    sim_argv = entry_argv(plan[0])
    assert 'instruments:=[left, right]' in sim_argv
    assert nodes[0]['parameters'][0]['instruments'] == ['left', 'right']
    assert [kw['description'] for _a, kw in arguments] == [a[2] for a in LAUNCH_ARGUMENTS]


def test_a_device_name_count_mismatch_is_the_same_line_from_the_cli_and_the_launch(
        monkeypatch, capsys):
    from hapticsub_ros.tools.cli import main
    code = main(['bringup', '--backend', 'openhaptics', '--instruments', 'left', 'right',
                 '--device-names', 'a'])
    err = capsys.readouterr().err
    assert code == 2 and err == f'hapticsub bringup: {MISMATCH}\n'
    config = {'backend': 'openhaptics', 'instruments': 'left right', 'device_names': 'a'}
    with pytest.raises(InputError) as info:
        _launch_nodes(monkeypatch, config)
    assert str(info.value) == MISMATCH


def _typed_backend_lists(path):
    """(line, names) of each literal tuple, list or set in `path` holding two or more
    backend names."""
    with open(path, encoding='utf-8') as fh:
        tree = ast.parse(fh.read())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            names = [e.value for e in node.elts if isinstance(e, ast.Constant)]
            if len(set(names) & set(KINDS)) >= 2:
                found.append((node.lineno, names))
    return found


def test_every_backend_list_is_the_one_in_devices_backends():
    from hapticsub_ros.nodes.interface import DEVICE_DRIVER
    from hapticsub_ros.tools.cli import build_parser
    bringup = build_parser()._subparsers._group_actions[0].choices['bringup']
    backend = next(a for a in bringup._actions if a.dest == 'backend')
    assert tuple(backend.choices) == KINDS
    assert next(p for p in DEVICE_DRIVER if p.name == 'backend').choices == KINDS
    assert tuple(next(a for a in LAUNCH_ARGUMENTS if a[0] == 'backend')[3]) == KINDS
    sources = [LAUNCH_FILE] + [os.path.join(folder, name)
                               for folder, _dirs, files in os.walk(os.path.join(
                                   PACKAGE_DIR, 'hapticsub_ros'))
                               for name in files if name.endswith('.py')]
    typed = {os.path.relpath(path, PACKAGE_DIR): found for path in sources
             if (found := _typed_backend_lists(path))}
    assert list(typed) == [os.path.join('hapticsub_ros', 'devices', 'backends.py')], typed
