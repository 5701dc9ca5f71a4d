"""The simulator: contact, subdivision events, moving contact, bad input, purity of core."""
import ast
import os

import numpy as np
import pytest

from hapticsub_ros.core.sim.simulator import Simulator
from hapticsub_ros.core.statics.statics import press_force

from meshes import L, dome, patch, ring_refinement

CORE = os.path.join(os.path.dirname(__file__), '..', 'hapticsub_ros', 'core')


def press(sim, depth, steps=400, ramp=100):
    force = None
    for k in range(steps):
        force = sim.step(np.array([0.0, 0.0, 1e-4 - (depth + 1e-4) * min(1.0, k / ramp)]))
    return force


def test_press_subdivides_and_release_coarsens():
    sim = Simulator(patch(5), rings=2)
    force = press(sim, 0.4 * L)
    assert sim.contact == 0
    assert sim.mesh.n_nodes > sim.coarse.n_nodes
    assert force[2] > 0 and abs(force[0]) < 1e-9 * force[2]
    for _ in range(5):
        sim.step(np.array([0.0, 0.0, 0.01]))
    assert sim.contact == -1 and sim.mesh.n_nodes == sim.coarse.n_nodes
    assert [e for _s, e, _c in sim.events] == ['subdivide', 'coarsen']
    assert sim.counters.subdivisions == 1 and sim.counters.coarsenings == 1


def test_settled_force_equals_static_force_on_the_subdivided_mesh():
    coarse = patch(5, damping=0.2)
    sim = Simulator(coarse, rings=2)
    force = press(sim, 0.5 * L, steps=3000, ramp=200)
    fine = ring_refinement(coarse, 2)[1].mesh
    static, _ = press_force(fine, 0, 0.5 * L)
    np.testing.assert_allclose(force, static, rtol=1e-6, atol=1e-6 * np.linalg.norm(static))


def test_without_rings_nothing_is_subdivided():
    sim = Simulator(patch(4), rings=0)
    press(sim, 0.3 * L)
    assert sim.mesh.n_nodes == sim.coarse.n_nodes
    assert sim.counters.subdivisions == 0


def test_sweep_moves_the_contact_and_keeps_mass():
    coarse = dome(3)
    sim = Simulator(coarse, rings=1)
    total = coarse.node_mass.sum()
    contacts = set()
    for k in range(1500):
        s = k / 1500
        x = -0.03 + 0.06 * s
        z = np.sqrt(0.1 ** 2 - x ** 2) - 0.1 - 0.004
        force = sim.step(np.array([x, 0.0, z]))
        assert np.isfinite(force).all()
        contacts.add(sim.contact)
        assert sim.mesh.node_mass.sum() == pytest.approx(total, rel=1e-12)
    assert len(contacts) >= 4
    assert sim.counters.subdivisions >= 3
    assert any(e == 'resubdivide' for _s, e, _c in sim.events)


def test_non_finite_tip_is_dropped_and_counted():
    sim = Simulator(patch(3), rings=1)
    press(sim, 0.2 * L, steps=50, ramp=10)
    before = sim.mesh.node_pos.copy()
    for bad in ([np.nan, 0, 0], [0, np.inf, 0], [1.0, 2.0], [0.0, 0.0, -1.0]):
        assert sim.step(np.array(bad, dtype=float)) is None
    assert sim.counters.dropped_inputs == 4 and sim.counters.jumps == 1
    np.testing.assert_array_equal(sim.mesh.node_pos, before)


def test_a_single_outlier_is_dropped_and_the_session_goes_on():
    sim = Simulator(patch(4), rings=1)
    before = press(sim, 0.2 * L, steps=100, ramp=20)
    assert sim.step(np.array([0.08, 0.0, -0.2 * L])) is None
    after = sim.step(np.array([0.0, 0.0, -0.2 * L]))
    assert after is not None and sim.contact == 0
    np.testing.assert_allclose(after, before, rtol=1e-3, atol=1e-9)
    assert sim.counters.jumps == 1 and sim.counters.reanchors == 0


def test_a_confirmed_jump_reanchors_without_an_impulse_and_contact_resumes():
    """Pressed at the centre, then the stylus shows up 8 cm away inside the tissue (a
    re-homed device): two poses are dropped, the third re-anchors. The contact is released,
    not grabbed at depth (zero force); once the tip has been outside, a press there starts
    from the surface: the force grows from zero in small 1 ms steps."""
    sim = Simulator(patch(5), rings=1)
    before = press(sim, 0.2 * L, steps=1000, ramp=200)
    far = np.array([2.8 * L, 0.0, -0.2 * L])
    answers = [sim.step(far) for _ in range(50)]
    assert answers[0] is None and answers[1] is None
    assert sim.counters.jumps == 2 and sim.counters.reanchors == 1
    assert [e for _s, e, _c in sim.events].count('reanchor') == 1
    assert sim.contact == -1
    assert all(np.linalg.norm(f) < 1e-12 for f in answers[2:])
    for k in range(20):  # out of the tissue, then a press at the new place
        sim.step(far + [0.0, 0.0, 0.3 * L * min(1.0, k / 5)])
    forces = [np.linalg.norm(sim.step(far + [0.0, 0.0, 0.3 * L - 0.5 * L * min(1.0, k / 200)]))
              for k in range(1000)]
    # (the ramp itself adds up to ~3% a step here; entering at depth would be ~100%)
    assert max(np.abs(np.diff(forces))) < 0.05 * np.linalg.norm(before)
    assert sim.contact >= 0 and forces[-1] > 0.5 * np.linalg.norm(before)


def test_a_burst_of_lost_poses_at_device_speed_is_no_jump():
    """A stroke at 1 m/s across the patch, 3 mm deep, with 80 ms of poses lost (8 cm):
    given the poses' times, every pose after the gap is stepped, nothing re-anchors; the
    same poses without times are a jump."""
    def stroke(with_times):
        sim = Simulator(patch(6), rings=1)
        press(sim, 0.1 * L, steps=300, ramp=100)
        answered = 0
        for k in range(160):
            if 40 <= k < 120:
                continue  # lost on the network
            tip = np.array([1e-3 * k, 0.0, -0.1 * L])
            answered += sim.step(tip, 1.0 + 1e-3 * k if with_times else None) is not None
        return sim, answered
    sim, answered = stroke(True)
    assert answered == 80 and sim.counters.jumps == 0 and sim.counters.reanchors == 0
    sim, answered = stroke(False)
    assert sim.counters.jumps >= 1


def test_divergence_resets_to_rest_and_goes_on():
    sim = Simulator(patch(3), rings=1)
    press(sim, 0.2 * L, steps=50, ramp=10)
    sim.mesh.node_vel[5] = np.nan  # a state gone bad
    forces = [sim.step(np.array([0.0, 0.0, -0.2 * L])) for _ in range(20)]
    assert sim.counters.resets == 1
    assert all(np.isfinite(f).all() for f in forces)
    assert np.isfinite(sim.mesh.node_pos).all()


def test_energy_above_the_limit_resets():
    sim = Simulator(patch(3), rings=0, energy_limit=1e-3)
    press(sim, 0.5 * L, steps=100, ramp=10)
    assert sim.counters.resets >= 1


def test_rings_zero_builds_no_subdivision_machinery(monkeypatch):
    import hapticsub_ros.core.sim.configurations as configurations
    import hapticsub_ros.core.sim.simulator as simulator
    def forbidden(*_a, **_k):
        raise AssertionError('subdivision machinery built with rings = 0')
    monkeypatch.setattr(simulator, 'Topology', forbidden)
    monkeypatch.setattr(configurations, 'refine', forbidden)
    monkeypatch.setattr(configurations, 'coarse_refinement', forbidden)
    sim = Simulator(patch(4), rings=0)
    force = press(sim, 0.3 * L)
    assert sim.topology is None and force[2] > 0


def test_core_never_imports_rclpy():
    for root, _dirs, files in os.walk(CORE):
        for name in files:
            if not name.endswith('.py'):
                continue
            tree = ast.parse(open(os.path.join(root, name)).read())
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    mods = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom):
                    mods = [node.module or '']
                else:
                    continue
                assert not any(m.split('.')[0] in ('rclpy', 'rosbags') for m in mods), name


@pytest.mark.parametrize('corrected', [True, False])
def test_force_at_an_off_centre_node_matches_the_coarse_force(corrected):
    """The shipped default scene pressed near its border, where the centre's table alone
    is off by about 1%: with the node's factor the settled force is the coarse force."""
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    from hapticsub_ros.core.sim.simulator import build_simulator
    scene, tissue = load_scene('flat_patch'), load_tissue('paper_default')
    sim = build_simulator(scene, tissue)
    factors = sim.table.scales.by_node[2]
    node = min(factors, key=lambda n: factors[n].min())  # the node farthest from its class
    assert factors[node].min() < 0.99
    if not corrected:
        sim.table.scales = sim.table.scales.without_node_factors()
    rest = sim.coarse.node_rest[node]
    depth = 0.5 * sim.element_size
    force = None
    for k in range(3000):
        force = sim.step(rest + np.array([0.0, 0.0, 1e-4 - (depth + 1e-4) * min(1, k / 300)]))
    assert sim.contact == node
    coarse, _ = press_force(sim.coarse, node, depth)
    error = np.linalg.norm(force) / np.linalg.norm(coarse) - 1
    if corrected:
        assert abs(error) < 0.005
    else:
        assert abs(error) > 0.005


def test_a_table_whose_node_factors_belong_to_another_mesh_is_refused(tmp_path):
    from hapticsub_ros.core.files.config import ConfigError, load_scene, load_tissue
    from hapticsub_ros.core.sim.simulator import build_simulator
    edited = tmp_path / 'flat_patch.yaml'  # same name, one more ring of elements
    edited.write_text('scene:\n  name: flat_patch\n  geometry: {type: flat_patch, rings: 7}\n'
                      '  tissue: paper_default\n  rings: 2\n')
    tissue = load_tissue('paper_default')
    with pytest.raises(ConfigError, match="lut.flat_patch: key 'node_corrections."
                                          "mesh_fingerprint'"):
        build_simulator(load_scene(str(edited)), tissue)


def test_the_contact_and_the_force_model_have_one_name_each():
    """build_simulator takes the contact as `contact_kind` only (another keyword is refused
    as any unknown one is), and the device-side force model is `LocalForceModel` only."""
    from hapticsub_ros.core import local_model
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    from hapticsub_ros.core.sim.simulator import build_simulator
    scene, tissue = load_scene('flat_patch'), load_tissue('paper_default')
    assert build_simulator(scene, tissue, contact_kind='node').contact_kind == 'node'
    with pytest.raises(TypeError, match='contact_model'):
        build_simulator(scene, tissue, contact_model='node')
    assert not hasattr(local_model, 'ContactModel')
