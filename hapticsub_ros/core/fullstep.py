"""The implicit step on the whole mesh at once, node-parallel (issue 16).

The same linearised backward-Euler step and the same Jacobi-preconditioned CG as
`integrators.implicit_step` (Baraff-Witkin; read its docstring for the system), organised for
a mesh where every node moves:

- **Edges once, in a vectorisable loop.** `_edge_terms` computes each edge's geometry and
  stiffness terms from structure-of-arrays inputs into the two half-edge slots of its ends,
  so that later passes read them in node order, sequentially.
- **Nodes gather, nothing scatters.** Every later pass runs over nodes (numba `prange`):
  node i sums its own half-edges (CSR), so threads never write the same node and no pass
  needs atomics or colouring. An edge's block is applied twice, once from each end; in
  exchange the passes are race-free and need no per-node zeroing pass.
- **Two passes a CG iteration.** The search direction is double-buffered: the product pass
  forms p = z + beta p_old on the fly (for the node and its neighbours) and writes it, so
  the update of p costs no pass of its own; the second pass updates dv, r, z and the
  reductions.

Results agree with `implicit_step` to round-off (the sums run in another order): the same
iterations, the same stopping rule (`test_fullstep.py`).
"""
import numba as nb
import numpy as np

from hapticsub_ros.core.springs import JIT

PAR = dict(JIT, parallel=True, fastmath={'nsz', 'arcp', 'contract', 'afn', 'reassoc'})
FAST = dict(JIT, fastmath={'nsz', 'arcp', 'contract', 'afn', 'reassoc'})


# Meshes from this many nodes on are stepped with every numba thread; smaller ones with one,
# where the threads' start and join cost more than they share (benchmarks/bench_core.py).
PARALLEL_MIN_NODES = 2000


def full_step_threads(n_nodes):
    """Threads for the whole-mesh step of a mesh of `n_nodes` nodes."""
    return nb.config.NUMBA_NUM_THREADS if n_nodes >= PARALLEL_MIN_NODES else 1


class HalfEdges:
    """Node-major half-edge lists of a mesh: for node i, slots ptr[i]:ptr[i+1] hold its
    neighbours `nbr`; `slot[e]` = (slot at edges[e, 0], slot at edges[e, 1]) of edge e."""

    def __init__(self, n_nodes, edge_nodes):
        e = np.asarray(edge_nodes, dtype=np.int64)
        ends = np.concatenate([e[:, 0], e[:, 1]])
        others = np.concatenate([e[:, 1], e[:, 0]])
        order = np.lexsort((others, ends))
        self.ptr = np.zeros(n_nodes + 1, dtype=np.int64)
        np.cumsum(np.bincount(ends, minlength=n_nodes), out=self.ptr[1:])
        self.nbr = others[order].astype(np.int32)
        where = np.empty(len(order), dtype=np.int64)
        where[order] = np.arange(len(order))
        self.slot = np.ascontiguousarray(where.reshape(2, -1).T)
        self.n_slots = len(order)


@nb.njit(**PAR)
def _edge_terms(pos, edges, rest_len, km, h2, slot, he_c, he_a, he_g, he_d):
    """Per edge: d = x_j - x_i, l, c = Km (1 - r/l), the clamped a = max(c, 0) and
    g = Km r / l^3 (as `springs.spring_terms`), written to both half-edge slots, with
    a and g times h^2 and d pointing away from the slot's own node."""
    for e in nb.prange(edges.shape[0]):
        i, j = edges[e, 0], edges[e, 1]
        dx = pos[j, 0] - pos[i, 0]
        dy = pos[j, 1] - pos[i, 1]
        dz = pos[j, 2] - pos[i, 2]
        l2 = dx * dx + dy * dy + dz * dz
        c = 0.0
        g = 0.0
        if l2 > 0.0:
            inv_l = 1.0 / np.sqrt(l2)
            ratio = rest_len[e] * inv_l
            c = km[e] * (1.0 - ratio)
            g = km[e] * ratio * inv_l * inv_l
        a = c if c > 0.0 else 0.0
        s0, s1 = slot[e, 0], slot[e, 1]
        he_c[s0] = c
        he_c[s1] = c
        he_a[s0] = h2 * a
        he_a[s1] = h2 * a
        he_g[s0] = h2 * g
        he_g[s1] = h2 * g
        he_d[s0, 0] = dx
        he_d[s0, 1] = dy
        he_d[s0, 2] = dz
        he_d[s1, 0] = -dx
        he_d[s1, 1] = -dy
        he_d[s1, 2] = -dz


@nb.njit(inline='always', **FAST)
def _block(a, g, d, k, wx, wy, wz):
    """K_e w for the half-edge k's block a I + g d d^T (a, g already times h^2)."""
    s = g[k] * (d[k, 0] * wx + d[k, 1] * wy + d[k, 2] * wz)
    return a[k] * wx + s * d[k, 0], a[k] * wy + s * d[k, 1], a[k] * wz + s * d[k, 2]


@nb.njit(**PAR)
def _assemble(pos, vel, rest, mass, kh, damping, h, dv, contact, ptr, nbr, he_c, he_a, he_g,
              he_d, res, zvec, pvec, diag):
    """Forces, K v and K dv at each node, the right-hand side h (f - h K v), the residual
    of the warm start dv, its preconditioned z = r / diag(A) (also the first search
    direction p) and diag(A); returns (|b|^2, r . z, r . r)."""
    h2 = h * h
    bnorm = 0.0
    rz = 0.0
    rr = 0.0
    for i in nb.prange(pos.shape[0]):
        f0 = -kh[i] * (pos[i, 0] - rest[i, 0]) - damping[i] * vel[i, 0]
        f1 = -kh[i] * (pos[i, 1] - rest[i, 1]) - damping[i] * vel[i, 1]
        f2 = -kh[i] * (pos[i, 2] - rest[i, 2]) - damping[i] * vel[i, 2]
        # h^2 K v and h^2 K dv (he_a, he_g carry h^2 already).
        hk = h2 * kh[i]
        kv0, kv1, kv2 = hk * vel[i, 0], hk * vel[i, 1], hk * vel[i, 2]
        kd0, kd1, kd2 = hk * dv[i, 0], hk * dv[i, 1], hk * dv[i, 2]
        base = mass[i] + h * damping[i] + hk
        g0, g1, g2 = base, base, base
        for k in range(ptr[i], ptr[i + 1]):
            j = nbr[k]
            c = he_c[k]
            f0 += c * he_d[k, 0]
            f1 += c * he_d[k, 1]
            f2 += c * he_d[k, 2]
            x, y, z = _block(he_a, he_g, he_d, k, vel[i, 0] - vel[j, 0],
                             vel[i, 1] - vel[j, 1], vel[i, 2] - vel[j, 2])
            kv0 += x
            kv1 += y
            kv2 += z
            x, y, z = _block(he_a, he_g, he_d, k, dv[i, 0] - dv[j, 0],
                             dv[i, 1] - dv[j, 1], dv[i, 2] - dv[j, 2])
            kd0 += x
            kd1 += y
            kd2 += z
            g0 += he_a[k] + he_g[k] * he_d[k, 0] * he_d[k, 0]
            g1 += he_a[k] + he_g[k] * he_d[k, 1] * he_d[k, 1]
            g2 += he_a[k] + he_g[k] * he_d[k, 2] * he_d[k, 2]
        diag[i, 0] = g0
        diag[i, 1] = g1
        diag[i, 2] = g2
        if i == contact:
            for c3 in range(3):
                res[i, c3] = 0.0
                zvec[i, c3] = 0.0
                pvec[i, c3] = 0.0
            continue
        # b = h (f - h K v); r = b - (M + h D) dv - h^2 K dv.
        m_hd = mass[i] + h * damping[i]
        b0 = h * f0 - kv0
        b1 = h * f1 - kv1
        b2 = h * f2 - kv2
        r0 = b0 - m_hd * dv[i, 0] - kd0
        r1 = b1 - m_hd * dv[i, 1] - kd1
        r2 = b2 - m_hd * dv[i, 2] - kd2
        res[i, 0], res[i, 1], res[i, 2] = r0, r1, r2
        z0, z1, z2 = r0 / g0, r1 / g1, r2 / g2
        zvec[i, 0], zvec[i, 1], zvec[i, 2] = z0, z1, z2
        pvec[i, 0], pvec[i, 1], pvec[i, 2] = z0, z1, z2
        bnorm += b0 * b0 + b1 * b1 + b2 * b2
        rz += r0 * z0 + r1 * z1 + r2 * z2
        rr += r0 * r0 + r1 * r1 + r2 * r2
    return bnorm, rz, rr


@nb.njit(**PAR)
def _product(zvec, p_old, beta, p_new, mass, kh, damping, h, contact, ptr, nbr, he_a, he_g,
             he_d, q):
    """p_new = z + beta p_old and q = A p_new (contact row zero), in one pass over the
    nodes (a neighbour's p_new is formed again where it is needed); returns p_new . q."""
    h2 = h * h
    pq = 0.0
    for i in nb.prange(zvec.shape[0]):
        p0 = zvec[i, 0] + beta * p_old[i, 0]
        p1 = zvec[i, 1] + beta * p_old[i, 1]
        p2 = zvec[i, 2] + beta * p_old[i, 2]
        p_new[i, 0], p_new[i, 1], p_new[i, 2] = p0, p1, p2
        if i == contact:
            q[i, 0], q[i, 1], q[i, 2] = 0.0, 0.0, 0.0
            continue
        base = mass[i] + h * damping[i] + h2 * kh[i]
        q0, q1, q2 = base * p0, base * p1, base * p2
        for k in range(ptr[i], ptr[i + 1]):
            j = nbr[k]
            x, y, z = _block(he_a, he_g, he_d, k, p0 - zvec[j, 0] - beta * p_old[j, 0],
                             p1 - zvec[j, 1] - beta * p_old[j, 1],
                             p2 - zvec[j, 2] - beta * p_old[j, 2])
            q0 += x
            q1 += y
            q2 += z
        q[i, 0], q[i, 1], q[i, 2] = q0, q1, q2
        pq += p0 * q0 + p1 * q1 + p2 * q2
    return pq


@nb.njit(**PAR)
def _update(alpha, pvec, q, dv, res, zvec, diag):
    """dv += alpha p, r -= alpha q, z = r / diag(A); returns (r . z, r . r)."""
    rz = 0.0
    rr = 0.0
    for i in nb.prange(dv.shape[0]):
        for c in range(3):
            dv[i, c] += alpha * pvec[i, c]
            r = res[i, c] - alpha * q[i, c]
            res[i, c] = r
            z = r / diag[i, c]
            zvec[i, c] = z
            rz += r * z
            rr += r * r
    return rz, rr


@nb.njit(**PAR)
def _advance(pos, vel, dv, h, contact, target):
    """v += dv, x += h v; the contact node lands exactly on `target`."""
    for i in nb.prange(pos.shape[0]):
        for c in range(3):
            vel[i, c] += dv[i, c]
            pos[i, c] += h * vel[i, c]
    if contact >= 0:
        for c in range(3):
            pos[contact, c] = target[c]


class FullStep:
    """Work arrays of the whole-mesh implicit step of one mesh (see the module docstring)."""

    def __init__(self, mesh):
        self.half = HalfEdges(mesh.n_nodes, mesh.edge_nodes)
        s, n = self.half.n_slots, mesh.n_nodes
        self.he_c, self.he_a, self.he_g = np.zeros(s), np.zeros(s), np.zeros(s)
        self.he_d = np.zeros((s, 3))
        self.res, self.z, self.q, self.diag = (np.zeros((n, 3)) for _ in range(4))
        self.p = (np.zeros((n, 3)), np.zeros((n, 3)))

    def step(self, mesh, h, contact, target, tol, force_tol, max_iter, dv):
        """One step of h [s] on `mesh` in place, warm-started from (and leaving) dv; the
        contact node (-1: none) lands on `target`. Returns the CG iterations."""
        m, hf = mesh, self.half
        if contact >= 0:
            for c in range(3):
                dv[contact, c] = (target[c] - m.node_pos[contact, c]) / h - \
                    m.node_vel[contact, c]
        _edge_terms(m.node_pos, m.edge_nodes, m.edge_rest_length, m.edge_km, h * h, hf.slot,
                    self.he_c, self.he_a, self.he_g, self.he_d)
        p, p_old = self.p
        bnorm, rz, rr = _assemble(m.node_pos, m.node_vel, m.node_rest, m.node_mass,
                                  m.node_kh, m.node_damping, h, dv, contact, hf.ptr, hf.nbr,
                                  self.he_c, self.he_a, self.he_g, self.he_d, self.res,
                                  self.z, p_old, self.diag)
        return _iterate(self, m, h, contact, target, tol, force_tol, max_iter, dv,
                        bnorm, rz, rr)


def _iterate(fs, m, h, contact, target, tol, force_tol, max_iter, dv, bnorm, rz, rr):
    """The CG loop of `FullStep.step`, then the advance of the state."""
    hf = fs.half
    p_new, p_old = fs.p
    threshold = max(tol * np.sqrt(bnorm), h * force_tol)
    beta, it = 0.0, 0
    while it < max_iter and np.sqrt(rr) > threshold and rz > 0.0:
        pq = _product(fs.z, p_old, beta, p_new, m.node_mass, m.node_kh, m.node_damping, h,
                      contact, hf.ptr, hf.nbr, fs.he_a, fs.he_g, fs.he_d, fs.q)
        if pq <= 0.0:
            break
        alpha = rz / pq
        rz_new, rr = _update(alpha, p_new, fs.q, dv, fs.res, fs.z, fs.diag)
        beta = rz_new / rz
        rz = rz_new
        p_new, p_old = p_old, p_new
        it += 1
    _advance(m.node_pos, m.node_vel, dv, h, contact, np.asarray(target, dtype=np.float64))
    return it
