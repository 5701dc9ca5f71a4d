"""Integrators: energy without input, stability by the automatic choice, held contact."""
import numpy as np
import pytest

from hapticsub_ros.core.step.integrators import Stepper, choose_method
from hapticsub_ros.core.springs import mesh_energy
from hapticsub_ros.core.statics.statics import press_force

from meshes import dome, patch, perturbed


def _total_energy(m):
    u, t = mesh_energy(m)
    return u + t


@pytest.mark.parametrize('method', ['symplectic', 'implicit'])
def test_energy_does_not_grow_with_damping_and_no_input(method):
    m = perturbed(dome(2), 0.004, seed=7)
    stepper = Stepper(m, 1e-3, method=method)
    e0 = _total_energy(m)
    energies = [e0]
    for _ in range(400):
        stepper.step()
        energies.append(_total_energy(m))
    energies = np.array(energies)
    # Symplectic Euler's energy oscillates within O(h omega) around the true one, so compare
    # against the start with a small allowance there; backward Euler is monotone.
    allowance = 0.05 if method == 'symplectic' else 1e-9
    assert energies.max() <= e0 * (1 + allowance)
    assert energies[-1] < 0.5 * e0
    if method == 'implicit':
        assert np.all(np.diff(energies) <= 1e-12 * e0)


def test_held_contact_node_sits_on_target_after_each_step():
    for method in ('symplectic', 'implicit'):
        m = patch(3)
        stepper = Stepper(m, 1e-3, method=method)
        target = np.array([0.001, -0.002, -0.01])
        for k in range(5):
            stepper.step(0, target * (k + 1) / 5)
            np.testing.assert_allclose(m.node_pos[0], target * (k + 1) / 5, atol=1e-15)


@pytest.mark.parametrize('method', ['symplectic', 'implicit'])
def test_settled_dynamic_force_equals_static_force(method):
    m = patch(4, damping=0.2)
    depth = 0.012
    static, _ = press_force(m, 0, depth)
    stepper = Stepper(m, 1e-3, method=method)
    target = m.node_rest[0] + [0, 0, -depth]
    for k in range(3000):
        force = stepper.step(0, target * min(1.0, (k + 1) / 200))
    np.testing.assert_allclose(force, static, rtol=1e-6, atol=1e-6 * np.linalg.norm(static))


def test_automatic_choice_sub_steps_then_switches_to_implicit():
    soft = patch(3)
    assert choose_method(soft, 1e-3) == ('symplectic', 1)
    stiff = patch(3, kh=1e4, km=1e4, mass=1e-4)
    assert choose_method(stiff, 1e-3)[0] == 'implicit'
    mid = patch(3, kh=600.0, km=600.0)
    method, n = choose_method(mid, 1e-3)
    assert method == 'symplectic' and n > 1


def test_automatic_choice_is_stable_where_one_explicit_step_blows_up():
    m = patch(3, kh=1e4, km=1e4, mass=1e-4, damping=1e-3)
    target = np.array([0.0, 0.0, -0.01])
    bad = m.copy()
    explicit = Stepper(bad, 1e-3, method='symplectic', substeps=1)
    with np.errstate(all='ignore'):
        for _ in range(200):
            explicit.step(0, target)
    assert not np.isfinite(bad.node_pos).all() or np.abs(bad.node_pos).max() > 1.0
    good = m.copy()
    auto = Stepper(good, 1e-3, method='auto')
    static, _ = press_force(m, 0, 0.01)
    for _ in range(200):
        force = auto.step(0, target)
    assert np.isfinite(good.node_pos).all()
    np.testing.assert_allclose(force, static, rtol=1e-3, atol=1e-6 * np.linalg.norm(static))


def test_unknown_integrator_is_rejected_by_name():
    with pytest.raises(ValueError, match="'rk4'"):
        Stepper(patch(1), method='rk4')


@pytest.mark.parametrize('method', ['symplectic', 'implicit'])
def test_sleeping_nodes_change_the_force_by_less_than_a_millionth(method):
    """Leaving out nodes at rest (to 1e-7 L) against stepping every node, during a press."""
    base = dome(3)
    tol = 1e-7 * base.element_size()
    full, sleepy = base.copy(), base.copy()
    # A tight CG so that the solver's own tolerance does not hide or fake the difference.
    ref = Stepper(full, 1e-3, method=method, cg_tol=1e-12, cg_force_tol=1e-12)
    fast = Stepper(sleepy, 1e-3, method=method, active_tol=tol, cg_tol=1e-12,
                   cg_force_tol=1e-12)
    start = base.node_rest[0]
    worst, smallest_set = 0.0, base.n_nodes
    for k in range(1, 300):
        target = start + np.array([0.0, 0.0, -0.004]) * min(1.0, k / 100)
        f_ref, f_fast = ref.step(0, target), fast.step(0, target)
        worst = max(worst, np.linalg.norm(f_fast - f_ref) / np.linalg.norm(f_ref))
        smallest_set = min(smallest_set, fast.n_active)
    assert worst < 1e-6
    assert smallest_set < base.n_nodes  # nodes really were left out
    assert np.abs(sleepy.node_pos - full.node_pos).max() < 10 * tol


@pytest.mark.parametrize('method, rings', [('symplectic', 1), ('implicit', 3)])
def test_a_mesh_at_rest_wakes_only_the_contact_and_its_rings(method, rings):
    m = patch(5)
    stepper = Stepper(m, 1e-3, method=method, active_tol=1e-9)
    assert stepper.substeps == 1
    stepper.step()
    assert stepper.n_active == 0
    stepper.step(0, m.node_rest[0])
    assert stepper.n_active == 1 + 3 * rings * (rings + 1)  # hexagon of `rings` rings
