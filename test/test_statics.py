"""Static equilibrium: analytic limits, dynamic relaxation, symmetry."""
import numpy as np
import pytest

from hapticsub_ros.core.statics.statics import dynamic_relaxation, node_force, press_force, \
    solve_static

from meshes import KH, KM, L, dome, patch, ring_refinement


def test_pinned_neighbours_give_the_closed_form_force():
    """All nodes but C held at rest, C pushed to depth x along -z.

    Each of the six springs C-j then has length l = sqrt(L^2 + x^2) and pulls C toward j with
    Km (l - L); its z component is Km (l - L) x / l. With the home spring Kh x:
        F_z = Kh x + 6 Km (1 - L / l) x,   F_x = F_y = 0.
    """
    m = patch(2)
    x = 0.4 * L
    pos = m.node_rest.copy()
    pos[0, 2] = -x
    force = node_force(m, pos, 0)
    length = np.hypot(L, x)
    assert force[2] == pytest.approx(KH * x + 6 * KM * (1 - L / length) * x, rel=1e-12)
    assert abs(force[0]) < 1e-12 and abs(force[1]) < 1e-12


def test_small_displacement_force_on_flat_patch_is_the_home_spring():
    """Small-displacement limit on the unstressed flat patch.

    The mesh springs lie in the plane; an out-of-plane displacement w changes a spring's length
    only at second order, l - r = (w_j - w_i)^2 / (2 r) + O(w^4), so the mesh springs' energy
    is O(x^4) and contributes nothing to the linear stiffness. The rest-state Hessian for
    out-of-plane motion is diag(Kh): the neighbours do not move at first order and
        F(x) = Kh x + c x^3 + O(x^5).
    The cubic coefficient lies in (0, 3 Km / L^2]: 3 Km / L^2 is the pinned-neighbour value
    (6 springs, each Km x^3 / (2 L^2)), and freeing the other nodes can only lower the
    energy at each depth.
    """
    m = patch(4)
    coefficients = []
    for x in (1e-4 * L, 1e-3 * L, 1e-2 * L):
        f, _ = press_force(m, 0, x)
        assert f[2] / (KH * x) == pytest.approx(1.0, abs=4 * KM * (x / L) ** 2 / KH)
        coefficients.append((f[2] - KH * x) / x ** 3)
    c = coefficients[-1]
    assert 0.0 < c <= 3 * KM / L ** 2 * (1 + 1e-6)


def test_static_solver_agrees_with_dynamic_relaxation():
    m = dome(2, damping=0.3)
    target = m.node_rest[0] + [0.0, 0.0, -0.015]
    result = solve_static(m, [0], target[None, :])
    relaxed = dynamic_relaxation(m, 0, target, vel_tol=1e-11)
    np.testing.assert_allclose(relaxed, result.pos, atol=1e-9)
    expected = node_force(m, result.pos, 0)
    np.testing.assert_allclose(node_force(m, relaxed, 0), expected, rtol=1e-6,
                               atol=1e-9 * np.linalg.norm(expected))


def test_static_solution_has_balanced_free_nodes():
    m = patch(3)
    f, result = press_force(m, 0, 0.8 * L)
    assert result.residual < 1e-9
    assert result.iterations < 30
    assert f[2] > KH * 0.8 * L  # mesh springs add stiffness at large depth


def _rotation_permutation(rest, angle):
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    rotated = rest @ rot.T
    d = np.linalg.norm(rotated[:, None, :] - rest[None, :, :], axis=2)
    perm = d.argmin(axis=1)
    assert np.allclose(d.min(axis=1), 0.0, atol=1e-12)
    return rot, perm


def test_flat_patch_response_is_symmetric_under_sixty_degree_rotation():
    m = patch(4)
    _f, result = press_force(m, 0, 0.5 * L)
    u = result.pos - m.node_rest
    rot, perm = _rotation_permutation(m.node_rest, np.pi / 3)
    # Node i maps to node perm[i]; its displacement must be the rotated displacement of i.
    np.testing.assert_allclose(u[perm], u @ rot.T, atol=1e-12)
    assert np.abs(u[1:]).max() > 1e-4  # the neighbours really move


def test_subdivided_flat_patch_response_is_symmetric_under_sixty_degree_rotation():
    coarse = patch(4)
    _topo, ref = ring_refinement(coarse, 2)
    ref.scale_area(0.8, 0.8)
    fine = ref.mesh
    _f, result = press_force(fine, 0, 0.5 * L)
    u = result.pos - fine.node_rest
    rot, perm = _rotation_permutation(fine.node_rest, np.pi / 3)
    np.testing.assert_allclose(u[perm], u @ rot.T, atol=1e-12)
    assert np.abs(u[ref.area_nodes[1:]]).max() > 1e-4


def test_a_tolerance_below_the_round_off_floor_ends_at_the_floor_not_in_an_exception():
    """The round-off floor moves with the CPU, so a stopping rule at the floor converges
    on one machine and fails on the next. Asked for an imbalance no float64 sum can reach
    (1e-30 N), the solve stops at the floor, reports it, succeeds."""
    from hapticsub_ros.core.statics.statics import FLOOR_FACTOR, residual_floor
    m = patch(4)
    target = m.node_rest[0] + [0.0, 0.0, -0.5 * L]
    result = solve_static(m, [0], target[None, :], force_tol=1e-30)
    assert result.floor == pytest.approx(residual_floor(m, result.pos))
    assert result.residual <= FLOOR_FACTOR * result.floor
    assert result.tolerance == pytest.approx(FLOOR_FACTOR * result.floor)
    exact = solve_static(m, [0], target[None, :])
    expected = node_force(m, exact.pos, 0)
    np.testing.assert_allclose(node_force(m, result.pos, 0), expected, rtol=1e-9,
                               atol=1e-9 * np.linalg.norm(expected))
