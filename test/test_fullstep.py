"""The whole-mesh implicit step (core/step/fullstep.py) against the active-set kernel it stands in
for, and the properties of its edge-scattered operator."""
import numba as nb
import numpy as np
import pytest

from hapticsub_ros.core.step import fullstep
from hapticsub_ros.core.step.integrators import Stepper
from hapticsub_ros.core.surface.mesh import icosphere, make_mesh
from hapticsub_ros.core.model import TissueState


def sphere(sub=3):
    v, f = icosphere(sub, 0.05)
    n = len(v)
    return make_mesh(v, f, kh=60.0, km=60.0, mass=0.1 / n, damping=0.5 / n)


def poke(k, start, target):
    return start + (target - start) * 0.5 * (1.0 - np.cos(2 * np.pi * 5e-3 * k))


@pytest.mark.parametrize('n_parts', [1, 2, 3])
def test_the_parts_hold_every_edge_once_where_its_ends_are(n_parts):
    """Slabs of internal indices; an edge with both ends in a part is that part's own, an
    edge across a cut is listed once in each of its two parts; ei, ej are its ends'
    internal indices (times 3)."""
    mesh = sphere(3)
    pt = fullstep.Parts(mesh.node_rest, mesh.edge_nodes, n_parts)
    n = mesh.n_nodes
    assert sorted(pt.perm.tolist()) == list(range(n))
    assert np.array_equal(pt.where[pt.perm], np.arange(n))
    part = np.searchsorted(pt.nodes, pt.where, side='right') - 1   # per mesh node
    seen = np.zeros(mesh.n_edges, dtype=int)
    for t in range(n_parts):
        for s, (first, second) in enumerate(((True, True), (True, False), (False, True))):
            for k in range(pt.seg[t, s], pt.seg[t, s + 1]):
                e = int(pt.eid[k])
                i, j = mesh.edge_nodes[e]
                assert pt.ei[k] == 3 * pt.where[i] and pt.ej[k] == 3 * pt.where[j]
                assert (part[i] == t) == first and (part[j] == t) == second
                seen[e] += 1
    cut = part[mesh.edge_nodes[:, 0]] != part[mesh.edge_nodes[:, 1]]
    assert np.array_equal(seen, np.where(cut, 2, 1))
    assert pt.n_cut == int(cut.sum()) and (n_parts > 1) == (pt.n_cut > 0)
    assert pt.n_cut < 0.1 * (n_parts - 1) * mesh.n_edges + 1   # slabs: few cross a cut


def _assembled(mesh, contact, n_parts):
    """A FullStep of `mesh` in n_parts with its step assembled (dv = 0): its operator
    A = M + h D + h^2 K is in place; returns (FullStep, the contact's internal index)."""
    model = mesh.model()
    state = TissueState(mesh.node_pos, mesh.node_vel, np.zeros_like(mesh.node_pos))
    fs = fullstep.FullStep(model, n_parts)
    kc = int(fs.parts.where[contact])
    fm, flat = fs.flat(model, state)
    fullstep.cg_start(fm, flat, 1e-3, kc, fs.index, fs.terms, fs.work)
    return fs, kc


def _apply(fs, kc, r, beta=0.0, p_old=None):
    """The parts' direction-and-product pass on residual r: (p = r / diag(A) + beta p_old,
    A p, the returned p . A p), in internal order."""
    pt, work = fs.parts, fs.work
    work.res[:] = r
    work.res[3 * kc:3 * kc + 3] = 0.0
    work.p_b[:] = 0.0 if p_old is None else p_old
    energy = sum(fullstep.part_product(t, beta, fs.index, kc, fs.terms, work, work.p_a,
                                       work.p_b)
                 for t in range(len(pt.nodes) - 1))
    return work.p_a.copy(), work.q.copy(), energy


@pytest.mark.parametrize('n_parts', [1, 2])
def test_the_operator_is_symmetric_and_its_stiffness_positive(n_parts):
    """Each edge's block is applied from both its ends, a cut edge from both parts: a slot
    holding the wrong edge's terms would break y . A x = x . A y; with the transverse part
    clamped, h^2 K = A - M - hD is positive semi-definite even where springs are
    compressed; and the p . A p that the product returns is y . A y."""
    rng = np.random.default_rng(3)
    mesh = sphere(2)
    mesh.node_pos += rng.normal(scale=2e-3, size=mesh.node_pos.shape)  # some compressed
    fs, kc = _assembled(mesh, 5, n_parts)
    base = fs.work.base
    x, ax, _ = _apply(fs, kc, rng.normal(size=3 * mesh.n_nodes))
    y, ay, energy_y = _apply(fs, kc, rng.normal(size=3 * mesh.n_nodes))
    assert np.dot(y, ax) == pytest.approx(np.dot(x, ay), rel=1e-12)
    for v, av in ((x, ax), (y, ay)):
        assert np.dot(v, av - base * v) > 0.0
    assert energy_y == pytest.approx(np.dot(y, ay), rel=1e-12)


def test_a_cut_edge_works_out_the_other_parts_direction_as_that_part_does():
    """With beta != 0 a part reads, across a cut, the other part's p from its r and old p
    (the other part writes its new p in the same pass): two parts give the direction and
    the product of one part, to round-off."""
    rng = np.random.default_rng(5)
    mesh = sphere(3)
    mesh.node_pos += rng.normal(scale=1e-3, size=mesh.node_pos.shape)
    r, p_old = rng.normal(size=3 * mesh.n_nodes), rng.normal(size=3 * mesh.n_nodes)
    (p1, q1, e1), (p2, q2, e2) = (_apply(*_assembled(mesh, 0, k), r, 0.7, p_old)
                                  for k in (1, 2))
    assert np.allclose(p2, p1, rtol=0, atol=1e-15 * np.abs(p1).max())
    assert np.allclose(q2, q1, rtol=0, atol=1e-12 * np.abs(q1).max())
    assert e2 == pytest.approx(e1, rel=1e-12)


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


def test_a_middle_part_with_cuts_on_both_sides_follows_the_kernel():
    """Three parts on the threads there are: the middle slab has cut edges on both sides
    (cut-i and cut-j lists from two neighbours). The same iterations and state."""
    base = sphere(3)
    start, target = base.node_rest[0].copy(), base.node_rest[0] * 0.98
    full, kernel = _pair(base)
    full._full = fullstep.FullStep(full.model, 3)
    seg = full._full.parts.seg
    assert seg[1, 1] < seg[1, 2] < seg[1, 3]      # the middle part has both kinds of cut
    peak = worst = 0.0
    for k in range(100):
        fa, fb = full.step(0, poke(k, start, target)), kernel.step(0, poke(k, start, target))
        assert full.last_cg_iterations == kernel.last_cg_iterations
        peak, worst = max(peak, np.linalg.norm(fb)), max(worst, np.linalg.norm(fa - fb))
    assert worst < 1e-9 * peak
    assert np.abs(full.mesh.node_pos - kernel.mesh.node_pos).max() < 1e-12


def test_the_whole_mesh_path_is_taken_only_where_the_stepper_says():
    """`threads` steps on the whole-mesh path on meshes of FULL_MIN_NODES nodes and more,
    with the implicit method and one node held; a smaller mesh, a point held between
    nodes, or the symplectic method step with the kernel (the Stepper's docstring)."""
    from hapticsub_ros.core.step.integrators import FULL_MIN_NODES
    small = sphere(2)
    assert small.n_nodes < FULL_MIN_NODES
    default = Stepper(small.copy(), 1e-3, method='implicit', threads=1)
    default.step(0, small.node_rest[0] * 0.99)
    assert default._full is None
    held_point, one_node = _pair(small, threads=1)[0], _pair(small, threads=1)[0]
    nodes = small.tri_nodes[0]
    held_point.step_point(nodes, np.ones(3), np.array([0.0, 0.0, -1e-3]))
    one_node.step_point(nodes[:1], np.ones(1), np.array([0.0, 0.0, -1e-3]))
    assert held_point._full is None and one_node._full is not None
    sympl = Stepper(small.copy(), 1e-3, method='symplectic', threads=1)
    sympl.full_min_nodes = 0
    sympl.step(0, small.node_rest[0] * 0.99)
    assert sympl._full is None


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
