"""Hostile and oversized input: a bag never chooses a path; every size a scene, tissue or
mesh file declares is bounded; every node index is range-checked, never wrapped; every
error is one line naming the file, printing no more of a value than it needs."""
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest
import yaml

from hapticsub_ros.core.files.config import ConfigError, load_scene, load_tissue
from hapticsub_ros.core.surface.mesh import MeshError
from hapticsub_ros.core.surface.mesh_files import load_mesh
from hapticsub_ros.recording.bags import BagError, bag_info
from hapticsub_ros.tools.cli import main as cli

from ros_helpers import PACKAGE_DIR

BAGS = os.path.join(PACKAGE_DIR, 'bags')
HANG_TIMEOUT_S = 20.0   # a hang check, not a speed test: a refusal takes milliseconds
TRIANGLE_OBJ = 'v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n'


def _tree(root):
    """Every path under `root`, relative to it."""
    return {os.path.relpath(os.path.join(d, n), root) for d, dirs, files in os.walk(root)
            for n in dirs + files}


def _hostile_bag(tmp_path, **custom):
    """A copy of the flat-patch regression bag with `custom` in its metadata."""
    bag = tmp_path / 'bag'
    shutil.copytree(os.path.join(BAGS, 'press_flat_patch'), bag)
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
    meta['rosbag2_bagfile_information']['custom_data'].update(custom)
    (bag / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    return bag


HOSTILE = {
    'scene name up two folders': ({'hapticsub.scene_name': '../../x'},
                                  ['t1/x.yaml', 'x.yaml']),
    'scene name absolute': ({'hapticsub.scene_name': '{out}/abs'}, ['out/abs.yaml']),
    'scene name with a slash': ({'hapticsub.scene_name': 'out/sub'}, ['out/sub.yaml']),
    'scene name with a NUL': ({'hapticsub.scene_name': 'x\0y'}, []),
    'mesh name up two folders': ({'hapticsub.mesh': TRIANGLE_OBJ,
                                  'hapticsub.mesh_name': '../../m.obj'}, ['t1/m.obj', 'm.obj']),
    'mesh name absolute': ({'hapticsub.mesh': TRIANGLE_OBJ,
                            'hapticsub.mesh_name': '{out}/m.obj'}, ['out/m.obj']),
    'mesh name with a slash': ({'hapticsub.mesh': TRIANGLE_OBJ,
                                'hapticsub.mesh_name': 'out/m.obj'}, ['out/m.obj']),
}


@pytest.mark.parametrize('case', sorted(HOSTILE))
def test_a_bag_with_hostile_metadata_names_is_refused_and_writes_nothing(
        tmp_path, monkeypatch, capsys, case):
    custom, targets = HOSTILE[case]
    (tmp_path / 'out').mkdir()
    custom = {k: v.replace('{out}', str(tmp_path / 'out')) for k, v in custom.items()}
    bag = _hostile_bag(tmp_path, **custom)
    # The replay's temporary folder two levels below tmp_path: '../..' stays inside it.
    (tmp_path / 't1' / 't2').mkdir(parents=True)
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path / 't1' / 't2'))
    before = _tree(tmp_path)
    code = cli(['replay', str(bag), '--check'])
    for target in targets:
        assert not (tmp_path / target).exists(), target
    assert _tree(tmp_path) == before
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and str(bag) in err and 'plain name' in err


def test_a_bag_naming_a_data_file_outside_its_folder_is_refused(tmp_path):
    bag = tmp_path / 'bag'
    shutil.copytree(os.path.join(BAGS, 'press_flat_patch'), bag)
    os.replace(next(bag.glob('*.mcap')), tmp_path / 'elsewhere.mcap')
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    info['relative_file_paths'] = ['../elsewhere.mcap']
    for entry in info.get('files') or []:
        entry['path'] = '../elsewhere.mcap'
    (bag / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    with pytest.raises(BagError, match=r"names the data file '\.\./elsewhere\.mcap'"):
        bag_info(str(bag))


@pytest.mark.parametrize('settings', ['{"rings": [1, 2]', '[1, 2]',
                                      '{"instruments": "left"}', '{"rings": [1, 2]}'])
def test_bad_settings_in_a_bag_are_one_line(tmp_path, capsys, settings):
    bag = _hostile_bag(tmp_path, **{'hapticsub.settings': settings})
    assert cli(['replay', str(bag)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'hapticsub.settings'" in err


def _limit_memory():
    # The old loaders expanded what they were given: keep that from taking the machine.
    resource.setrlimit(resource.RLIMIT_AS, (2 ** 31, 2 ** 31))


LOADER = """
import sys
from hapticsub_ros.core.files.config import load_scene, load_tissue
from hapticsub_ros.core.errors import HapticsubError
from hapticsub_ros.core.surface.mesh_files import load_mesh
kind, path = sys.argv[1:]
try:
    if kind == 'scene':
        load_scene(path).build_vertices_faces()
    elif kind == 'tissue':
        load_tissue(path)
    else:
        load_mesh(path)
except HapticsubError as exc:
    print(exc, file=sys.stderr)
    sys.exit(2)
"""


def _bomb(indent):
    """YAML anchors a..j: j holds 9^9 strings once walked (all by reference)."""
    lines = [f'{indent}a: &a [x, x, x, x, x, x, x, x, x]']
    for prev, name in zip('abcdefghi', 'bcdefghij'):
        lines.append(f'{indent}{name}: &{name} [' + ', '.join([f'*{prev}'] * 9) + ']')
    return '\n'.join(lines) + '\n'


TISSUE = {'name': 'bounded', 'home_stiffness': 60.0, 'mesh_stiffness': 60.0,
          'node_mass': 0.001, 'damping': 0.2}


def _scene_text(geometry, **more):
    scene = {'geometry': geometry, 'tissue': 'paper_default', 'rings': 0, **more}
    return yaml.safe_dump({'scene': scene})


def _ply_header(vertices, faces=0):
    return ('ply\nformat ascii 1.0\n'
            f'element vertex {vertices}\nproperty float x\nproperty float y\n'
            f'property float z\nelement face {faces}\n'
            'property list uchar int vertex_indices\nend_header\n')


OVERSIZED = {
    'alias bomb in tissue.name': (
        'tissue.yaml', 'tissue', '/**:\n  ros__parameters:\n    anchors:\n' + _bomb(' ' * 6)
        + '    tissue:\n      name: *j\n' + ''.join(
            f'      {k}: {v}\n' for k, v in TISSUE.items() if k != 'name'),
        ["key 'tissue.name' must be a string"]),
    'alias bomb in scene.name': (
        'scene.yaml', 'scene', 'anchors:\n' + _bomb('  ')
        + _scene_text({'type': 'flat_patch', 'rings': 2}) + '  name: *j\n',
        ["key 'scene.name' must be a string"]),
    'flat patch of 100000 rings': (
        'scene.yaml', 'scene', _scene_text({'type': 'flat_patch', 'rings': 100000}),
        ["key 'scene.geometry.rings' must be at most 257", '200000 nodes']),
    'hemisphere of 12 subdivisions': (
        'scene.yaml', 'scene', _scene_text({'type': 'hemisphere', 'subdivisions': 12}),
        ["key 'scene.geometry.subdivisions' must be at most 7", '200000 nodes']),
    'PLY header of 10^12 vertices': (
        'big.ply', 'mesh', _ply_header(10 ** 12) + '0 0 0\n',
        ["element 'vertex' declares 1000000000000 rows", 'more than the 200000']),
}


@pytest.mark.parametrize('case', sorted(OVERSIZED))
def test_alias_bombs_and_oversized_geometries_are_refused_in_one_line(tmp_path, case):
    name, kind, content, expected = OVERSIZED[case]
    path = tmp_path / name
    path.write_text(content)
    start = time.monotonic()
    try:
        out = subprocess.run([sys.executable, '-c', LOADER, kind, str(path)],
                             capture_output=True, text=True, timeout=HANG_TIMEOUT_S,
                             preexec_fn=_limit_memory)
    except subprocess.TimeoutExpired:
        pytest.fail(f'loading {case} did not end within {HANG_TIMEOUT_S} s (a hang)')
    assert time.monotonic() - start < HANG_TIMEOUT_S
    err = out.stderr.strip()
    assert out.returncode == 2, err[-2000:]
    assert len(err.splitlines()) == 1 and len(err) < 400, err[:2000]
    assert str(path) in err
    for text in expected:
        assert text in err


def test_an_alias_bomb_a_tissue_keeps_is_never_expanded(tmp_path):
    """A bomb where a file may hold anything (a table's inputs): it loads, and the stale
    check that prints the input says it in one short line."""
    from hapticsub_ros.core.files.lut import LookupTable, StaleTable
    path = tmp_path / 'kept.yaml'
    table = yaml.safe_load(open(os.path.join(
        PACKAGE_DIR, 'config', 'tissues', 'paper_default.yaml')))['/**']['ros__parameters'][
            'lut']['flat_patch']
    text = yaml.safe_dump({'/**': {'ros__parameters': {'tissue': TISSUE,
                                                       'lut': {'flat_patch': table}}}})
    assert text.startswith('/**:\n') and text.index('inputs:') < text.index('tissue:')
    text = '/**:\n  anchors:\n' + _bomb('    ') + text[len('/**:\n'):]
    # The first home_stiffness is the table's input (keys sorted): 9^6 strings there.
    text = text.replace('home_stiffness: 60.0', 'home_stiffness: *f', 1)
    path.write_text(text)
    tissue = load_tissue(str(path))
    scene = load_scene('flat_patch')
    lut = LookupTable.for_scene(tissue, 'flat_patch')
    with pytest.raises(StaleTable) as err:
        lut.check_inputs(scene.build_mesh(tissue), tissue, scene)
    assert len(str(err.value)) < 1000 and '\n' not in str(err.value)


def _ply_binary(path, props, body, vertices=3, faces=1):
    path.write_bytes(
        b'ply\nformat binary_little_endian 1.0\n'
        + f'element vertex {vertices}\n'.encode() + b''.join(
            f'property {t} {n}\n'.encode() for t, n in props)
        + f'element face {faces}\nproperty list uchar int vertex_indices\n'.encode()
        + b'end_header\n' + body)


def _triangle_binary(coordinate='<f4'):
    return (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=coordinate).tobytes()
            + np.uint8(3).tobytes() + np.array([0, 1, 2], dtype='<i4').tobytes())


XYZ = [('float', 'x'), ('float', 'y'), ('float', 'z')]
BAD_MESHES = {
    'PLY ascii body shorter than its header': (
        'short.ply', _ply_header(5, 1) + '0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n',
        'the PLY body ends in element'),
    'PLY binary body shorter than its header': (
        'short_bin.ply', lambda p: _ply_binary(p, XYZ, _triangle_binary()[:30], 3),
        'holds 30 bytes for element'),
    'PLY unknown property type (ascii)': (
        'type.ply', _ply_header(3, 1).replace('property float x', 'property float128 x')
        + '0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n', "unknown PLY property type 'float128'"),
    'PLY unknown property type (binary)': (
        'type_bin.ply', lambda p: _ply_binary(p, [('quad', 'x')] + XYZ[1:],
                                              _triangle_binary()),
        "unknown PLY property type 'quad'"),
    'PLY face index beyond the vertices': (
        'index.ply', _ply_header(3, 1) + '0 0 0\n1 0 0\n0 1 0\n3 0 1 100000000000000000000\n',
        'indexes a vertex outside 0..2'),
    'PLY negative face index': (
        'negative.ply', _ply_header(3, 1) + '0 0 0\n1 0 0\n0 1 0\n3 0 1 -1\n',
        'indexes a vertex outside 0..2'),
    'OBJ index of 1e20': ('e20.obj', TRIANGLE_OBJ.replace('f 1 2 3', 'f 1 2 1e20'),
                          "face index '1e20' is not an integer"),
    'OBJ index of 10^20': (
        'big.obj', TRIANGLE_OBJ.replace('f 1 2 3', 'f 1 2 100000000000000000000'),
        "face index '100000000000000000000' is not an integer of at most 12 digits"),
    'OBJ index just beyond its vertices': (
        'beyond.obj', TRIANGLE_OBJ.replace('f 1 2 3', 'f 1 2 4'),
        ':4: face index 4 indexes a vertex outside 1..3'),
    'OBJ negative index out of range': (
        'neg.obj', TRIANGLE_OBJ.replace('f 1 2 3', 'f -1 -2 -4'),
        ':4: face index -4 indexes a vertex outside 1..200000 and -3..-1'),
    'OBJ index 0': ('zero.obj', TRIANGLE_OBJ.replace('f 1 2 3', 'f 0 1 2'),
                    ':4: face index 0 indexes a vertex outside'),
}


@pytest.mark.parametrize('case', sorted(BAD_MESHES))
def test_a_bad_mesh_file_is_one_meshError_line_naming_the_file(tmp_path, case):
    name, content, expected = BAD_MESHES[case]
    path = tmp_path / name
    if callable(content):
        content(path)
    else:
        path.write_text(content)
    with pytest.raises(MeshError) as err:
        load_mesh(str(path))
    message = str(err.value)
    assert str(path) in message and '\n' not in message and len(message) < 400
    assert expected in message


def test_a_negative_obj_index_counts_back_from_the_vertices_before_it(tmp_path):
    path = tmp_path / 'relative.obj'
    path.write_text('v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 1 1 0\nf -3 -1 -2\n')
    _v, f = load_mesh(str(path))
    assert f.tolist() == [[0, 1, 2], [1, 3, 2]]


@pytest.mark.parametrize('node', [-5, 127])
def test_a_contact_node_outside_the_mesh_is_refused_naming_file_and_key(tmp_path, node):
    path = tmp_path / 'scene.yaml'   # the flat patch of 6 rings: nodes 0..126
    path.write_text(_scene_text({'type': 'flat_patch', 'rings': 6}, contact_node=node))
    with pytest.raises(ConfigError) as err:
        load_scene(str(path)).build_vertices_faces()
    assert str(path) in str(err.value) and "key 'scene.contact_node'" in str(err.value)
    assert str(node) in str(err.value)


def test_node_factors_of_a_node_the_mesh_lacks_are_refused(tmp_path):
    import dataclasses
    from hapticsub_ros.core.files.lut import LookupTable
    tissue = load_tissue('paper_default')
    scene = load_scene('hemisphere')
    mesh = scene.build_mesh(tissue)
    lut = LookupTable.for_scene(tissue, 'hemisphere')
    assert lut.by_node, 'the shipped hemisphere table has node factors'
    lut.check_mesh(mesh)
    rings, per = next(iter(lut.table.by_node.items()))
    per = {**per, mesh.n_nodes: next(iter(per.values()))}
    bad = LookupTable(dataclasses.replace(lut.table, by_node={**lut.table.by_node, rings: per}),
                      source=lut.source)
    with pytest.raises(ConfigError, match=f"node_corrections.ring{rings}.node_{mesh.n_nodes}' "
                                          'names no node of the mesh'):
        bad.check_mesh(mesh)


BAD_YAML = {
    'a syntax error': ('scene: [1, 2\nother: 3\n', ':2:'),
    'an integer of 5000 digits': ('scene: ' + '9' * 5000 + '\n', 'a value YAML cannot build'),
    'a date that is none': ('scene: {time_step: 2001-13-45}\n', 'month must be in 1..12'),
    'bytes that are no UTF-8': (b'scene: \xff\xfe\n', 'not UTF-8 text'),
}


@pytest.mark.parametrize('case', sorted(BAD_YAML))
def test_a_file_yaml_cannot_read_is_one_line_naming_it(tmp_path, case):
    content, expected = BAD_YAML[case]
    path = tmp_path / 'bad.yaml'
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    with pytest.raises(ConfigError) as err:
        load_scene(str(path))
    assert str(path) in str(err.value) and '\n' not in str(err.value)
    assert expected in str(err.value)


def test_a_scene_device_block_holds_scalars_of_the_right_kind(tmp_path):
    from hapticsub_ros.core.errors import InputError
    from hapticsub_ros.devices.scripted import scene_defaults
    path = tmp_path / 'scene.yaml'
    path.write_text('anchors:\n' + _bomb('  ') + _scene_text(
        {'type': 'flat_patch', 'rings': 2}) + '  device: {trajectory: *j}\n')
    with pytest.raises(ConfigError, match=r"key 'scene.device.trajectory' must be a number "
                                          r'or a string, got \[\[\['):
        load_scene(str(path))
    path.write_text(_scene_text({'type': 'flat_patch', 'rings': 2},
                                device={'depth': 'deep'}))
    with pytest.raises(InputError, match=r"key 'scene.device.depth' must be a number, "
                                         "got 'deep'"):
        scene_defaults(load_scene(str(path)))


def test_an_alias_bomb_in_a_bags_metadata_is_reported_and_refused_in_one_line(tmp_path):
    from ros_helpers import executable
    bag = _hostile_bag(tmp_path)
    meta = (bag / 'metadata.yaml').read_text()
    assert meta.count('hapticsub.scene_name: flat_patch') == 1
    (bag / 'metadata.yaml').write_text('anchors:\n' + _bomb('  ') + meta.replace(
        'hapticsub.scene_name: flat_patch', 'hapticsub.scene_name: *j'))
    runs = {}
    for command in ('report', 'replay'):
        try:
            runs[command] = subprocess.run(
                [executable('hapticsub'), command, str(bag)], capture_output=True, text=True,
                timeout=HANG_TIMEOUT_S + 10, preexec_fn=_limit_memory)
        except subprocess.TimeoutExpired:
            pytest.fail(f'hapticsub {command} did not end within {HANG_TIMEOUT_S + 10} s')
    report = runs['report'].stdout.splitlines()
    assert runs['report'].returncode == 0 and len(report[0]) < 300
    assert report[0].startswith(f'{bag}: scene [[[')
    err = runs['replay'].stderr.strip()
    assert runs['replay'].returncode == 2 and len(err.splitlines()) == 1 and len(err) < 400
    assert "metadata 'hapticsub.scene_name' must be a plain name" in err


@pytest.mark.parametrize('kind', ['mesh', 'scene'])
def test_a_file_that_exists_but_cannot_be_read_is_one_line(tmp_path, monkeypatch, kind):
    import hapticsub_ros.core.files.config as config
    import hapticsub_ros.core.surface.mesh_files as mesh_files

    def refuse(*_args, **_kwargs):
        raise PermissionError(13, 'Permission denied')
    path = tmp_path / ('m.obj' if kind == 'mesh' else 'scene.yaml')
    path.write_text(TRIANGLE_OBJ)
    monkeypatch.setattr(mesh_files if kind == 'mesh' else config, 'open', refuse,
                        raising=False)
    with pytest.raises(MeshError if kind == 'mesh' else ConfigError,
                       match=r'cannot be read \(Permission denied\)$') as err:
        load_mesh(str(path)) if kind == 'mesh' else load_scene(str(path))
    assert str(err.value).startswith(str(path))


@pytest.mark.parametrize('case', ['nested 990 deep', 'holding itself'])
def test_a_document_nested_without_bound_is_refused_naming_the_file(tmp_path, case):
    """Free-form parts of a file (a table's provenance) are kept and walked later (the point
    contact's cache key pickles the table): their depth is bounded at load."""
    text = open(os.path.join(PACKAGE_DIR, 'config', 'tissues', 'paper_default.yaml')).read()
    deep = '[' * 990 + ']' * 990 if case == 'nested 990 deep' else '&me [1, *me]'
    assert text.count('\n        provenance:\n') >= 1   # lut.<scene>.provenance
    path = tmp_path / 'deep.yaml'
    path.write_text(text.replace('\n        provenance:\n',
                                 f'\n        provenance:\n          deep: {deep}\n', 1))
    with pytest.raises(ConfigError, match='nested deeper than 32 levels') as err:
        load_tissue(str(path))
    assert str(err.value).startswith(f'{path}: ')
