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


def test_the_gathered_operator_is_symmetric_and_positive_definite():
    """Each edge's block is applied from both its ends: a slot holding the wrong direction or
    the wrong edge's terms would break y . A x = x . A y."""
    rng = np.random.default_rng(3)
    mesh = sphere(2)
    mesh.node_pos += rng.normal(scale=2e-3, size=mesh.node_pos.shape)  # some compressed
    ax, ay, x, y = _gathered_operator(mesh, 5, rng)
    assert np.dot(y.ravel(), ax.ravel()) == pytest.approx(np.dot(x.ravel(), ay.ravel()),
                                                          rel=1e-12)
    assert np.dot(x.ravel(), ax.ravel()) > 0.0


@pytest.mark.parametrize('threads', [1, 2])
def test_the_whole_mesh_step_follows_the_active_set_kernel(threads):
    """A poke of 200 steps, one stepper on each path: the same CG iterations every step, the
    same positions and reaction to round-off."""
    if threads > nb.config.NUMBA_NUM_THREADS:
        pytest.skip('one numba thread here')
    base = sphere(3)
    start, target = base.node_rest[0].copy(), base.node_rest[0] * 0.98
    full = Stepper(base.copy(), 1e-3, method='implicit')
    full.full_min_nodes = full.full_min_threads = 0   # the whole-mesh path, always
    kernel = Stepper(base.copy(), 1e-3, method='implicit')
    kernel.full_min_nodes = base.n_nodes + 1   # the active-set kernel on every node
    saved = nb.get_num_threads()
    nb.set_num_threads(threads)
    try:
        peak, worst, its = 0.0, 0.0, []
        for k in range(200):
            fa = full.step(0, poke(k, start, target))
            fb = kernel.step(0, poke(k, start, target))
            its.append((full.last_cg_iterations, kernel.last_cg_iterations))
            peak = max(peak, np.linalg.norm(fb))
            worst = max(worst, np.linalg.norm(fa - fb))
    finally:
        nb.set_num_threads(saved)
    assert full._full is not None and kernel._full is None
    a, b = np.array(its).T
    assert np.mean(a == b) > 0.97 and np.abs(a - b).max() <= 1
    assert sum(b) > 200                      # the solves had work to do
    assert worst < 1e-9 * peak
    assert np.abs(full.mesh.node_pos - kernel.mesh.node_pos).max() < 1e-12


def test_the_whole_mesh_path_hands_over_to_the_active_set_and_back():
    """Sleeping on: the full path while everything moves, the active-set kernel once nodes
    rest, and both share one warm start; the state matches a stepper that never sleeps."""
    base = sphere(3)
    start, target = base.node_rest[0].copy(), base.node_rest[0] * 0.98
    sleepy = Stepper(base.copy(), 1e-3, method='implicit', active_tol=0.0)
    sleepy.full_min_nodes = sleepy.full_min_threads = 0
    awake = Stepper(base.copy(), 1e-3, method='implicit')
    sizes = []
    for k in range(150):
        goal = poke(k, start, target) if k < 100 else start
        fa = sleepy.step(0, goal)
        fb = awake.step(0, goal)
        sizes.append(sleepy.n_active)
        assert np.linalg.norm(fa - fb) < 1e-6 * max(1e-3, np.linalg.norm(fb))
    assert sleepy._full is not None
    assert max(sizes) == base.n_nodes
