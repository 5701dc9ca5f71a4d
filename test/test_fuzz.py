"""Fuzzing (hypothesis): bad poses, parameter values and parameter files never crash the
haptic loop and never produce a non-finite force."""
import numpy as np
import yaml
from hypothesis import HealthCheck, given, settings, strategies as st

from hapticsub_ros.core.files.config import ConfigError, load_scene, load_tissue
from hapticsub_ros.core.sim.simulator import Simulator
from hapticsub_ros.devices.base import ForceCommand
from hapticsub_ros.nodes.params import check_runtime_change

from meshes import patch

coordinate = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                       st.floats(-0.1, 0.1), st.sampled_from([0.0, -0.01, 1e308, -1e-320]))
tips = st.lists(coordinate, min_size=0, max_size=4)
SIM = Simulator(patch(4), rings=2)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(tips, min_size=1, max_size=40))
def test_no_pose_sequence_crashes_or_makes_a_non_finite_force(sequence):
    SIM.reset()
    for tip in sequence:
        force = SIM.step(np.array(tip, dtype=np.float64))
        if force is not None:
            assert force.shape == (3,) and np.isfinite(force).all()
            assert np.linalg.norm(force) < 1e6
    assert np.isfinite(SIM.mesh.node_pos).all()


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.lists(coordinate, min_size=3, max_size=3),
                          st.integers(0, 10**7)), max_size=30))
def test_force_command_stays_finite_and_clamped(wrenches):
    cmd = ForceCommand(max_force=5.0)
    now = 0
    for force, dt in wrenches:
        now += dt
        cmd.set_wrench(force, now)
        out = cmd.update(now)
        assert np.isfinite(out).all() and np.linalg.norm(out) <= 5.0 + 1e-9


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(['stale_s', 'max_jump_m', 'max_force_n', 'rings', 'integrator',
                        'tissue', 'mesh_rate_hz', 'other']),
       st.one_of(st.floats(allow_nan=True), st.integers(), st.text(max_size=5),
                 st.booleans(), st.none()), st.booleans())
def test_runtime_parameter_changes_are_judged_never_crash(name, value, in_contact):
    ok, reason = check_runtime_change(name, value, in_contact)
    assert isinstance(ok, bool) and (ok or reason)
    if name in ('rings', 'integrator', 'tissue'):
        assert not ok
    if ok and name in ('stale_s', 'max_jump_m', 'max_force_n'):
        assert np.isfinite(float(value))


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([('float', 0.0, 100.0), ('float', None, None), ('int', -1, 6),
                        ('int', None, None), ('string', None, None), ('bool', None, None)]),
       st.one_of(st.floats(allow_nan=True), st.integers(), st.text(max_size=5),
                 st.booleans(), st.none(), st.lists(st.integers(), max_size=3)))
def test_any_parameter_value_is_judged_with_a_reason_never_a_crash(spec, value):
    """An integer for a float parameter is accepted (as a float); anything else
    of the wrong kind or out of range is refused with one line naming the parameter."""
    from hapticsub_ros.nodes.params import check_value
    ok, reason, used = check_value('p', value, spec)
    kind, low, high = spec
    assert ok or ("'p'" in reason and '\n' not in reason)
    if ok and kind == 'float':
        assert isinstance(used, float) and not isinstance(value, bool)
        assert low is None or low <= used <= high
    if ok and kind == 'int':
        assert isinstance(used, int) and not isinstance(used, bool)


yaml_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(allow_nan=True), st.integers(),
              st.text(max_size=8)),
    lambda children: st.one_of(st.lists(children, max_size=4),
                               st.dictionaries(st.text(max_size=8), children, max_size=4)),
    max_leaves=12)
# Built-in geometries of any size, small or beyond core/limits.py (refused before building).
geometries = st.one_of(
    st.fixed_dictionaries({'type': st.just('flat_patch'), 'rings': st.one_of(
        st.integers(-1, 4), st.integers(258, 10 ** 6), yaml_values)}),
    st.fixed_dictionaries({'type': st.just('hemisphere'), 'subdivisions': st.one_of(
        st.integers(-1, 2), st.integers(8, 40), yaml_values)}))


def _shared(value, depth):
    """`value` nested `depth` times in lists of nine references to one list: safe_dump
    writes it with anchors, a few lines; walked, it is 9^depth values (an alias bomb)."""
    for _ in range(depth):
        value = [value] * 9
    return value


alias_bombs = st.builds(_shared, st.one_of(st.text(max_size=3), st.integers()),
                        st.integers(1, 9))
TISSUE_KEYS = ['name', 'home_stiffness', 'mesh_stiffness', 'node_mass', 'damping']


def _loads_or_names_the_file(tmp_path, doc):
    """The tissue of `doc` written to a file, or None after a ConfigError naming it."""
    path = tmp_path / 'fuzz_tissue.yaml'
    path.write_text(yaml.safe_dump(doc))
    try:
        return load_tissue(str(path))
    except ConfigError as exc:
        assert str(path) in str(exc) and '\n' not in str(exc) and len(str(exc)) < 1000
        return None


@settings(max_examples=200, deadline=None, suppress_health_check=[
    HealthCheck.function_scoped_fixture])
@given(st.dictionaries(st.sampled_from(TISSUE_KEYS + ['x']), st.one_of(yaml_values,
                                                                     alias_bombs), max_size=6),
       st.one_of(st.none(), st.dictionaries(st.text(max_size=6), yaml_values, max_size=3)))
def test_any_tissue_file_loads_or_names_its_problem(tmp_path, tissue, lut):
    doc = {'/**': {'ros__parameters': {'tissue': tissue}}}
    if lut is not None:
        doc['/**']['ros__parameters']['lut'] = lut
    t = _loads_or_names_the_file(tmp_path, doc)
    if t is not None:
        assert t.home_stiffness > 0 and np.isfinite(t.home_stiffness)


@settings(max_examples=200, deadline=None, suppress_health_check=[
    HealthCheck.function_scoped_fixture])
@given(st.dictionaries(st.one_of(st.sampled_from(['mesh_fingerprint', 'x_over_l', 'ring1',
                                                  'ring2']), st.integers(0, 3),
                                 st.text(max_size=6)), yaml_values, max_size=4))
def test_any_node_corrections_load_or_name_their_problem(tmp_path, corrections):
    doc = {'/**': {'ros__parameters': {
        'tissue': {'name': 'fuzz', 'home_stiffness': 60.0, 'mesh_stiffness': 60.0,
                   'node_mass': 0.001, 'damping': 0.2},
        'lut': {'s': {'x_over_l': [0.1, 1.0], 'ring1_kh_scale': [1.0, 0.9],
                      'ring1_km_scale': [1.0, 0.9], 'node_corrections': corrections}}}}}
    t = _loads_or_names_the_file(tmp_path, doc)
    if t is not None:
        for per in t.lut['s'].by_node.values():
            for factors in per.values():
                assert len(factors) == len(t.lut['s'].node_x_over_l) and (factors > 0).all()


@settings(max_examples=200, deadline=None, suppress_health_check=[
    HealthCheck.function_scoped_fixture])
@given(st.dictionaries(st.sampled_from(['geometry', 'tissue', 'rings', 'integrator',
                                        'time_step', 'origin', 'outputs', 'device',
                                        'contact_node', 'name']),
                       st.one_of(yaml_values, geometries, alias_bombs), max_size=8),
       geometries)
def test_any_scene_file_loads_or_names_its_problem(tmp_path, scene, geometry):
    from hapticsub_ros.core.surface.mesh import MeshError
    path = tmp_path / 'fuzz_scene.yaml'
    path.write_text(yaml.safe_dump({'scene': {'geometry': geometry, 'tissue': 'fuzz',
                                              **scene}}))
    try:
        load_scene(str(path)).build_vertices_faces()
    except (ConfigError, MeshError) as exc:
        assert str(path) in str(exc) and '\n' not in str(exc) and len(str(exc)) < 1000


@settings(max_examples=400, deadline=None)
@given(st.sampled_from([(node, p) for node, (params, _t) in __import__(
           'hapticsub_ros.nodes.interface', fromlist=['NODES']).NODES.items()
           for p in params]),
       st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(),
                 st.text(max_size=6), st.booleans(), st.none(),
                 st.lists(st.integers(), max_size=3)))
def test_every_declared_parameter_of_every_node_judges_any_value(entry, value):
    """Each declared parameter, any value of any type: accepted as its kind and
    in its range and choices, or refused with one line naming it; never a crash."""
    from hapticsub_ros.nodes.params import kind_of, check_value
    _node, p = entry
    default = p.default if p.default is not None else (0.0 if p.unit else '')
    spec = (kind_of(default), p.low, p.high, p.choices)
    ok, reason, used = check_value(p.name, value, spec)
    assert ok or (f"'{p.name}'" in reason and '\n' not in reason)
    if ok and p.choices:
        assert used in p.choices
    if ok and p.low is not None:
        assert p.low <= used <= p.high


ply_types = st.sampled_from(['float', 'double', 'int', 'uint', 'uchar', 'char', 'short',
                             'float128', 'list'])
ply_tokens = st.sampled_from(['0', '1', '2', '3', '-1', '255', '1e20', 'nan', 'inf', 'x',
                              '100000000000000000000', '0.5', '-0', '4294967295'])
ply_header_lines = st.one_of(
    st.builds('element {} {}'.format, st.sampled_from(['vertex', 'face', 'edge']),
              st.one_of(st.integers(-2, 6), st.just(10 ** 12), st.text('0123456789-e',
                                                                       max_size=25))),
    st.builds('property {} {}'.format, ply_types, st.sampled_from(['x', 'y', 'z', 'red'])),
    st.builds('property list {} {} {}'.format, ply_types, ply_types,
              st.sampled_from(['vertex_indices', 'vertex_index', 'x'])),
    st.sampled_from(['format ascii 1.0', 'format binary_little_endian 1.0',
                     'format binary_big_endian 1.0', 'format ebcdic 1.0', 'comment c',
                     'bogus', 'element', 'property', 'property list']))
PLY_TRIANGLE_HEADER = ['element vertex 3', 'property float x', 'property float y',
                       'property float z', 'element face 1',
                       'property list uchar int vertex_indices']


def _loads_or_is_one_line(path):
    """A mesh file loads into valid arrays, or fails as one MeshError line naming it."""
    from hapticsub_ros.core.surface.mesh import MeshError
    from hapticsub_ros.core.surface.mesh_files import load_mesh
    try:
        v, f = load_mesh(str(path))
    except MeshError as exc:
        assert str(path) in str(exc) and '\n' not in str(exc) and len(str(exc)) < 600
    else:
        assert np.isfinite(v).all() and f.min() >= 0 and f.max() < len(v)


@settings(max_examples=300, deadline=None, suppress_health_check=[
    HealthCheck.function_scoped_fixture])
@given(st.sampled_from(['ascii', 'binary_little_endian', 'binary_big_endian']),
       st.one_of(st.just(PLY_TRIANGLE_HEADER), st.lists(ply_header_lines, max_size=9)),
       st.one_of(st.binary(max_size=120), st.lists(ply_tokens, max_size=30).map(
           lambda t: ' '.join(t).encode())))
def test_any_ply_file_loads_or_is_one_meshError_line_naming_it(tmp_path, fmt, header, body):
    path = tmp_path / 'fuzz.ply'
    path.write_bytes('\n'.join(['ply', f'format {fmt} 1.0', *header, 'end_header', ''])
                     .encode() + body)
    _loads_or_is_one_line(path)


@settings(max_examples=300, deadline=None, suppress_health_check=[
    HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.sampled_from(['v', 'f', 'vt', '#', 'g']),
                          st.lists(ply_tokens, max_size=5)), max_size=12))
def test_any_obj_file_loads_or_is_one_meshError_line_naming_it(tmp_path, lines):
    path = tmp_path / 'fuzz.obj'
    path.write_text(''.join(f"{k} {' '.join(t)}\n" for k, t in lines))
    _loads_or_is_one_line(path)
