"""The ball tool's calibration (core/statics/ball_statics.py, calibration/ball_job.py): its static
press against the independent solve in test_ball.py, the shipped tables keeping the coarse
ball force under subdivision, the footprint the area covers, and the tables' file keys."""
import numpy as np
import pytest

from hapticsub_ros.calibration.ball_job import parse_radii
from hapticsub_ros.core.statics.ball_statics import BallPress
from hapticsub_ros.core.files.config import ConfigError, load_scene, load_tissue
from hapticsub_ros.core.files.lut import LookupTable
from hapticsub_ros.core.statics.lut_calibration import Calibrator, check_forces
from hapticsub_ros.core.sim.simulator import build_simulator
from hapticsub_ros.core.files.tissue_files import lut_to_document, write_tissue

from test_ball import settle, static_ball_press

#: The shipped radii (R / L) of the tables.
SHIPPED = [1.0 / 3.0, 0.5, 2.0 / 3.0, 1.0, 1.5]


@pytest.fixture(scope='module')
def patch():
    scene, tissue = load_scene('flat_patch'), load_tissue('paper_default')
    return scene, tissue, scene.build_mesh(tissue)


@pytest.mark.parametrize('ratio', [1.0, 1.5])
def test_the_ball_press_is_the_independent_static_solve(patch, ratio):
    """The free ball (no node pinned) on the coarse patch, 0.6 L deep: the force within
    1e-5 of the dense penalty solve written in test_ball.py, the same equilibrium, and the
    pinned press equal to it (the patch is symmetric about the press axis)."""
    scene, _, coarse = patch
    L, node = coarse.element_size(), scene.contact_node
    normal = coarse.vertex_normals()[node]
    free = BallPress(coarse.copy(), coarse.node_rest[node], -normal, ratio * L)
    pinned = BallPress(coarse.copy(), coarse.node_rest[node], -normal, ratio * L, pin=node)
    depth = 0.6 * L
    pos, force = free.solve(depth)
    centre = free.centre(depth)
    x, expected = static_ball_press(coarse, centre, ratio * L, centre + [0.0, 0.0, 2e-3])
    assert np.linalg.norm(force - expected) <= 1e-5 * np.linalg.norm(expected)
    assert np.abs(pos - x).max() < 1e-6
    # (the free ball's node sits its push / kappa inside: 1e-8 m, 1e-6 of the force)
    assert pinned.force(depth) == pytest.approx(np.linalg.norm(force), rel=1e-5)
    # Nothing inside the ball by more than the penalty's micrometre fraction.
    assert (ratio * L - np.linalg.norm(pos - centre, axis=1)).max() < 1e-7


def test_a_ball_smaller_than_an_element_presses_like_the_point(patch):
    """R = L/10 touches the contact node only while x <= 0.3 L: its pinned press is the
    paper's point press to the solver's tolerance."""
    scene, _, coarse = patch
    grid = np.array([0.05, 0.1, 0.2, 0.3])
    point = Calibrator(coarse, scene.contact_node).coarse_force(grid)
    ball = Calibrator(coarse, scene.contact_node,
                      tool_radius=0.1 * coarse.element_size()).coarse_force(grid)
    np.testing.assert_allclose(ball, point, rtol=1e-7)


@pytest.fixture(scope='module')
def ball_calibrators():
    """{(scene, R/L): (Calibrator of the ball, its shipped table)} for paper_default."""
    tissue = load_tissue('paper_default')
    out = {}
    for name in ('flat_patch', 'hemisphere'):
        scene = load_scene(name)
        coarse = scene.build_mesh(tissue)
        lut = LookupTable.for_scene(tissue, name)
        for r in SHIPPED:
            out[(name, r)] = (Calibrator(coarse, scene.contact_node,
                                         tool_radius=r * coarse.element_size()),
                              lut.for_ball(r, 2, 'calibrate'))
    return out


@pytest.mark.slow
@pytest.mark.parametrize('ratio', SHIPPED)
@pytest.mark.parametrize('scene, rings', [('flat_patch', 1), ('flat_patch', 2),
                                          ('flat_patch', 3), ('hemisphere', 2)])
def test_the_shipped_ball_tables_keep_the_coarse_ball_force(ball_calibrators, scene, rings,
                                                            ratio):
    """Every shipped radius, 1-3 rings on the flat patch and 2 on the hemisphere (its pole),
    every depth of the grid: the subdivided mesh pressed by the ball with the table's
    constants (fresh static solves) needs the coarse mesh's force within 0.5%; with the
    constants left as built (an uncalibrated table) the same check fails."""
    cal, lut = ball_calibrators[(scene, ratio)]
    grid = lut.grid
    target = cal.coarse_force(grid)
    points = [(x, lut.kh[rings][i], lut.km[rings][i]) for i, x in enumerate(grid)]
    errors = np.array(check_forces(cal, rings, points)) / target - 1.0
    assert np.abs(errors).max() < 0.005, f'worst {np.abs(errors).max():.2e}'
    raw = np.array(check_forces(cal, rings, [(x, 1.0, 1.0) for x in grid[::5]]))
    assert np.abs(raw / target[::5] - 1.0).max() > 0.02


@pytest.mark.parametrize('ratio, depths', [(0.5, (0.2, 0.35)), (1.0, (0.2, 0.5, 0.8)),
                                           (1.5, (0.2, 0.5, 0.8, 1.0))])
def test_the_simulator_keeps_the_coarse_ball_force_under_subdivision(patch, ratio, depths):
    """The running simulator, 2 rings, the ball pressed and held: the settled force within
    0.5% of the coarse mesh's static ball press at the same depth (R = L/2 only where its
    free ball stays on its node: deeper than about R it slips between the fine nodes,
    docs/benchmarks/ball.md)."""
    scene, tissue, coarse = patch
    L, node = coarse.element_size(), scene.contact_node
    normal = coarse.vertex_normals()[node]
    rest = coarse.node_rest[node]
    sim = build_simulator(scene, tissue, rings=2, tool_radius=ratio * L, sleep_tol=None)
    coarse_press = BallPress(coarse.copy(), rest, -normal, ratio * L, pin=node)
    for x in depths:
        centre = rest + (ratio * L - x * L) * normal
        above = rest + (ratio * L - 1e-4) * normal
        force = settle(sim, lambda t: above + (centre - above) * t)
        assert np.linalg.norm(force) == pytest.approx(coarse_press.force(x * L), rel=0.005)
        sim.reset()


def test_the_subdivided_area_covers_every_node_the_ball_touches(patch):
    """A ball of 1.5 L pressed 35 mm and slid 2 L across the 1-ring patch: at every step
    each node it holds is a node of the configuration's subdivided area (its rings counted
    from the footprint), and the configuration follows the contact node."""
    scene, tissue, coarse = patch
    L = coarse.element_size()
    radius = 1.5 * L
    sim = build_simulator(scene, tissue, rings=1, tool_radius=radius, sleep_tol=None)
    rest = coarse.node_rest[scene.contact_node]
    start = rest + np.array([0.0, 0.0, radius - 0.035])
    settle(sim, lambda t: start + np.array([0.0, 0.0, 2e-3]) * (1 - t), steps=400, ramp=200)
    seen = set()
    for k in range(1200):
        sim.step(start + np.array([2.0 * L * k / 1200, 0.0, 0.0]))
        cfg = sim.config
        held = sim.instruments[0].holder.held_nodes(cfg)
        assert held, k
        assert set(held) <= set(cfg.refinement.area_nodes.tolist()), k
        seen.add(sim.contact)
    assert len(seen) >= 3


@pytest.mark.parametrize('text, expected', [('L/3', 1 / 3), ('0.5L', 0.5), ('2L/3', 2 / 3),
                                            ('L', 1.0), ('0.015', 0.5), ('0', None)])
def test_tool_radii_are_metres_or_multiples_of_the_element(text, expected):
    out = parse_radii([text], 0.03)
    assert out == ([] if expected is None else [pytest.approx(expected, rel=1e-9)])


@pytest.mark.parametrize('bad', ['-0.01', 'nan', 'inf', 'big', '-L/2'])
def test_a_bad_tool_radius_is_one_line_naming_it(bad):
    with pytest.raises(ConfigError, match=r'--tool-radius: .*' + bad.replace('/', '.')):
        parse_radii([bad], 0.03)


def test_the_ball_tables_round_trip_and_bad_keys_are_named(tmp_path, patch):
    """The shipped ball section written back reads the same; a decreasing radius list or a
    missing radius table is one error naming the file and the key."""
    import yaml
    scene, tissue, _ = patch
    table = tissue.lut[scene.name]
    path = tmp_path / 'ball.yaml'
    write_tissue(str(path), tissue, {scene.name: lut_to_document(table)})
    again = load_tissue(str(path)).lut[scene.name]
    assert sorted(again.by_radius) == sorted(table.by_radius)
    for r in table.by_radius:
        np.testing.assert_array_equal(again.by_radius[r][0][2], table.by_radius[r][0][2])
    assert again.ball_inputs == table.ball_inputs
    doc = yaml.safe_load(path.read_text())
    ball = doc['/**']['ros__parameters']['lut'][scene.name]['ball']
    for change, key in ((lambda b: b.update(radius_over_l=b['radius_over_l'][::-1]),
                         'ball.radius_over_l'),
                        (lambda b: b.pop('radius_2'), 'ball.radius_2')):
        broken = yaml.safe_load(path.read_text())
        change(broken['/**']['ros__parameters']['lut'][scene.name]['ball'])
        bad = tmp_path / 'bad.yaml'
        bad.write_text(yaml.safe_dump(broken))
        with pytest.raises(ConfigError, match=f"{bad}: key 'lut.{scene.name}.{key}"):
            load_tissue(str(bad))
    assert ball['inputs']['point_fingerprint'] == table.inputs['fingerprint']


@pytest.mark.slow
def test_a_radius_between_the_shipped_ones_is_calibrated_on_demand(tmp_path, patch):
    """R = 0.8 L is refused with the command that makes its table; that command run as
    printed (one radius more: the shipped ones are kept, seconds) gives a table under which
    the simulator keeps the coarse ball force within 0.5%."""
    import shlex
    import subprocess
    from ros_helpers import executable
    scene, tissue, coarse = patch
    L = coarse.element_size()
    path = tmp_path / 'tissue.yaml'
    path.write_text(open(tissue.path).read())
    with pytest.raises(ConfigError, match='make it with: ') as info:
        build_simulator(scene, load_tissue(str(path)), tool_radius=0.8 * L)
    command = shlex.split(str(info.value).split('make it with: ')[1])
    assert command[0] == 'hapticsub' and command[-1] == f'{0.8 * L:g}'
    result = subprocess.run([executable('hapticsub')] + command[1:] + ['--jobs', '1'],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    assert 'ball tables of R/L 0.333, 0.5, 0.667, 1, 1.5 are up to date: kept' in \
        result.stdout + result.stderr     # one radius more costs one radius
    mine = load_tissue(str(path))
    for r, (kh, _km, _classes) in tissue.lut[scene.name].by_radius.items():
        np.testing.assert_array_equal(mine.lut[scene.name].by_radius[r][0][2], kh[2])
    assert len(mine.lut[scene.name].by_radius) == len(tissue.lut[scene.name].by_radius) + 1
    sim = build_simulator(scene, mine, rings=2, tool_radius=0.8 * L, sleep_tol=None)
    rest = coarse.node_rest[scene.contact_node]
    press = BallPress(coarse.copy(), rest, [0.0, 0.0, -1.0], 0.8 * L,
                      pin=scene.contact_node)
    centre = rest + np.array([0.0, 0.0, 0.8 * L - 0.5 * L])
    force = settle(sim, lambda t: centre + np.array([0.0, 0.0, 0.5 * L + 1e-4]) * (1 - t))
    assert np.linalg.norm(force) == pytest.approx(press.force(0.5 * L), rel=0.005)


@pytest.mark.parametrize('ratio', [0.5, 1.0])
def test_a_ball_sliding_across_the_subdivided_patch_has_no_force_step(patch, ratio):
    """The sliding benchmark's slide (5 mm deep, 20 mm/s, -60 to +60 mm along the mesh's
    edges, five moves of the subdivided area) with a ball on the 2-ring patch: no 1 ms step
    of 1% of the force, at the area's moves too (the held set is carried across them). Its
    range is +-6-7% (the ball passes over and between fine nodes; the point contact's
    spread has no ball counterpart yet): guarded here at 8%, the +-2% target is not met
    (docs/benchmarks/ball.md)."""
    from test_point_spread import _bumps, _sweep
    scene, tissue, coarse = patch
    radius = ratio * coarse.element_size()
    sim = build_simulator(scene, tissue, tool_radius=radius)

    class Lowest:      # the sweep's tip is the ball's lowest point
        def step(self, tip):
            return sim.step(tip + np.array([0.0, 0.0, radius]))
    step, half_range = _bumps(_sweep(Lowest(), 0.005))
    assert sim.counters.subdivisions >= 5
    assert step < 0.01 and half_range < 0.08, (step, half_range)
