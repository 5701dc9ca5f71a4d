"""The whole-mesh implicit step (core/fullstep.py) against the active-set kernel it stands in
for, and the properties of its gathered operator."""
import numba as nb
import numpy as np
import pytest

from hapticsub_ros.core import fullstep
from hapticsub_ros.core.integrators import Stepper
from hapticsub_ros.core.mesh import icosphere, make_mesh


def sphere(sub=3):
    v, f = icosphere(sub, 0.05)
    n = len(v)
    return make_mesh(v, f, kh=60.0, km=60.0, mass=0.1 / n, damping=0.5 / n)


def poke(k, start, target):
    return start + (target - start) * 0.5 * (1.0 - np.cos(2 * np.pi * 5e-3 * k))


def test_half_edges_list_every_edge_from_both_its_ends():
    mesh = sphere(2)
    half = fullstep.HalfEdges(mesh.n_nodes, mesh.edge_nodes)
    assert half.n_slots == 2 * mesh.n_edges
    owner = np.repeat(np.arange(mesh.n_nodes), np.diff(half.ptr))
    got = sorted(zip(owner.tolist(), half.nbr.tolist(), half.edge.tolist()))
    want = sorted([(int(i), int(j), e) for e, (i, j) in enumerate(mesh.edge_nodes)] +
                  [(int(j), int(i), e) for e, (i, j) in enumerate(mesh.edge_nodes)])
    assert got == want


def _gathered_operator(mesh, contact, rng):
    """A = M + h D + h^2 K as the product pass applies it, on random vectors: returns
    (A x, A y, x, y) with the contact rows of x and y zeroed."""
    fs = fullstep.FullStep(mesh)
    h, n = 1e-3, mesh.n_nodes
    hf = fs.half
    fullstep._assemble(mesh.node_pos, mesh.node_vel, mesh.node_rest, mesh.node_mass,
                       mesh.node_kh, mesh.node_damping, mesh.edge_rest_length, mesh.edge_km,
                       h, np.zeros((n, 3)), contact, hf.ptr, hf.nbr, hf.edge, fs.he_a,
                       fs.he_g, fs.he_d, fs.res, fs.z, fs.p, fs.diag)
    out = []
    vecs = [rng.normal(size=(n, 3)) for _ in range(2)]
    for x in vecs:
        x[contact] = 0.0
        q = np.zeros_like(x)
        fullstep._product(x, mesh.node_mass, mesh.node_kh, mesh.node_damping, h, contact,
                          hf.ptr, hf.nbr, fs.he_a, fs.he_g, fs.he_d, q)
        out.append(q)
    return out[0], out[1], vecs[0], vecs[1]


def test_the_gathered_operator_is_symmetric_and_its_stiffness_positive():
    """Each edge's block is applied from both its ends: a slot holding the wrong edge's terms
    would break y . A x = x . A y; and with the transverse part clamped, h^2 K = A - M - hD
    is positive semi-definite even where springs are compressed."""
    rng = np.random.default_rng(3)
    mesh = sphere(2)
    mesh.node_pos += rng.normal(scale=2e-3, size=mesh.node_pos.shape)  # some compressed
    ax, ay, x, y = _gathered_operator(mesh, 5, rng)
    assert np.dot(y.ravel(), ax.ravel()) == pytest.approx(np.dot(x.ravel(), ay.ravel()),
                                                          rel=1e-12)
    m_hd = (mesh.node_mass + 1e-3 * mesh.node_damping)[:, None]
    for v, av in ((x, ax), (y, ay)):
        stiffness = np.dot(v.ravel(), (av - m_hd * v).ravel())
        assert stiffness > 0.0


def _pair(base, threads=2, **kw):
    """(whole-mesh stepper, active-set-kernel stepper) on copies of `base`."""
    threads = min(threads, nb.config.NUMBA_NUM_THREADS)
    full = Stepper(base.copy(), 1e-3, method='implicit', threads=threads, **kw)
    full.full_min_nodes = 0                    # the whole-mesh path at any size
    return full, Stepper(base.copy(), 1e-3, method='implicit', **kw)


@pytest.mark.parametrize('threads', [1, 2])
def test_the_whole_mesh_step_follows_the_active_set_kernel(threads):
    """A poke of 200 steps, one stepper on each path: the same CG iterations every step, the
    same positions and reaction to round-off."""
    if threads > nb.config.NUMBA_NUM_THREADS:
        pytest.skip('one numba thread here')
    base = sphere(3)
    start, target = base.node_rest[0].copy(), base.node_rest[0] * 0.98
    full, kernel = _pair(base, threads)
    saved = nb.get_num_threads()
    try:
        peak, worst, its = 0.0, 0.0, []
        for k in range(200):
            fa = full.step(0, poke(k, start, target))
            fb = kernel.step(0, poke(k, start, target))
            its.append((full.last_cg_iterations, kernel.last_cg_iterations))
            peak = max(peak, np.linalg.norm(fb))
            worst = max(worst, np.linalg.norm(fa - fb))
    finally:
        assert nb.get_num_threads() == saved   # the stepper restored the caller's setting
    assert full._full is not None and kernel._full is None
    a, b = np.array(its).T
    assert np.array_equal(a, b)
    assert sum(b) > 200                      # the solves had work to do
    assert worst < 1e-9 * peak
    assert np.abs(full.mesh.node_pos - kernel.mesh.node_pos).max() < 1e-12


def test_the_whole_mesh_path_hands_over_to_the_active_set_and_back():
    """Sleeping on (active_tol 1e-11 m): the whole-mesh path while every node moves, the
    active-set kernel once some rest, both on one warm start. The state follows a stepper
    as sleepy that only ever uses the kernel."""
    base = sphere(3)
    start, target = base.node_rest[0].copy(), base.node_rest[0] * 0.9
    full, kernel = _pair(base, active_tol=1e-11)
    whole = []
    for k in range(300):
        goal = poke(k, start, target) if k < 100 else start
        full.step(0, goal)
        kernel.step(0, goal)
        whole.append(full.n_active == base.n_nodes)
        assert np.abs(full.mesh.node_pos - kernel.mesh.node_pos).max() < 1e-12
    assert True in whole, 'the whole-mesh path was never taken'
    first = whole.index(True)
    assert not all(whole[first:]), 'never handed back to the active-set kernel'
    assert full._full is not None and kernel._full is None


def test_free_motion_and_a_zero_length_spring_match_the_kernel():
    """No contact (-1) after a poke, and a spring squeezed to zero length (its terms zero
    on both paths): the same iterations and state."""
    base = sphere(2)
    i, j = base.edge_nodes[7]
    base.node_pos[j] = base.node_pos[i]        # edge 7 at zero length, the rest kept
    full, kernel = _pair(base)
    start, target = base.node_rest[0].copy(), base.node_rest[0] * 0.98
    for k in range(120):
        contact, goal = (0, poke(k, start, target)) if k < 60 else (-1, None)
        fa, fb = full.step(contact, goal), kernel.step(contact, goal)
        assert full.last_cg_iterations == kernel.last_cg_iterations
        assert np.abs(fa - fb).max() < 1e-12
        assert np.abs(full.mesh.node_pos - kernel.mesh.node_pos).max() < 1e-13
    assert np.isfinite(full.mesh.node_pos).all()


def test_threads_outside_what_numba_has_are_refused():
    from hapticsub_ros.core.errors import InputError
    with pytest.raises(InputError, match='threads must be'):
        Stepper(sphere(1), 1e-3, method='implicit', threads=nb.config.NUMBA_NUM_THREADS + 1)
