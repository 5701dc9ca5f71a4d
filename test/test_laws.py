"""Stiffening springs and relaxation (core/laws.py): the laws against their definitions,
the tangent stiffness against a finite difference, the relaxation against the standard
linear solid's analytic response, the state carried across switches, and the calibrated
force of a stiffening tissue preserved under subdivision."""
import dataclasses
import math

import numpy as np
import pytest

from meshes import patch
from hapticsub_ros.core.sim.configurations import ConfigurationCache
from hapticsub_ros.core.step.integrators import Stepper, choose_method, stable_substeps
from hapticsub_ros.core.laws import LINEAR, TissueLaw
from hapticsub_ros.core.statics.lut_calibration import Calibrator, check_forces, default_grid
from hapticsub_ros.core.springs import internal_forces, mesh_energy, potential
from hapticsub_ros.core.statics.statics import HessianPattern, solve_static
from hapticsub_ros.core.surface.subdivision import Topology

STIFF = TissueLaw(home_b=80.0, mesh_b=3.0)


def stiffening(law=STIFF, **kw):
    m = patch(3, **kw)
    m.law = law
    return m


def test_the_laws_are_their_definitions_and_linear_at_small_stretch():
    m = stiffening(TissueLaw(home_b=50.0))
    u = np.array([0.0, 0.0, -0.01])
    m.node_pos[0] += u
    f = internal_forces(m, damping=False)
    lin = patch(3)
    lin.node_pos[0] += u
    f_lin = internal_forces(lin, damping=False)
    # Home spring: k (e^(b s) - 1) / b along -u (its mesh springs as the linear ones'
    # are not: the mesh law is linear here).
    home = 60.0 * math.expm1(50.0 * 0.01) / 50.0
    np.testing.assert_allclose(f[0] - f_lin[0], [0, 0, home - 60.0 * 0.01], rtol=1e-12)
    # Mesh spring of strain e: Km r expm1(b |e|) / b.
    m = stiffening(TissueLaw(mesh_b=4.0))
    i, j = m.edge_nodes[0]
    r = m.edge_rest_length[0]
    d = (m.node_rest[j] - m.node_rest[i]) / r
    m.node_pos[j] = m.node_rest[j] + 0.2 * r * d      # strain 0.2 of this edge alone
    pull = internal_forces(m, damping=False)
    lin = patch(3)
    lin.node_pos[j] = m.node_pos[j]
    extra = (pull - internal_forces(lin, damping=False))[i] @ d
    assert extra == pytest.approx(60.0 * r * (math.expm1(0.8) / 4.0 - 0.2), rel=1e-10)
    # Tiny b: the linear spring to first order in b.
    tiny = stiffening(TissueLaw(home_b=1e-9, mesh_b=1e-9))
    rng = np.random.default_rng(1)
    tiny.node_pos += 1e-3 * rng.standard_normal(tiny.node_pos.shape)
    lin = patch(3)
    lin.node_pos[:] = tiny.node_pos
    np.testing.assert_allclose(internal_forces(tiny, damping=False),
                               internal_forces(lin, damping=False), rtol=1e-7, atol=1e-12)


def test_forces_are_minus_the_energy_gradient():
    m = stiffening()
    rng = np.random.default_rng(2)
    m.node_pos += 4e-3 * rng.standard_normal(m.node_pos.shape)
    f = internal_forces(m, damping=False)
    eps = 1e-7
    for i, d in [(0, 2), (5, 0), (17, 1), (30, 2)]:
        p = m.node_pos.copy()
        p[i, d] += eps
        up = potential(m, p)
        p[i, d] -= 2 * eps
        down = potential(m, p)
        assert -(up - down) / (2 * eps) == pytest.approx(f[i, d], rel=1e-6, abs=1e-9)


def test_the_tangent_stiffness_is_the_force_jacobian():
    """The statics' Hessian (edge blocks and the home springs' blocks of the laws) against
    a central difference of the forces, on a stretched and sheared stiffening patch."""
    m = stiffening()
    rng = np.random.default_rng(3)
    m.node_pos += 5e-3 * rng.standard_normal(m.node_pos.shape)
    dof = np.ones(3 * m.n_nodes, dtype=bool)
    hess = HessianPattern(m, dof).matrix(m, m.node_pos).toarray()
    x = rng.standard_normal(3 * m.n_nodes)
    eps = 1e-7
    up = internal_forces(m, m.node_pos + eps * x.reshape(-1, 3), damping=False)
    down = internal_forces(m, m.node_pos - eps * x.reshape(-1, 3), damping=False)
    fd = -(up - down).ravel() / (2 * eps)
    np.testing.assert_allclose(hess @ x, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())
    # The implicit step's products (work.home, edge terms) are this matrix: one free step
    # is the dense linearised backward Euler, (M + h D + h^2 K) dv = h (f - h K v), K with
    # the compressed springs' transverse parts clamped at 0 as the step does.
    run = stiffening(damping=0.5)
    run.node_pos[:] = m.node_pos
    run.node_vel[:] = 0.05 * rng.standard_normal(m.node_pos.shape)
    v0, h = run.node_vel.ravel().copy(), 1e-3
    f0 = internal_forces(run, damping=True).ravel()
    k0 = HessianPattern(run, dof).matrix(run, run.node_pos, clamp=True).toarray()
    a = np.diag(np.repeat(run.node_mass + h * run.node_damping, 3)) + h * h * k0
    dv = np.linalg.solve(a, h * (f0 - h * k0 @ v0))
    Stepper(run, method='implicit', cg_tol=1e-13, cg_force_tol=1e-13).step()
    np.testing.assert_allclose(run.node_vel.ravel(), v0 + dv, rtol=1e-8,
                               atol=1e-10 * np.abs(dv).max())
    # ... and held, it converges to the static equilibrium.
    target = m.node_rest[0] + [0.0, 0.0, -0.012]
    static = solve_static(m, [0], target[None, :]).pos
    run = stiffening(damping=0.5)
    st = Stepper(run, method='implicit', cg_tol=1e-12, cg_force_tol=1e-12)
    for _ in range(3000):
        st.step(0, target)
    np.testing.assert_allclose(run.node_pos, static, atol=1e-8)


def test_the_stability_bound_takes_the_tangent_at_the_reach():
    soft = patch(3, kh=60.0, km=60.0, mass=1e-3)
    assert choose_method(soft, 1e-3) == ('symplectic', 1)
    m = patch(3, kh=60.0, km=60.0, mass=1e-3)
    m.law = TissueLaw(home_b=200.0, mesh_b=10.0)
    # At x = L (30 mm) its constants are e^6 and e^10 times stiffer: more sub-steps or the
    # implicit step.
    assert stable_substeps(m, 1e-3, reach=0.0) == stable_substeps(soft, 1e-3)
    assert stable_substeps(m, 1e-3) > 10 * stable_substeps(soft, 1e-3)
    assert choose_method(m, 1e-3)[0] == 'implicit'




@pytest.mark.parametrize('depth', [0.02, 0.03])
def test_a_stiffening_symplectic_step_takes_the_sub_steps_its_state_needs(depth):
    """A node of a stiffening patch plucked (released from a depth, no damping): its
    derived sub-steps, chosen at rest (`stability_reach` 0), grow
    with what the state needs (`adapted_substeps`): finite, the energy bounded. With those
    sub-steps held fixed the same pluck blows up."""
    def plucked():
        m = patch(3, kh=60.0, km=60.0, mass=1e-3, damping=0.0)
        m.law = TissueLaw(home_b=200.0, mesh_b=4.0)
        m.node_pos[0, 2] -= depth
        return m
    m = plucked()
    st = Stepper(m, method='symplectic', reach=0.0)
    start = sum(mesh_energy(m))
    peak = 0.0
    for _ in range(300):
        st.step()
        peak = max(peak, sum(mesh_energy(m)))
    assert np.isfinite(m.node_pos).all() and peak < 10 * start
    fixed = plucked()
    with np.errstate(all='ignore'):
        run = Stepper(fixed, method='symplectic', substeps=st.substeps)
        for _ in range(300):
            run.step()
    assert not np.isfinite(fixed.node_pos).all()


@pytest.mark.parametrize('method', ['symplectic', 'implicit'])
def test_relaxation_is_the_standard_linear_solid_of_one_node(method):
    """Km = 0: every node on its own home spring. Held at depth d from t = 0, the reaction is
    Kh d (1 - p (1 - e^(-t / tau))), the standard linear solid's relaxation, to round-off,
    one step late (each step advances the arms with the elastic force at its start, and the
    first step starts at rest)."""
    law = TissueLaw(relax_part=0.4, relax_tau=0.25)
    m = patch(2, km=0.0)
    m.law = law
    st = Stepper(m, method=method)
    d = 0.01
    target = m.node_rest[0] + [0.0, 0.0, -d]
    h, t, got, want = 1e-3, 0.0, [], []
    for _ in range(1500):
        f = st.step(0, target)
        t += h
        got.append(np.linalg.norm(f))
        want.append(60.0 * d * (1.0 - 0.4 * (1.0 - math.exp(-(t - h) / 0.25))))
    np.testing.assert_allclose(got, want, rtol=1e-9)
    assert got[-1] == pytest.approx(0.6 * 60.0 * d, rel=3e-3)


def test_a_held_press_relaxes_by_the_one_node_law_on_the_whole_mesh():
    """With mesh springs: the contact's force follows F_e(d) (1 - p (1 - e^(-t/tau))) (the
    free nodes stay at the elastic equilibrium), to the dynamics' transient."""
    law = TissueLaw(home_b=40.0, relax_part=0.35, relax_tau=0.2)
    m = stiffening(law, damping=0.3)
    target = m.node_rest[0] + [0.0, 0.0, -0.01]
    fe = np.linalg.norm(internal_forces(m, solve_static(m, [0], target[None, :]).pos,
                                        damping=False)[0])
    st = Stepper(m, method='implicit')
    for k in range(1, 801):
        f = np.linalg.norm(st.step(0, target))
        if k in (100, 400, 800):
            assert f == pytest.approx(fe * (1 - 0.35 * (1 - math.exp(-k * 1e-3 / 0.2))),
                                      rel=2e-3)


def test_relaxation_dissipates_energy():
    """A plucked relaxing patch, free: its elastic plus kinetic energy falls with no
    damping (the Maxwell arms dissipate)."""
    m = stiffening(TissueLaw(relax_part=0.5, relax_tau=0.02), damping=0.0)
    m.node_pos[0] += [0.0, 0.0, -0.01]
    st = Stepper(m, method='symplectic')
    from hapticsub_ros.core.springs import state_energy
    start = sum(state_energy(st.model, st.state))
    for _ in range(500):
        st.step()
    assert sum(state_energy(st.model, st.state)) < 0.5 * start


def test_the_maxwell_arms_are_carried_across_a_switch():
    coarse = stiffening(TissueLaw(relax_part=0.3, relax_tau=1.0))
    topo = Topology(coarse.node_rest, coarse.tri_nodes)
    cache = ConfigurationCache(coarse, topo, 2, h=1e-3, method='implicit',
                               scale_bound=(1.0, 1.0), active_tol=None)
    old = cache.current
    rng = np.random.default_rng(4)
    old.state.node_relax[:] = rng.standard_normal(old.state.node_relax.shape)
    new = cache.switch(0)
    assert new is not old and new.state.node_relax.shape == (new.mesh.n_nodes, 3)
    common, i_old, i_new = np.intersect1d(old.refinement.keys, new.refinement.keys,
                                          return_indices=True)
    np.testing.assert_array_equal(new.state.node_relax[i_new], old.state.node_relax[i_old])
    # a new node's arm is the Loop prolongation of the coarse ones
    fresh = np.setdiff1d(np.arange(new.mesh.n_nodes), i_new)
    np.testing.assert_allclose(new.state.node_relax[fresh],
                               (new.refinement.prolong @ old.state.node_relax)[fresh])
    back = cache.switch(-1)
    np.testing.assert_array_equal(back.state.node_relax, old.state.node_relax)


def test_a_stiffness_past_any_table_caps_the_sub_steps_and_a_relaxing_state_is_checked():
    from hapticsub_ros.core.errors import InputError
    from hapticsub_ros.core.model import TissueState
    from hapticsub_ros.core.step.symplectic import MAX_SUBSTEPS, adapted_substeps
    m = patch(2)
    m.law = TissueLaw(home_b=1e4, mesh_b=100.0)      # the keys' upper bounds
    m.node_pos[0, 2] -= 0.01                          # e^100: no sub-step count holds it
    st = Stepper(m, method='symplectic', reach=0.0)
    assert adapted_substeps(st.model, st.state, st.settings, st.active) == MAX_SUBSTEPS
    relaxing = patch(2)
    relaxing.law = TissueLaw(relax_part=0.5)
    model = relaxing.model()
    with pytest.raises(InputError, match='Maxwell arms'):
        Stepper.on(model, TissueState(relaxing.node_pos, relaxing.node_vel,
                                      np.zeros_like(relaxing.node_pos)))


def test_a_table_calibrated_for_other_stiffening_is_stale():
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    from hapticsub_ros.core.files.lut import LookupTable, StaleTable
    scene, tissue = load_scene('flat_patch'), load_tissue('liver_relaxing')
    coarse = scene.build_mesh(tissue)
    lut = LookupTable.for_scene(tissue, 'flat_patch')
    assert lut.check_inputs(coarse, tissue, scene)
    changed = dataclasses.replace(tissue, law=dataclasses.replace(tissue.law, home_b=250.0))
    with pytest.raises(StaleTable, match='home_stiffening'):
        lut.check_inputs(coarse, changed, scene)
    # relaxation is not an input of the elastic table
    relaxed = dataclasses.replace(tissue, law=dataclasses.replace(tissue.law, relax_tau=9.0))
    assert lut.check_inputs(coarse, relaxed, scene)
    # nor does a linear table start to need the keys
    linear = load_tissue('paper_default')
    assert LookupTable.for_scene(linear, 'flat_patch').check_inputs(
        scene.build_mesh(linear), linear, scene)


def test_an_elastic_linear_tissue_has_no_arms_and_the_linear_model():
    m = patch(2)
    assert m.law == LINEAR and m.law.linear and not m.law.relaxes
    st = Stepper(m)
    assert st.state.node_relax.shape == (0, 3)
    model = m.model()
    assert (model.home_b, model.mesh_b, model.relax_part) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize('rings', [1, 2, 3])
def test_the_calibrated_stiffening_force_is_preserved_at_every_depth(rings):
    """The table calibration of a stiffening tissue (b_h = 80 1/m, b_m = 3: the force's
    slope grows sevenfold by x = L) holds the coarse force within 0.5% at every grid depth,
    each checked on a fresh solve (b scaled by nothing: `laws.py` says why)."""
    coarse = stiffening()
    cal = Calibrator(coarse, 0)
    grid = default_grid(12)
    res = cal.run(grid, rings=(rings,))
    kh, km = res.fixed_ratio[(rings, 1.0)]
    fc = cal.coarse_force(grid)
    got = check_forces(cal, rings, list(zip(grid, kh, km)))
    assert max(abs(g / f - 1) for g, f in zip(got, fc)) < 0.005
    assert fc[-1] / fc[len(fc) // 2] > 2.5      # it does stiffen


def test_tissue_keys_are_optional_and_checked(tmp_path):
    from hapticsub_ros.core.files.config import ConfigError, load_tissue
    base = ('/**:\n  ros__parameters:\n    tissue:\n      name: t\n      home_stiffness: 60.0\n'
            '      mesh_stiffness: 60.0\n      node_mass: 0.001\n      damping: 0.2\n')
    path = tmp_path / 't.yaml'
    path.write_text(base)
    assert load_tissue(str(path)).law == LINEAR
    path.write_text(base + '      home_stiffening: 40.0\n      relaxed_home_stiffness: 30.0\n'
                    '      relaxation_time_s: 2.0\n')
    law = load_tissue(str(path)).law
    assert law == TissueLaw(home_b=40.0, relax_part=0.5, relax_tau=2.0)
    # Kh_inf as the file gives it, to the bit (1 - p does not give 20 of 60 back exactly)
    path.write_text(base + '      relaxed_home_stiffness: 20.0\n      relaxation_time_s: 2.0\n')
    assert load_tissue(str(path)).relaxed_stiffness() == 20.0
    for extra, key in [('      relaxed_home_stiffness: 30.0\n', 'tissue.relaxation_time_s'),
                       ('      relaxed_home_stiffness: 90.0\n', 'tissue.relaxed_home_stiffness'),
                       ('      home_stiffening: -1.0\n', 'tissue.home_stiffening'),
                       ('      mesh_stiffening: .nan\n', 'tissue.mesh_stiffening')]:
        path.write_text(base + extra)
        with pytest.raises(ConfigError, match=key.replace('.', r'\.')) as err:
            load_tissue(str(path))
        assert str(path) in str(err.value)


def test_a_fitted_tissue_file_round_trips_its_law(tmp_path):
    from hapticsub_ros.core.files.config import Tissue, load_tissue
    from hapticsub_ros.core.files.tissue_files import write_tissue
    law = TissueLaw(home_b=12.5, mesh_b=0.5, relax_part=0.25, relax_tau=3.0)
    t = Tissue(name='x', home_stiffness=80.0, mesh_stiffness=40.0, node_mass=1e-3,
               damping=0.2, law=law)
    back = load_tissue(write_tissue(str(tmp_path / 'x.yaml'), t, {}))
    assert dataclasses.astuple(back.law) == pytest.approx(dataclasses.astuple(law))
