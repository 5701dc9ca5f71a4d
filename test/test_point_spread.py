"""Point contact: a held point between nodes, and a slide without bumps."""
import numpy as np
import pytest

from hapticsub_ros.core.files.config import load_scene, load_tissue
from hapticsub_ros.core.step.integrators import Stepper
from hapticsub_ros.core.sim.simulator import build_simulator

from meshes import patch

METHODS = ['symplectic', 'implicit']


def _tri(mesh):
    """A triangle at the patch's centre node 0 and barycentric weights inside it."""
    tri = mesh.tri_nodes[np.nonzero((mesh.tri_nodes == 0).any(axis=1))[0][0]]
    return tri.astype(np.int64), np.array([0.5, 0.3, 0.2])


@pytest.mark.parametrize('method', METHODS)
def test_a_point_held_at_one_node_is_the_nodal_contact_bit_for_bit(method):
    a, b = patch(3), patch(3)
    sa, sb = Stepper(a, 1e-3, method=method), Stepper(b, 1e-3, method=method)
    for k in range(60):
        offset = np.array([0.0, 0.0, -2e-4 * k])
        fa = sa.step(0, a.node_rest[0] + offset)
        fb = sb.step_point([0], [1.0], offset)
        assert np.array_equal(fa, fb)
    assert np.array_equal(a.node_pos, b.node_pos)


@pytest.mark.parametrize('method', METHODS)
def test_the_held_point_sits_on_its_goal_and_the_others_move_freely(method):
    m = patch(3)
    st = Stepper(m, 1e-3, method=method)
    nodes, w = _tri(m)
    wn = w / np.linalg.norm(w)
    for k in range(200):
        offset = np.array([0.0, 0.0, -0.006 * min(1.0, k / 100)])
        st.step_point(nodes, w, offset)
        held = wn @ (m.node_pos[nodes] - m.node_rest[nodes])
        assert np.allclose(held, offset, rtol=0, atol=1e-12)
    # The press is shared: each node goes down, in the order of its weight.
    down = -(m.node_pos[nodes, 2] - m.node_rest[nodes, 2])
    assert np.all(down > 0) and down[0] > down[1] > down[2]


@pytest.mark.parametrize('method', METHODS)
def test_on_home_springs_alone_a_press_between_nodes_takes_the_nodal_force(method):
    """Km = 0: each node stands on its own spring, so at rest under a held point the
    normalised weights put node k at w_k d / |w| and the force is Kh d anywhere."""
    kh, depth = 60.0, 0.004
    m = patch(3, km=1e-12, kh=kh)
    st = Stepper(m, 1e-3, method=method)
    nodes, w = _tri(m)
    for _ in range(3000):
        force = st.step_point(nodes, w, np.array([0.0, 0.0, -depth]))
    assert force[2] == pytest.approx(kh * depth, rel=1e-6)
    expected = w / np.linalg.norm(w) * depth
    assert np.allclose(m.node_rest[nodes, 2] - m.node_pos[nodes, 2], expected, rtol=1e-6)


def _sweep(sim, depth, y=0.0, speed=0.02, x0=-0.06, x1=0.06):
    """Forces [N] of a slide at constant depth across the flat patch (press, hold, slide)."""
    for k in range(300):
        sim.step(np.array([x0, y, -depth * (k + 1) / 300]))
    for _ in range(200):
        sim.step(np.array([x0, y, -depth]))
    n = int(round((x1 - x0) / speed / 1e-3))
    return np.array([np.linalg.norm(sim.step(np.array([x0 + (x1 - x0) * k / n, y, -depth])))
                     for k in range(n + 1)])


@pytest.fixture(scope='module')
def flat():
    scene = load_scene('flat_patch')
    return scene, load_tissue(scene.tissue)


def _bumps(forces):
    """(largest 1 ms step, half the range) of a slide's forces, relative to their mean."""
    mean = forces.mean()
    return np.abs(np.diff(forces)).max() / mean, (forces.max() - forces.min()) / 2 / mean


@pytest.fixture(scope='module')
def point_sim(flat):
    return build_simulator(*flat, contact_kind='point')


def test_the_nodal_contact_bumps_where_the_nearest_node_changes(flat):
    """The issue's sweep (5 mm deep, 20 mm/s, -60 to +60 mm, four node switches) on the
    paper's nodal contact: the measure below fails it."""
    step, half_range = _bumps(_sweep(build_simulator(*flat, contact_kind='node'), 0.005))
    assert step > 0.05 and half_range > 0.05


@pytest.mark.parametrize('y', [0.0, 0.0075], ids=['along edges', 'across triangles'])
def test_a_slide_across_the_flat_patch_has_no_bumps_with_the_point_contact(point_sim, y):
    """The same sweep with the point contact, along the mesh's edges (one or two held
    nodes) and a quarter element off them (three): no 1 ms step of 1%, range within 2%."""
    point_sim.reset()
    before = point_sim.counters.subdivisions
    step, half_range = _bumps(_sweep(point_sim, 0.005, y))
    assert point_sim.counters.subdivisions - before >= 4 + 1   # the contact moved 4 times
    assert step < 0.01 and half_range <= 0.02, (step, half_range)


def test_a_press_at_the_calibration_node_is_unchanged_by_the_point_contact(flat):
    forces = []
    for model in ('node', 'point'):
        sim = build_simulator(*flat, contact_kind=model)
        for k in range(600):
            f = sim.step(np.array([0.0, 0.0, -0.01 * min(1.0, (k + 1) / 300)]))
        forces.append(f)
    assert np.linalg.norm(forces[1] - forces[0]) <= 1e-3 * np.linalg.norm(forces[0])


def test_the_spread_is_one_at_a_node_and_continuous_through_its_knots():
    from hapticsub_ros.core.sim.point_spread import KNOTS, SpreadTable
    table = SpreadTable([0.1, 0.5], [1.1, 1.3], [1.05, 1.2])
    assert table(1.0, 0.3) == 1.0
    assert table(1.0 - 1e-12, 0.3) == pytest.approx(1.0, abs=1e-9)
    for knot in KNOTS:
        below, above = table(knot - 1e-9, 0.3), table(knot + 1e-9, 0.3)
        assert below == pytest.approx(above, rel=1e-6)
    assert table(0.5, 0.3) == pytest.approx(np.sqrt(1.1 * 1.3))   # log s halfway in x
    assert table(0.68, 0.5) == pytest.approx(1.2)      # the third's, at the grid's end
    assert table(1 / 3, 0.1) == pytest.approx(1.1 ** (np.log(1 / 3) / np.log(0.5)))


@pytest.mark.slow
def test_a_calibrated_spread_is_kept_and_a_second_start_reads_it(tmp_path, monkeypatch):
    """The spread is calibrated once a machine: the next process (here: an empty process
    cache) reads the same table from its file and calibrates nothing; a broken file is
    calibrated again."""
    import hapticsub_ros.core.sim.point_spread as ps
    import hapticsub_ros.core.sim.simulator as simulator
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    monkeypatch.setattr(simulator, '_SPREADS', {})
    scene, tissue = load_scene('flat_patch'), load_tissue('paper_default')
    first = simulator.build_simulator(scene, tissue, contact_kind='point').point_spread
    files = list((tmp_path / 'hapticsub_ros' / 'spreads').iterdir())
    assert len(files) == 1
    monkeypatch.setattr(simulator, '_SPREADS', {})

    def forbidden(*_a, **_k):
        raise AssertionError('calibrated although a kept spread was there')
    monkeypatch.setattr(ps, 'point_spreads', forbidden)
    again = simulator.build_simulator(scene, tissue, contact_kind='point').point_spread
    for name in ('x_over_l', 'at_mid', 'at_third'):
        np.testing.assert_array_equal(getattr(again, name), getattr(first, name))
    files[0].write_text('{"x_over_l": [0.1')
    assert ps.load_spread(str(files[0])) is None
