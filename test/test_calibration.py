"""Calibration: shipped tables reproduce the coarse force (checked with fresh statics solves),
the paper's limits, the look-up table, and tissue files that name their errors."""
import os
import subprocess

import numpy as np
import pytest
import yaml

from hapticsub_ros.core.statics.lut_calibration import Calibrator, NoSolution, check_force, default_grid, \
    solve_monotone
from hapticsub_ros.core.files.config import ConfigError, load_scene, load_tissue
from hapticsub_ros.core.files.lut import LookupTable

from meshes import patch
from ros_helpers import PACKAGE_DIR, executable

SCENES = ['flat_patch', 'hemisphere']
TISSUES = ['paper_default', 'soft_fat', 'stiff_muscle']


@pytest.fixture(scope='module')
def calibrators():
    tissue = load_tissue('paper_default')
    out = {}
    for name in SCENES:
        scene = load_scene(name)
        out[name] = (Calibrator(scene.build_mesh(tissue), scene.contact_node),
                     LookupTable.for_scene(tissue, name))
    return out


@pytest.mark.slow
@pytest.mark.parametrize('scene', SCENES)
@pytest.mark.parametrize('rings', [1, 2])
def test_shipped_table_reproduces_coarse_force_within_half_percent(calibrators, scene, rings):
    cal, lut = calibrators[scene]
    grid = lut.grid
    fc = cal.coarse_force(grid)
    errors = [check_force(cal, rings, x, lut.kh[rings][i], lut.km[rings][i]) / fc[i] - 1
              for i, x in enumerate(grid)]
    assert len(grid) >= 40
    assert np.max(np.abs(errors)) < 0.005, f'worst {np.max(np.abs(errors)):.2e}'


@pytest.mark.slow
@pytest.mark.parametrize('scene', SCENES)
@pytest.mark.parametrize('rings', [1, 2])
def test_force_between_grid_points_within_one_percent(calibrators, scene, rings):
    cal, lut = calibrators[scene]
    mids = 0.5 * (lut.grid[1:] + lut.grid[:-1])
    fc = cal.coarse_force(mids)
    errors = []
    for x, f in zip(mids, fc):
        kh, km = lut(rings, x)
        errors.append(check_force(cal, rings, x, kh, km) / f - 1)
    assert np.max(np.abs(errors)) < 0.01, f'worst {np.max(np.abs(errors)):.2e}'


@pytest.mark.parametrize('tissue', TISSUES)
def test_every_shipped_tissue_has_tables_for_every_shipped_scene(tissue):
    t = load_tissue(tissue)
    for scene in SCENES + ['organ_cap']:
        lut = LookupTable.for_scene(t, scene)
        assert {1, 2} <= set(lut.rings)
        assert len(lut.grid) >= 40
        assert lut.table.provenance.get('scene') == scene
        # The ball tool's tables, tied to this point table's inputs.
        assert sorted(lut.table.by_radius) == pytest.approx([1 / 3, 0.5, 2 / 3, 1.0, 1.5])
        assert lut.table.ball_inputs['point_fingerprint'] == lut.table.inputs['fingerprint']
        for kh, _km, _classes in lut.table.by_radius.values():
            assert {1, 2, 3} <= set(kh)


@pytest.mark.parametrize('tissue', TISSUES)
@pytest.mark.parametrize('scene', SCENES + ['organ_cap'])
def test_shipped_tables_hold_half_a_percent_at_the_sampled_nodes(tissue, scene):
    """Recorded by the calibration: the force error of the table (class table times the
    node's factor) at 3 nodes spread over the surface, at the scene's ring count."""
    table = load_tissue(tissue).lut[scene]
    rings = load_scene(scene).rings
    errors = table.provenance['sampled_node_max_force_error']
    assert len(errors) == 3
    assert all(0.0 < e[f'rings_{rings}'] < 0.005 for e in errors.values()), errors
    assert table.provenance['node_corrections']['nodes'] > 0.8 * len(
        table.by_node[rings]) > 0


def test_node_factors_hold_the_force_between_their_depths_at_a_curved_node():
    """An independent check on the loaded mesh (not the nodes the calibration sampled):
    fresh statics solves at depths off both grids."""
    tissue, scene = load_tissue('paper_default'), load_scene('organ_cap')
    lut = LookupTable.for_scene(tissue, 'organ_cap')
    coarse = scene.build_mesh(tissue)
    valence = np.diff(coarse.neighbours()[0])
    sampled = set(lut.table.provenance['sampled_node_max_force_error'])
    factors = lut.by_node[2]
    node = max((n for n in factors if n not in sampled),
               key=lambda n: np.abs(factors[n] - 1).max())
    cal = Calibrator(coarse, node)
    xs = np.array([0.035, 0.14, 0.27, 0.43, 0.65, 0.95])
    corrected, class_only = [], []
    for x, f in zip(xs, cal.coarse_force(xs)):
        corrected.append(check_force(cal, 2, x, *lut(2, x, int(valence[node]), node=node)) / f)
        class_only.append(check_force(cal, 2, x, *lut(2, x, int(valence[node]))) / f)
    assert np.abs(np.array(corrected) - 1).max() < 0.005
    assert np.abs(np.array(class_only) - 1).max() > 0.02  # what the factor is for


def test_sampled_nodes_are_spread_and_off_the_boundary():
    from hapticsub_ros.calibration.tables import sample_nodes
    from hapticsub_ros.core.surface.subdivision import Topology
    scene = load_scene('organ_cap')
    coarse = scene.build_mesh(load_tissue('paper_default'))
    nodes = sample_nodes(coarse, scene.contact_node, 4)
    assert nodes[0] == scene.contact_node and len(set(nodes)) == 4
    topo = Topology(coarse.node_rest, coarse.tri_nodes)
    boundary = np.unique(topo.edges[topo.boundary_edge])
    assert (topo.hops_from(boundary, 3)[nodes] > 2).all()


def test_fixed_ratio_tends_to_one_and_eq5_blows_up_as_depth_vanishes():
    cal = Calibrator(patch(4), 0)
    res = cal.run([0.01, 0.5], rings=(1,), methods=('fixed_ratio', 'eq5'))
    kh, _ = res.fixed_ratio[(1, 1.0)]
    assert kh[0] == pytest.approx(1.0, abs=0.01)
    assert kh[1] < 0.9
    _, km5 = res.eq5[1]
    assert km5[0] > 50 * km5[1]


def test_a_target_no_constant_reaches_is_reported_not_invented():
    with pytest.raises(NoSolution, match='no value'):
        solve_monotone(lambda s: min(s, 2.0), 5.0, 1.0)
    cal = Calibrator(patch(3), 0)
    area = cal.area(1)
    # More force than any K'h up to 1e4 Kh can give at this depth: NaN, not a number.
    kh, km = cal._sweep(np.array([0.5]), np.array([1e9]),
                        lambda d, f, g: cal.solve_fixed_ratio(1, d, f, 1.0, g),
                        lambda s: (s, s))
    assert np.isnan(kh[0]) and np.isnan(km[0])
    assert area.refinement.n_area_fine == 19


def test_lookup_table_interpolates_linearly_and_counts_clamps():
    lut = LookupTable.for_scene(load_tissue('paper_default'), 'flat_patch')
    g, kh = lut.grid, lut.kh[2]
    mid = 0.5 * (g[3] + g[4])
    assert lut(2, mid)[0] == pytest.approx(0.5 * (kh[3] + kh[4]))
    assert lut(2, 0.0)[0] == kh[0] and lut(2, 5.0)[0] == kh[-1]
    assert (lut.clamped_low, lut.clamped_high, lut.lookups) == (1, 1, 3)
    with pytest.raises(ConfigError, match='no table for 7 rings'):
        lut(7, 0.5)


def _tissue_text(**tissue):
    body = {'name': 'bad', 'home_stiffness': 60.0, 'mesh_stiffness': 60.0,
            'node_mass': 0.001, 'damping': 0.2}
    body.update(tissue)
    body = {k: v for k, v in body.items() if v is not None}
    return {'/**': {'ros__parameters': {'tissue': body}}}


MALFORMED = {
    'missing key': (_tissue_text(mesh_stiffness=None), "'tissue.mesh_stiffness' is missing"),
    'wrong type': (_tissue_text(home_stiffness='stiff'), "'tissue.home_stiffness' must be a number"),
    'negative': (_tissue_text(home_stiffness=-3.0), "'tissue.home_stiffness' must be in"),
    'negative mass': (_tissue_text(node_mass=-1.0), "'tissue.node_mass' must be in"),
}


@pytest.mark.parametrize('case', sorted(MALFORMED))
def test_malformed_tissue_file_names_file_and_key(tmp_path, case):
    doc, message = MALFORMED[case]
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError) as err:
        load_tissue(str(path))
    assert str(path) in str(err.value) and message in str(err.value)


def test_non_monotone_grid_names_file_and_key(tmp_path):
    doc = _tissue_text()
    doc['/**']['ros__parameters']['lut'] = {'flat_patch': {
        'x_over_l': [0.1, 0.3, 0.2], 'ring1_kh_scale': [1, 1, 1], 'ring1_km_scale': [1, 1, 1]}}
    path = tmp_path / 'grid.yaml'
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError) as err:
        load_tissue(str(path))
    assert str(path) in str(err.value)
    assert "'lut.flat_patch.x_over_l' must be positive and strictly increasing" in str(err.value)


def test_table_length_mismatch_names_the_key(tmp_path):
    doc = _tissue_text()
    doc['/**']['ros__parameters']['lut'] = {'flat_patch': {
        'x_over_l': [0.1, 0.2], 'ring1_kh_scale': [1, 1, 1], 'ring1_km_scale': [1, 1]}}
    path = tmp_path / 'len.yaml'
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match="'lut.flat_patch.ring1_kh_scale' has 3 entries"):
        load_tissue(str(path))


SMALL_SCENE = """scene:
  name: small_patch
  geometry: {type: flat_patch, rings: 3, element_size: 0.03}
  tissue: paper_default
  rings: 1
"""


@pytest.mark.slow
@pytest.mark.dds
def test_node_and_offline_tool_write_identical_files(tmp_path):
    scene = tmp_path / 'small_patch.yaml'
    scene.write_text(SMALL_SCENE)
    tissue = os.path.join(PACKAGE_DIR, 'config', 'tissues', 'soft_fat.yaml')
    offline, node = tmp_path / 'offline.yaml', tmp_path / 'node.yaml'
    result = subprocess.run([executable('hapticsub'), 'calibrate', '--tissue', tissue,
                             '--scene', str(scene), '--output', str(offline), '--rings', '1',
                             '--points', '40', '--tool-radius', '0.5L'],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    result = subprocess.run([executable('calibration'), '--ros-args', '-p', f'tissue:={tissue}',
                             '-p', f'scene:={scene}', '-p', f'output:={node}',
                             '-p', 'rings:=[1]', '-p', 'points:=40',
                             '-p', "tool_radius:=['0.5L']"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert offline.read_bytes() == node.read_bytes()
    table = load_tissue(str(node)).lut['small_patch']
    assert sorted(table.by_radius) == [0.5] and 1 in table.by_radius[0.5][0]


@pytest.mark.slow
def test_the_readme_calibration_command_with_its_report_completes(tmp_path):
    """The README's command, run as a user types it, writes the table and its report (the
    report's eq. 5 solve included, whose Newton tolerance must stay above the CPU's
    round-off floor); the written table equals the shipped one to 1e-8 (the shipped files
    were made with a stopping rule of that precision)."""
    out, report = tmp_path / 'T.yaml', tmp_path / 'report'
    result = subprocess.run([executable('hapticsub'), 'calibrate', '--tissue', 'paper_default',
                             '--scene', 'flat_patch', '--output', str(out), '--report',
                             str(report)], capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    assert 'Traceback' not in result.stderr
    assert (report / 'summary.md').exists() and (report / 'figure7.png').exists()
    written = load_tissue(str(out)).lut['flat_patch']
    shipped = load_tissue('paper_default').lut['flat_patch']
    for k in (1, 2, 3):
        np.testing.assert_allclose(written.kh_scale[k], shipped.kh_scale[k], rtol=1e-8)


@pytest.mark.dds
def test_calibration_node_exits_non_zero_naming_a_bad_file(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump(_tissue_text(damping='lots')))
    result = subprocess.run([executable('calibration'), '--ros-args', '-p', f'tissue:={bad}',
                             '-p', f'output:={tmp_path / "out.yaml"}'],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert str(bad) in result.stderr and "'tissue.damping'" in result.stderr
    assert not (tmp_path / 'out.yaml').exists()


def test_offline_tool_exits_non_zero_naming_a_bad_file(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump(_tissue_text(home_stiffness=None)))
    result = subprocess.run([executable('hapticsub'), 'calibrate', '--tissue', str(bad)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert str(bad) in result.stderr and "'tissue.home_stiffness' is missing" in result.stderr


def test_default_grid_has_fifty_points_from_two_percent_to_one():
    g = default_grid()
    assert len(g) == 50 and g[0] == 0.02 and g[-1] == 1.0


def test_valence_tables_reproduce_the_force_at_nodes_of_that_valence():
    """The hemisphere's pole has valence 5; its neighbours' neighbours valence 6. A node of
    valence 6 gets the valence-6 table, and reproduces the coarse force there."""
    tissue = load_tissue('paper_default')
    scene = load_scene('hemisphere')
    lut = LookupTable.for_scene(tissue, 'hemisphere')
    coarse = scene.build_mesh(tissue)
    valence = np.diff(coarse.neighbours()[0])
    assert valence[scene.contact_node] == 5 and 6 in lut.classes
    node = lut.table.provenance['valence_nodes'][6]
    assert valence[node] == 6
    cal = Calibrator(coarse, node)
    grid = lut.grid[::7]
    fc = cal.coarse_force(grid)
    for x, f in zip(grid, fc):
        own = check_force(cal, 2, x, *lut(2, x, 6)) / f - 1
        assert abs(own) < 0.005
    # ... and the pole's table would be off there (what the classes are for).
    worst = max(abs(check_force(cal, 2, x, *lut(2, x, 5)) / f - 1) for x, f in zip(grid, fc))
    assert worst > 0.01


@pytest.mark.slow
@pytest.mark.dds
def test_missing_table_is_calibrated_by_the_calibration_node_before_bring_up(tmp_path):
    """What `./run demo` and `hapticsub bringup` do on a tissue without a table."""
    import io
    from hapticsub_ros.tools.bringup import Bringup
    from hapticsub_ros.tools.demo import ensure_calibrated
    scene = tmp_path / 'small_patch.yaml'
    scene.write_text(SMALL_SCENE)
    tissue = tmp_path / 'fresh.yaml'
    src = os.path.join(PACKAGE_DIR, 'config', 'tissues', 'soft_fat.yaml')
    doc = yaml.safe_load(open(src))
    doc['/**']['ros__parameters'].pop('lut')
    tissue.write_text(yaml.safe_dump(doc))
    assert 'small_patch' not in load_tissue(str(tissue)).lut
    code = ensure_calibrated(Bringup(out=io.StringIO()), str(tissue), str(scene),
                             log=lambda *_: None)
    assert code == 0
    assert 1 in load_tissue(str(tissue)).lut['small_patch'].kh_scale
    # A second call finds the table and runs nothing.
    assert ensure_calibrated(Bringup(out=io.StringIO()), str(tissue), str(scene)) == 0


def _with_node_corrections(corrections):
    doc = _tissue_text()
    doc['/**']['ros__parameters']['lut'] = {'flat_patch': {
        'x_over_l': [0.1, 0.5, 1.0], 'ring2_kh_scale': [1.0, 0.8, 0.6],
        'ring2_km_scale': [1.0, 0.8, 0.6],
        'node_corrections': {'mesh_fingerprint': 'f00d', **corrections}}}
    return doc


BAD_CORRECTIONS = {
    'short row': ({'x_over_l': [0.1, 1.0], 'ring2': {'node_4': [1.0]}},
                  "'lut.flat_patch.node_corrections.ring2.node_4' must hold 2 positive"),
    'no such rings': ({'x_over_l': [0.1, 1.0], 'ring3': {'node_4': [1.0, 1.0]}},
                      "'lut.flat_patch.node_corrections.ring3' must be ring<K> for a ring "
                      'count the table holds ([2])'),
    'node name': ({'x_over_l': [0.1, 1.0], 'ring2': {'four': [1.0, 1.0]}},
                  "'lut.flat_patch.node_corrections.ring2.four' must be node_<index>"),
    'negative': ({'x_over_l': [0.1, 1.0], 'ring2': {'node_4': [1.0, -1.0]}},
                 "'lut.flat_patch.node_corrections.ring2.node_4' must hold 2 positive"),
    'grid': ({'x_over_l': [0.5, 0.1], 'ring2': {'node_4': [1.0, 1.0]}},
             "'lut.flat_patch.node_corrections.x_over_l' must hold at least 2 positive"),
}


@pytest.mark.parametrize('case', sorted(BAD_CORRECTIONS))
def test_malformed_node_corrections_name_file_and_key(tmp_path, case):
    corrections, message = BAD_CORRECTIONS[case]
    path = tmp_path / 'nodes.yaml'
    path.write_text(yaml.safe_dump(_with_node_corrections(corrections)))
    with pytest.raises(ConfigError) as err:
        load_tissue(str(path))
    assert str(path) in str(err.value) and message in str(err.value)


def test_node_factor_applies_at_its_node_only_and_round_trips(tmp_path):
    from hapticsub_ros.core.files.tissue_files import lut_to_document
    path = tmp_path / 'nodes.yaml'
    path.write_text(yaml.safe_dump(_with_node_corrections(
        {'x_over_l': [0.1, 1.0], 'ring2': {'node_4': [1.1, 0.9]}})))
    table = load_tissue(str(path)).lut['flat_patch']
    lut = LookupTable(table)
    assert lut(2, 0.5) == pytest.approx((0.8, 0.8))
    assert lut(2, 0.5, 6, node=3) == pytest.approx((0.8, 0.8))
    c = 1.1 + (0.9 - 1.1) * (0.5 - 0.1) / 0.9  # the factor, interpolated linearly
    assert lut(2, 0.5, 6, node=4) == pytest.approx((0.8 * c, 0.8 * c))
    assert lut.bound(2) == pytest.approx((1.1, 1.1))  # 1.0 * the largest factor
    doc = lut_to_document(table)
    assert doc['node_corrections'] == {'mesh_fingerprint': 'f00d', 'x_over_l': [0.1, 1.0],
                                       'ring2': {'node_4': [1.1, 0.9]}}
    with pytest.raises(ConfigError, match="'node_corrections.mesh_fingerprint' is f00d"):
        lut.check_mesh(patch(3))
    assert lut.without_node_factors()(2, 0.5, 6, node=4) == pytest.approx((0.8, 0.8))


def test_symmetric_nodes_share_a_class_and_get_the_same_constants():
    """One calibration serves a class: check it against separate calibrations."""
    from hapticsub_ros.calibration.tables import symmetry_classes
    coarse = patch(3)
    groups = symmetry_classes(coarse, range(coarse.n_nodes))
    assert sorted(len(g) for g in groups) == [1, 6, 6, 6, 6, 12]  # hexagon of 37 nodes
    offsets, nbrs = coarse.neighbours()
    first = int(nbrs[offsets[0]])  # a node of the centre's first ring
    ring = next(g for g in groups if first in g)
    assert set(ring) == set(nbrs[offsets[0]:offsets[1]].tolist())
    a, b = Calibrator(coarse, ring[0]), Calibrator(coarse, ring[3])
    for x in (0.2, 0.7):
        fa, fb = a.coarse_force([x])[0], b.coarse_force([x])[0]
        assert fa == pytest.approx(fb, rel=1e-9)
        sa = a.solve_fixed_ratio(1, x * a.element_size, fa, 1.0)
        sb = b.solve_fixed_ratio(1, x * b.element_size, fb, 1.0)
        assert sa == pytest.approx(sb, rel=1e-7)
    # Nodes of different classes need different constants (what the factors are for).
    other = next(g for g in groups if len(g) == 12)[0]
    c = Calibrator(coarse, other)
    fc = c.coarse_force([0.7])[0]
    assert abs(c.solve_fixed_ratio(1, 0.7 * c.element_size, fc, 1.0) / sa - 1) > 1e-3


def test_run_time_interpolation_is_numpys_to_the_bit():
    from hapticsub_ros.core.files.lut import interp
    rng = np.random.default_rng(3)
    xp = np.sort(rng.uniform(0.02, 1.0, 50))
    fp = rng.uniform(0.5, 1.5, 50)
    xs = np.concatenate([rng.uniform(-0.5, 1.5, 5000), xp, [xp[0], xp[-1]]])
    ours = np.array([interp(xp.tolist(), fp.tolist(), float(x)) for x in xs])
    np.testing.assert_array_equal(ours, np.interp(xs, xp, fp))
