"""The implicit step on the whole mesh at once, split over threads (issue 16).

The same linearised backward-Euler step and the same Jacobi-preconditioned CG as
`integrators.implicit_step` (Baraff-Witkin; read its docstring for the system), organised for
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

Results agree with `implicit_step` to round-off (the sums run in another order): the same
iterations, the same stopping rule (`test_fullstep.py`).
"""
import numba as nb
import numpy as np

from hapticsub_ros.core.springs import FAST, spring_terms

PAR = dict(FAST, parallel=True)


class Parts:
    """A mesh's nodes in `n_parts` slabs along its longest rest extent, renumbered so that
    each slab is one run of indices (`perm[k]`: the mesh node at internal index k, the slabs
    at `nodes[t]:nodes[t + 1]`; in a slab, by that coordinate, so that an edge's ends lie
    close in memory), and its edges listed per part: for part t, seg[t] = (own start, cut-i
    start, cut-j start, end) into `eid` (edge ids) and `ei`, `ej` (3 x its end nodes'
    internal indices): own edges have both ends in t, cut-i edges only their first end,
    cut-j edges only their second. A thread then writes only its own run of every node
    vector: two cores share at most the cache line where one run ends and the next
    begins."""

    def __init__(self, rest, edge_nodes, n_parts):
        rest, edges = np.asarray(rest), np.asarray(edge_nodes, dtype=np.int64)
        n = len(rest)
        axis = int(np.argmax(rest.max(axis=0) - rest.min(axis=0))) if n else 0
        self.perm = np.argsort(rest[:, axis], kind='stable').astype(np.uint32)
        where = np.empty(n, dtype=np.int64)
        where[self.perm] = np.arange(n)
        self.nodes = np.linspace(0, n, n_parts + 1).astype(np.int64)
        part = np.searchsorted(self.nodes, where, side='right') - 1
        pi, pj = part[edges[:, 0]], part[edges[:, 1]]
        lists, seg = [], np.zeros((n_parts, 4), dtype=np.int64)
        filled = 0
        for t in range(n_parts):
            for s, sel in enumerate(((pi == t) & (pj == t), (pi == t) & (pj != t),
                                     (pi != t) & (pj == t))):
                seg[t, s] = filled
                ids = np.nonzero(sel)[0]
                lists.append(ids[np.argsort(np.minimum(where[edges[ids, 0]],
                                                       where[edges[ids, 1]]), kind='stable')])
                filled += len(ids)
            seg[t, 3] = filled
        self.eid = np.concatenate(lists).astype(np.uint32)
        self.ei = (3 * where[edges[self.eid, 0]]).astype(np.uint32)
        self.ej = (3 * where[edges[self.eid, 1]]).astype(np.uint32)
        self.mi = (3 * edges[self.eid, 0]).astype(np.uint32)   # the same ends, mesh order
        self.mj = (3 * edges[self.eid, 1]).astype(np.uint32)
        self.where = where.astype(np.uint32)
        self.seg = seg
        self.n_cut = int(np.sum(pi != pj))
        self.n_slots = filled


@nb.njit(**FAST)
def _gather_nodes(perm, pos, vel, rest, dv, mass, kh, damping, h, posi, veli, dvi, bvec, res,
                  base):
    """A run of internal nodes (perm: their mesh nodes): x, v and dv in internal order;
    b = h f_home,damping - h^2 Kh v, r = b - diag dv without the springs' part, base = m +
    h D + h^2 Kh (the spring-free diagonal of A)."""
    h2 = h * h
    for k in range(perm.shape[0]):
        i = perm[k]
        hk = h2 * kh[i]
        dg = mass[i] + h * damping[i] + hk
        for c in range(3):
            mi, ki = 3 * i + c, 3 * k + c
            x, v, d = pos[mi], vel[mi], dv[mi]
            posi[ki], veli[ki], dvi[ki] = x, v, d
            b = h * (-kh[i] * (x - rest[mi]) - damping[i] * v) - hk * v
            bvec[ki] = b
            res[ki] = b - dg * d
            base[ki] = dg


@nb.njit(**FAST)
def _assemble_edges(eid, ri, rj, wi, wj, write_i, write_j, pos, vel, dv, rest_len, km, h, ea,
                    eg, ex, ey, ez, bvec, res, diag):
    """The listed edges' terms (`springs.spring_terms`, the transverse part clamped at 0,
    a and g times h^2, d = x_j - x_i; x, v, dv read at ri, rj) into ea, eg, ex..ez; their
    part of b = h (f - h K v), of r = b - A dv and of diag(A), added at wi, wj (the ends
    written)."""
    h2 = h * h
    for k in range(eid.shape[0]):
        e, i, j = eid[k], ri[k], rj[k]
        dx = pos[j] - pos[i]
        dy = pos[j + 1] - pos[i + 1]
        dz = pos[j + 2] - pos[i + 2]
        l2 = dx * dx + dy * dy + dz * dz
        live = 1.0 if l2 > 0.0 else 0.0
        c, g = spring_terms(l2 + (1.0 - live), rest_len[e], km[e])
        c *= live
        a = h2 * max(c, 0.0)
        g *= live * h2
        ea[k], eg[k], ex[k], ey[k], ez[k] = a, g, dx, dy, dz
        hc = h * c
        bx, by, bz = _block(a, g, dx, dy, dz, vel[i] - vel[j], vel[i + 1] - vel[j + 1],
                            vel[i + 2] - vel[j + 2])
        bx, by, bz = hc * dx - bx, hc * dy - by, hc * dz - bz
        rx, ry, rz = _block(a, g, dx, dy, dz, dv[i] - dv[j], dv[i + 1] - dv[j + 1],
                            dv[i + 2] - dv[j + 2])
        rx, ry, rz = bx - rx, by - ry, bz - rz
        tx, ty, tz = a + g * dx * dx, a + g * dy * dy, a + g * dz * dz
        i, j = wi[k], wj[k]
        if write_i:
            _add3(bvec, i, bx, by, bz)
            _add3(res, i, rx, ry, rz)
            _add3(diag, i, tx, ty, tz)
        if write_j:
            _add3(bvec, j, -bx, -by, -bz)
            _add3(res, j, -rx, -ry, -rz)
            _add3(diag, j, tx, ty, tz)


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


@nb.njit(**FAST)
def _product_edges(ei, ej, p, ea, eg, ex, ey, ez, q):
    """q += K p over a part's own edges (both ends written); returns sum_e w_e . K_e w_e,
    w_e = p_i - p_j."""
    en = 0.0
    for k in range(ei.shape[0]):
        i, j = ei[k], ej[k]
        kx, ky, kz, e = _block_energy(ea[k], eg[k], ex[k], ey[k], ez[k], p[i] - p[j],
                                      p[i + 1] - p[j + 1], p[i + 2] - p[j + 2])
        en += e
        _add3(q, i, kx, ky, kz)
        _add3(q, j, -kx, -ky, -kz)
    return en


@nb.njit(**FAST)
def _part_start(t, perm, index, seg, nodes, pos, vel, rest, dv, mass, kh, damping, rest_len,
                km, h, kc, terms, work, out):
    """Part t's share of the assembly, in one pass of its own: its nodes gathered, its own
    edges from those copies, its cut edges from the mesh's arrays (the other part's copies
    may not be made yet), then 1 / diag(A) and the sums of its now complete nodes; out =
    (|b|^2, r . z, r . r)."""
    posi, veli, dvi, res, invd, q, base = work[0], work[1], work[2], work[3], work[4], \
        work[7], work[8]
    eid, ei, ej, mi, mj = index
    lo, hi = nodes[t], nodes[t + 1]
    a, b = 3 * lo, 3 * hi
    _gather_nodes(perm[lo:hi], pos, vel, rest, dv, mass, kh, damping, h, posi[a:b],
                  veli[a:b], dvi[a:b], q[a:b], res[a:b], base[a:b])
    invd[a:b] = base[a:b]
    for s, (wi, wj) in enumerate(((True, True), (True, False), (False, True))):
        e0, e1 = seg[t, s], seg[t, s + 1]
        own = s == 0
        _assemble_edges(eid[e0:e1], (ei if own else mi)[e0:e1], (ej if own else mj)[e0:e1],
                        ei[e0:e1], ej[e0:e1], wi, wj, posi if own else pos,
                        veli if own else vel, dvi if own else dv, rest_len, km, h,
                        terms[0, e0:e1], terms[1, e0:e1], terms[2, e0:e1], terms[3, e0:e1],
                        terms[4, e0:e1], q, res, invd)
    if lo <= kc < hi:
        q[3 * kc:3 * kc + 3] = 0.0
        res[3 * kc:3 * kc + 3] = 0.0
    _first(res[a:b], invd[a:b], q[a:b], out)


@nb.njit(**FAST)
def _product_cut(ei, ej, own_i, beta, p, p_old, res, invd, ea, eg, ex, ey, ez, q):
    """q += K p at the own end of cut edges, the other end's p worked out from what its
    part does not write while it makes its own (p = r / diag(A) + beta p_old); returns
    sum_e w_e . K_e w_e."""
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
        kx, ky, kz, e = _block_energy(ea[k], eg[k], ex[k], ey[k], ez[k], wx, wy, wz)
        en += e
        if own_i:
            _add3(q, i, kx, ky, kz)
        else:
            _add3(q, j, -kx, -ky, -kz)
    return en


@nb.njit(**FAST)
def _part_product(t, beta, index, seg, nodes, kc, terms, work, p_new, p_old):
    """Part t's direction p = z + beta p_old (z = r / diag(A)) into p_new, and q = A p over
    its nodes, in one pass of its own (no other part writes what it reads); returns its
    share of p . A p (a cut edge half)."""
    res, invd, q, base = work[3], work[4], work[7], work[8]
    ei, ej = index[1], index[2]
    a, b = 3 * nodes[t], 3 * nodes[t + 1]
    en = _direction(beta, res[a:b], invd[a:b], p_old[a:b], p_new[a:b], q[a:b], base[a:b])
    e0, e1 = seg[t, 0], seg[t, 1]
    en += _product_edges(ei[e0:e1], ej[e0:e1], p_new, terms[0, e0:e1],
                         terms[1, e0:e1], terms[2, e0:e1], terms[3, e0:e1], terms[4, e0:e1], q)
    for s in (1, 2):
        e0, e1 = seg[t, s], seg[t, s + 1]
        en += 0.5 * _product_cut(ei[e0:e1], ej[e0:e1], s == 1, beta, p_new, p_old, res, invd,
                                 terms[0, e0:e1], terms[1, e0:e1], terms[2, e0:e1],
                                 terms[3, e0:e1], terms[4, e0:e1], q)
    if nodes[t] <= kc < nodes[t + 1]:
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
def _start(pos, vel, rest, mass, kh, damping, rest_len, km, h, dv, kc, perm, index, seg,
           nodes, terms, work, acc):
    """The assembly and the first preconditioned residual, one region, every part in its
    own thread (kc: the contact's internal index, or -1); returns (|b|^2, r . z, r . r)."""
    for t in nb.prange(seg.shape[0]):
        _part_start(t, perm, index, seg, nodes, pos, vel, rest, dv, mass, kh, damping,
                    rest_len, km, h, kc, terms, work, acc[t])
    return acc[:, 0].sum(), acc[:, 1].sum(), acc[:, 2].sum()


@nb.njit(**PAR)
def _solve(kc, threshold, rz, rr, max_iter, index, seg, nodes, terms, work, acc):
    """Jacobi-preconditioned CG from `_start`'s state, as `integrators.implicit_step` runs
    it, two regions an iteration (the direction with the product; the update), p in two
    buffers taken in turn; returns the iterations."""
    dvi, res, invd, q = work[2], work[3], work[4], work[7]
    n_parts = seg.shape[0]
    it = 0
    beta = 0.0
    new = 5
    while it < max_iter and np.sqrt(rr) > threshold and rz > 0.0:
        p_new, p_old = work[new], work[11 - new]
        for t in nb.prange(n_parts):
            acc[t, 0] = _part_product(t, beta, index, seg, nodes, kc, terms, work, p_new,
                                      p_old)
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
        new = 11 - new
        it += 1
    return it


@nb.njit(**PAR)
def _step(pos, vel, rest, mass, kh, damping, rest_len, km, dv, h, contact, target, tol,
          force_tol, max_iter, perm, where, index, seg, nodes, terms, work, acc):
    """The whole step in one call (one dispatch: at 2562 nodes three cost 20 us a step):
    the contact's dv set so that it lands on `target`, `_start`, `_solve`, then v += dv,
    x += h v into the mesh, each thread a run of mesh nodes. Returns the CG iterations."""
    kc = -1
    if contact >= 0:
        kc = where[contact]
        for c in range(3):
            m = 3 * contact + c
            dv[m] = (target[c] - pos[m]) / h - vel[m]
    bnorm, rz, rr = _start(pos, vel, rest, mass, kh, damping, rest_len, km, h, dv, kc, perm,
                           index, seg, nodes, terms, work, acc)
    threshold = max(tol * np.sqrt(bnorm), h * force_tol)
    it = _solve(kc, threshold, rz, rr, max_iter, index, seg, nodes, terms, work, acc)
    for t in nb.prange(nodes.shape[0] - 1):
        lo, hi = nodes[t], nodes[t + 1]
        _advance(where[lo:hi], pos[3 * lo:3 * hi], vel[3 * lo:3 * hi], dv[3 * lo:3 * hi],
                 work[0], work[1], work[2], h)
    if contact >= 0:
        pos[3 * contact:3 * contact + 3] = target
    return it


class FullStep:
    """Work arrays of the whole-mesh implicit step of one mesh in `n_parts` parts, one a
    thread (see the module docstring)."""

    def __init__(self, mesh, n_parts=1):
        self.parts = pt = Parts(mesh.node_rest, mesh.edge_nodes, int(n_parts))
        self.index = np.stack([pt.eid, pt.ei, pt.ej, pt.mi, pt.mj])
        self.terms = np.zeros((5, pt.n_slots))
        # x, v, dv (internal order), r, 1 / diag(A), p in two buffers (5 and 6, taken in
        # turn), q (b while assembling), m + hD + h^2 Kh
        self.work = np.zeros((9, 3 * mesh.n_nodes))
        self.acc = np.zeros((int(n_parts), 3))   # a part's sums of a pass

    def step(self, mesh, h, contact, target, tol, force_tol, max_iter, dv):
        """One step of h [s] on `mesh` in place, warm-started from (and leaving) dv (N, 3);
        the contact node (-1: none) lands on `target`. Returns the CG iterations."""
        m, pt = mesh, self.parts
        return _step(m.node_pos.reshape(-1), m.node_vel.reshape(-1), m.node_rest.reshape(-1),
                     m.node_mass, m.node_kh, m.node_damping, m.edge_rest_length, m.edge_km,
                     dv.reshape(-1), h, contact, np.asarray(target, dtype=np.float64), tol,
                     force_tol, max_iter, pt.perm, pt.where, self.index, pt.seg, pt.nodes,
                     self.terms, self.work, self.acc)
