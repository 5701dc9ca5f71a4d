"""The implicit step on the whole mesh at once, split over threads.

The same linearised backward-Euler step and the same Jacobi-preconditioned CG as
`implicit.implicit_step` (Baraff-Witkin; read its docstring for the system), organised for
a mesh where every node moves:

- **Edges scatter, within a part.** The nodes are split into as many parts as there are
  threads, in slabs along the mesh's longest extent, so that few edges cross a cut. A thread
  runs its part's own edges (writing both ends) and the cut edges it shares with another
  part (writing only its own end; the other part works the same edge out again), so no two
  threads write one node and no pass needs atomics or colouring. Each edge is worked out
  once per part that holds one of its ends, not once per end as a gather would (measured at
  10242 nodes, one thread: 87 us an edge-scatter product against 127-184 us for gathers).
- **Flat vectors.** Every node pass runs over the 3N components of flat views, so that it
  vectorises (numba's wrap-around of signed loop bounds stops that: the passes take slices).
  The kernels take them as named structures: `FlatModel`, `FlatState`, `PartIndex`,
  `EdgeTerms` and `FullWork`.
  Edge indices are unsigned and premultiplied by 3, for the same reason.
- **Terms stored in part order.** The assembly stores each edge's stiffness terms (times h^2)
  where the part's product reads them front to back.
- **p . A p without a node pass**: the edges' share is sum_e w_e . K_e w_e (w_e the edge's
  difference of p), the nodes' share comes with the pass that makes p.
- **Few parallel regions** (each costs 2-6 us, numba's OpenMP): one for the whole assembly
  (a part reads its cut edges' far ends from the mesh's own arrays, not from the other
  part's copies), two per CG iteration (the direction with the product; the update), one
  for the advance into the mesh: 2 + 2 x iterations a step. In
  the product a part works the far end's new direction out itself, from what that part
  does not write meanwhile (its residual and its previous direction: p is kept in two
  buffers taken in turn).

Results agree with `implicit.implicit_step` to round-off (the sums run in another order):
the same iterations, the same stopping rule (`test_fullstep.py`). One node held at most.
"""
import numba as nb
import numpy as np

from hapticsub_ros.core.step.slabs import Direction, EdgeRun, EdgeTerms, FlatModel, FlatState, \
    FullWork, NodeSums, PartIndex, Parts
from hapticsub_ros.core.springs import FAST, spring_terms

PAR = dict(FAST, parallel=True)


@nb.njit(**FAST)
def _gather_nodes(lo, hi, ix, fm, fs, h, work):
    """Internal nodes lo..hi: x, v and dv in internal order; b = h f_home,damping -
    h^2 Kh v into q, r = b - diag dv without the springs' part, base = m + h D + h^2 Kh (the
    spring-free diagonal of A)."""
    h2 = h * h
    for k in range(lo, hi):
        i = ix.perm[k]
        hk = h2 * fm.kh[i]
        dg = fm.mass[i] + h * fm.damping[i] + hk
        for c in range(3):
            mi, ki = 3 * i + c, 3 * k + c
            x, v, d = fs.pos[mi], fs.vel[mi], fs.dv[mi]
            work.posi[ki], work.veli[ki], work.dvi[ki] = x, v, d
            b = h * (-fm.kh[i] * (x - fm.rest[mi]) - fm.damping[i] * v) - hk * v
            work.q[ki] = b
            work.res[ki] = b - dg * d
            work.base[ki] = dg


@nb.njit(**FAST)
def _assemble_edges(run, write_i, write_j, src, fm, h, terms, out):
    """The run's edges' terms (`springs.spring_terms`, the transverse part clamped at 0,
    a and g times h^2, d = x_j - x_i; x, v, dv read from `src` at ri, rj) into `terms`;
    their part of b = h (f - h K v), of r = b - A dv and of diag(A), added into `out` at
    wi, wj (the ends written)."""
    h2 = h * h
    pos, vel, dv = src.pos, src.vel, src.dv
    for k in range(run.eid.shape[0]):
        e, i, j = run.eid[k], run.ri[k], run.rj[k]
        dx = pos[j] - pos[i]
        dy = pos[j + 1] - pos[i + 1]
        dz = pos[j + 2] - pos[i + 2]
        l2 = dx * dx + dy * dy + dz * dz
        live = 1.0 if l2 > 0.0 else 0.0
        c, g = spring_terms(l2 + (1.0 - live), fm.rest_len[e], fm.km[e])
        c *= live
        a = h2 * max(c, 0.0)
        g *= live * h2
        terms.a[k], terms.g[k], terms.x[k], terms.y[k], terms.z[k] = a, g, dx, dy, dz
        hc = h * c
        bx, by, bz = _block(a, g, dx, dy, dz, vel[i] - vel[j], vel[i + 1] - vel[j + 1],
                            vel[i + 2] - vel[j + 2])
        bx, by, bz = hc * dx - bx, hc * dy - by, hc * dz - bz
        rx, ry, rz = _block(a, g, dx, dy, dz, dv[i] - dv[j], dv[i + 1] - dv[j + 1],
                            dv[i + 2] - dv[j + 2])
        rx, ry, rz = bx - rx, by - ry, bz - rz
        tx, ty, tz = a + g * dx * dx, a + g * dy * dy, a + g * dz * dz
        i, j = run.wi[k], run.wj[k]
        if write_i:
            _add3(out.bvec, i, bx, by, bz)
            _add3(out.res, i, rx, ry, rz)
            _add3(out.diag, i, tx, ty, tz)
        if write_j:
            _add3(out.bvec, j, -bx, -by, -bz)
            _add3(out.res, j, -rx, -ry, -rz)
            _add3(out.diag, j, tx, ty, tz)


@nb.njit(inline='always', **FAST)
def _block(a, g, dx, dy, dz, wx, wy, wz):
    """K_e w for an edge's block a I + g d d^T (a, g already times h^2)."""
    s = g * (dx * wx + dy * wy + dz * wz)
    return a * wx + s * dx, a * wy + s * dy, a * wz + s * dz


@nb.njit(inline='always', **FAST)
def _add3(out, i, x, y, z):
    out[i] += x
    out[i + 1] += y
    out[i + 2] += z


@nb.njit(inline='always', **FAST)
def _block_energy(a, g, dx, dy, dz, wx, wy, wz):
    """(K_e w, w . K_e w) for an edge's block a I + g d d^T: w . K_e w = a |w|^2 +
    g (d . w)^2, one add into a sum an edge (a chain of three fused adds through the sum
    cost 40% of the product, measured)."""
    dw = dx * wx + dy * wy + dz * wz
    s = g * dw
    return (a * wx + s * dx, a * wy + s * dy, a * wz + s * dz,
            a * (wx * wx + wy * wy + wz * wz) + s * dw)


@nb.njit(inline='always', **FAST)
def _terms(terms, e0, e1):
    """The terms of listed edges e0..e1."""
    return EdgeTerms(terms.a[e0:e1], terms.g[e0:e1], terms.x[e0:e1], terms.y[e0:e1],
                     terms.z[e0:e1])


@nb.njit(**FAST)
def _product_edges(ei, ej, p, terms, q):
    """q += K p over a part's own edges (both ends written); returns sum_e w_e . K_e w_e,
    w_e = p_i - p_j."""
    en = 0.0
    for k in range(ei.shape[0]):
        i, j = ei[k], ej[k]
        kx, ky, kz, e = _block_energy(terms.a[k], terms.g[k], terms.x[k], terms.y[k],
                                      terms.z[k], p[i] - p[j], p[i + 1] - p[j + 1],
                                      p[i + 2] - p[j + 2])
        en += e
        _add3(q, i, kx, ky, kz)
        _add3(q, j, -kx, -ky, -kz)
    return en


@nb.njit(**FAST)
def _part_start(t, ix, fm, fs, h, kc, terms, work):
    """Part t's share of the assembly, in one pass of its own: its nodes gathered, its own
    edges from those copies, its cut edges from the mesh's arrays (the other part's copies
    may not be made yet), then 1 / diag(A) and the sums of its now complete nodes;
    work.acc[t] = (|b|^2, r . z, r . r)."""
    lo, hi = ix.nodes[t], ix.nodes[t + 1]
    a, b = 3 * lo, 3 * hi
    _gather_nodes(lo, hi, ix, fm, fs, h, work)
    work.invd[a:b] = work.base[a:b]
    inner = FlatState(work.posi, work.veli, work.dvi)
    out = NodeSums(work.q, work.res, work.invd)
    for s, (wi, wj) in enumerate(((True, True), (True, False), (False, True))):
        e0, e1 = ix.seg[t, s], ix.seg[t, s + 1]
        own = s == 0
        run = EdgeRun(ix.eid[e0:e1], (ix.ei if own else ix.mi)[e0:e1],
                      (ix.ej if own else ix.mj)[e0:e1], ix.ei[e0:e1], ix.ej[e0:e1])
        _assemble_edges(run, wi, wj, inner if own else fs, fm, h, _terms(terms, e0, e1), out)
    if lo <= kc < hi:
        work.q[3 * kc:3 * kc + 3] = 0.0
        work.res[3 * kc:3 * kc + 3] = 0.0
    _first(work.res[a:b], work.invd[a:b], work.q[a:b], work.acc[t])


@nb.njit(**FAST)
def _product_cut(ei, ej, own_i, beta, d, terms, q):
    """q += K p at the own end of cut edges, the other end's p worked out from what its
    part does not write while it makes its own (p = r / diag(A) + beta p_old); returns
    sum_e w_e . K_e w_e."""
    p, p_old, res, invd = d.p, d.p_old, d.res, d.invd
    en = 0.0
    for k in range(ei.shape[0]):
        i, j = ei[k], ej[k]
        o = j if own_i else i
        po0, po1, po2 = res[o] * invd[o], res[o + 1] * invd[o + 1], res[o + 2] * invd[o + 2]
        if beta != 0.0:     # as `_direction` makes it (beta = 0: p_old may hold anything)
            po0 += beta * p_old[o]
            po1 += beta * p_old[o + 1]
            po2 += beta * p_old[o + 2]
        if own_i:
            wx, wy, wz = p[i] - po0, p[i + 1] - po1, p[i + 2] - po2
        else:
            wx, wy, wz = po0 - p[j], po1 - p[j + 1], po2 - p[j + 2]
        kx, ky, kz, e = _block_energy(terms.a[k], terms.g[k], terms.x[k], terms.y[k],
                                      terms.z[k], wx, wy, wz)
        en += e
        if own_i:
            _add3(q, i, kx, ky, kz)
        else:
            _add3(q, j, -kx, -ky, -kz)
    return en


@nb.njit(**FAST)
def part_product(t, beta, ix, kc, terms, work, p_new, p_old):
    """Part t's direction p = z + beta p_old (z = r / diag(A)) into p_new, and q = A p over
    its nodes, in one pass of its own (no other part writes what it reads); returns its
    share of p . A p (a cut edge half)."""
    res, invd, q = work.res, work.invd, work.q
    a, b = 3 * ix.nodes[t], 3 * ix.nodes[t + 1]
    en = _direction(beta, res[a:b], invd[a:b], p_old[a:b], p_new[a:b], q[a:b],
                    work.base[a:b])
    e0, e1 = ix.seg[t, 0], ix.seg[t, 1]
    en += _product_edges(ix.ei[e0:e1], ix.ej[e0:e1], p_new, _terms(terms, e0, e1), q)
    d = Direction(p_new, p_old, res, invd)
    for s in (1, 2):
        e0, e1 = ix.seg[t, s], ix.seg[t, s + 1]
        en += 0.5 * _product_cut(ix.ei[e0:e1], ix.ej[e0:e1], s == 1, beta, d,
                                 _terms(terms, e0, e1), q)
    if ix.nodes[t] <= kc < ix.nodes[t + 1]:
        q[3 * kc:3 * kc + 3] = 0.0
    return en


@nb.njit(**FAST)
def _first(res, invd, q, out):
    """On entry q holds b and invd diag(A): invd = 1 / diag; out = (|b|^2, r . z, r . r),
    z = invd r."""
    bn, rz, rr = 0.0, 0.0, 0.0
    for k in range(res.shape[0]):
        b = q[k]
        r = res[k]
        w = 1.0 / invd[k]
        invd[k] = w
        bn += b * b
        rz += r * r * w
        rr += r * r
    out[0], out[1], out[2] = bn, rz, rr


@nb.njit(**FAST)
def _update(alpha, p, q, dv, res, invd, out):
    """dv += alpha p, r -= alpha q; out = (r . z, r . r), z = r / diag(A)."""
    rz, rr = 0.0, 0.0
    for k in range(p.shape[0]):
        dv[k] += alpha * p[k]
        r = res[k] - alpha * q[k]
        res[k] = r
        rz += r * r * invd[k]
        rr += r * r
    out[0], out[1] = rz, rr


@nb.njit(**FAST)
def _direction(beta, res, invd, p_old, p, q, base):
    """p = z + beta p_old with z = r / diag(A) (beta = 0: p = z, whatever p_old holds),
    q = base p (the nodes' part of A p); returns p . q."""
    pq = 0.0
    for k in range(p.shape[0]):
        pk = res[k] * invd[k]
        if beta != 0.0:
            pk += beta * p_old[k]
        p[k] = pk
        qk = base[k] * pk
        q[k] = qk
        pq += qk * pk
    return pq


@nb.njit(**FAST)
def _advance(where, pos, vel, dv, posi, veli, dvi, h):
    """A run of mesh nodes (where: their internal indices): v += dv, x += h v, back in the
    mesh's order, with dv (the next warm start). Written in mesh order, read from the
    internal one: each thread writes its own run of mesh nodes (two runs share at most the
    cache line where they meet)."""
    for i in range(where.shape[0]):
        k = where[i]
        for c in range(3):
            mi, ki = 3 * i + c, 3 * k + c
            v = veli[ki] + dvi[ki]
            vel[mi] = v
            pos[mi] = posi[ki] + h * v
            dv[mi] = dvi[ki]


@nb.njit(**PAR)
def cg_start(fm, fs, h, kc, ix, terms, work):
    """The assembly and the first preconditioned residual, one region, every part in its
    own thread (kc: the held node's internal index, or -1); returns (|b|^2, r . z, r . r)."""
    for t in nb.prange(ix.seg.shape[0]):
        _part_start(t, ix, fm, fs, h, kc, terms, work)
    acc = work.acc
    return acc[:, 0].sum(), acc[:, 1].sum(), acc[:, 2].sum()


@nb.njit(**PAR)
def _solve(kc, threshold, sums, max_iter, ix, terms, work):
    """Jacobi-preconditioned CG from `cg_start`'s state, as `implicit.implicit_step` runs it,
    two regions an iteration (the direction with the product; the update), p in two
    buffers taken in turn; `sums` = (r . z, r . r) to start from. Returns the
    iterations."""
    dvi, res, invd, q, acc = work.dvi, work.res, work.invd, work.q, work.acc
    nodes = ix.nodes
    n_parts = ix.seg.shape[0]
    rz, rr = sums
    it = 0
    beta = 0.0
    first = True
    while it < max_iter and np.sqrt(rr) > threshold and rz > 0.0:
        p_new = work.p_a if first else work.p_b
        p_old = work.p_b if first else work.p_a
        for t in nb.prange(n_parts):
            acc[t, 0] = part_product(t, beta, ix, kc, terms, work, p_new, p_old)
        pq = acc[:, 0].sum()
        if pq <= 0.0:
            break
        alpha = rz / pq
        for t in nb.prange(n_parts):
            a, b = 3 * nodes[t], 3 * nodes[t + 1]
            _update(alpha, p_new[a:b], q[a:b], dvi[a:b], res[a:b], invd[a:b], acc[t])
        rz_new, rr = acc[:, 0].sum(), acc[:, 1].sum()
        beta = rz_new / rz
        rz = rz_new
        first = not first
        it += 1
    return it


@nb.njit(**PAR)
def _step(fm, fs, held, settings, ix, terms, work):
    """The whole step in one call (one dispatch: at 2562 nodes three cost 20 us a step):
    the held node's dv set so that it lands on its target, `cg_start`, `_solve`, then v += dv,
    x += h v into the mesh, each thread a run of mesh nodes. Returns the CG iterations."""
    h = settings.h
    pos, vel, dv = fs.pos, fs.vel, fs.dv
    kc = -1
    node = held.nodes[0] if held.nodes.shape[0] == 1 else -1
    if node >= 0:
        kc = ix.where[node]
        for c in range(3):
            m = 3 * node + c
            dv[m] = (held.target[c] - pos[m]) / h - vel[m]
    bnorm, rz, rr = cg_start(fm, fs, h, kc, ix, terms, work)
    threshold = max(settings.cg_tol * np.sqrt(bnorm), h * settings.cg_force_tol)
    it = _solve(kc, threshold, (rz, rr), settings.cg_max_iter, ix, terms, work)
    for t in nb.prange(ix.nodes.shape[0] - 1):
        lo, hi = ix.nodes[t], ix.nodes[t + 1]
        _advance(ix.where[lo:hi], pos[3 * lo:3 * hi], vel[3 * lo:3 * hi], dv[3 * lo:3 * hi],
                 work.posi, work.veli, work.dvi, h)
    if node >= 0:
        pos[3 * node:3 * node + 3] = held.target
    return it


class FullStep:
    """Work arrays of the whole-mesh implicit step of one model in `n_parts` parts, one a
    thread (see the module docstring)."""

    def __init__(self, model, n_parts=1):
        self.parts = pt = Parts(model.node_rest, model.edge_nodes, int(n_parts))
        self.index = PartIndex(pt.perm, pt.where, pt.eid, pt.ei, pt.ej, pt.mi, pt.mj, pt.seg,
                               pt.nodes)
        self.terms = EdgeTerms(*(np.zeros(pt.n_slots) for _ in range(5)))
        n3 = 3 * len(model.node_rest)
        self.work = FullWork(*(np.zeros(n3) for _ in range(9)),
                             acc=np.zeros((int(n_parts), 3)))
        self._flat = None

    def flat(self, model, state):
        """(FlatModel, FlatState) views of `model` and `state`, made once."""
        if self._flat is None or self._flat[0] is not model or self._flat[1] is not state:
            fm = FlatModel(model.node_rest.reshape(-1), model.node_mass, model.node_kh,
                           model.node_damping, model.edge_rest_length, model.edge_km)
            fs = FlatState(state.node_pos.reshape(-1), state.node_vel.reshape(-1),
                           state.node_dv.reshape(-1))
            self._flat = (model, state, fm, fs)
        return self._flat[2], self._flat[3]

    def step(self, model, state, held, settings):
        """One step of `state` in place, warm-started from (and leaving) its node_dv; the
        held node (at most one, weight 1) lands on its target. Returns the CG
        iterations."""
        if len(held.nodes) > 1:
            raise ValueError('the whole-mesh step holds one node at most')
        fm, fs = self.flat(model, state)
        return _step(fm, fs, held, settings, self.index, self.terms, self.work)
