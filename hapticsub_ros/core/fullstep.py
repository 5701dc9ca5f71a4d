"""The implicit step on the whole mesh at once, node-parallel (issue 16).

The same linearised backward-Euler step and the same Jacobi-preconditioned CG as
`integrators.implicit_step` (Baraff-Witkin; read its docstring for the system), organised for
a mesh where every node moves:

- **Nodes gather, nothing scatters.** Every pass runs over nodes (numba `prange`): node i
  sums over its own half-edges (CSR), so threads never write the same node and no pass
  needs atomics, colouring or a zeroing pass. Each edge's geometry and block are worked out
  from both its ends: twice the square roots, against scattered writes (measured: an edge
  pass writing both half-edge slots took longer than the whole assembly does now).
- **Sequential half-edge terms.** The assembly stores each half-edge's stiffness terms (times
  h^2) in node order, so that every CG product reads them front to back and gathers only
  the neighbours' search directions.

Results agree with `implicit_step` to round-off (the sums run in another order): the same
iterations, the same stopping rule (`test_fullstep.py`).
"""
import numba as nb
import numpy as np

from hapticsub_ros.core.springs import FAST, edge_delta, incidence_csr, spring_terms

PAR = dict(FAST, parallel=True)


class HalfEdges:
    """Node-major half-edge lists of a mesh: node i's springs are edge[ptr[i]:ptr[i+1]]
    (`springs.incidence_csr`, or the `incidence` (offsets, edges) already made from it) and
    their other ends nbr[ptr[i]:ptr[i+1]]."""

    def __init__(self, n_nodes, edge_nodes, incidence=None):
        self.ptr, self.edge = incidence if incidence is not None else \
            incidence_csr(n_nodes, edge_nodes)
        ends = np.asarray(edge_nodes)[self.edge]
        owner = np.repeat(np.arange(n_nodes), np.diff(self.ptr))
        self.nbr = np.where(ends[:, 0] == owner, ends[:, 1], ends[:, 0]).astype(np.int32)
        self.n_slots = len(self.edge)


@nb.njit(inline='always', **FAST)
def _terms(pos, i, j, rest_len, km, h2):
    """The half-edge i -> j: d = x_j - x_i, c = Km (1 - r/l), a = h^2 max(c, 0) and
    g = h^2 Km r / l^3 (`springs.spring_terms`); a zero-length spring gets c = g = 0.
    Branch-free: near rest the sign of c is noise, and a branch on it mispredicts."""
    dx, dy, dz, l2 = edge_delta(pos, i, j)
    live = 1.0 if l2 > 0.0 else 0.0
    c, g = spring_terms(l2 + (1.0 - live), rest_len, km)
    c *= live
    return dx, dy, dz, c, h2 * max(c, 0.0), live * h2 * g


@nb.njit(inline='always', **FAST)
def _block(a, g, d, k, wx, wy, wz):
    """K_e w for the half-edge k's block a I + g d d^T (a, g already times h^2)."""
    s = g[k] * (d[k, 0] * wx + d[k, 1] * wy + d[k, 2] * wz)
    return a[k] * wx + s * d[k, 0], a[k] * wy + s * d[k, 1], a[k] * wz + s * d[k, 2]


@nb.njit(**PAR)
def _assemble(pos, vel, rest, mass, kh, damping, rest_len, km, h, dv, contact, ptr, nbr,
              edge, he_a, he_g, he_d, res, zvec, pvec, diag):
    """Per node: its half-edges' terms (`springs.spring_terms`, the transverse part clamped
    at 0, a and g times h^2, d = x_j - x_i) into he_a, he_g, he_d; the forces, K v and K dv;
    the right-hand side h (f - h K v), the residual of the warm start dv, its preconditioned
    z = r / diag(A) (also the first search direction p) and diag(A). Returns (|b|^2, r . z,
    r . r)."""
    h2 = h * h
    bnorm = 0.0
    rz = 0.0
    rr = 0.0
    for i in nb.prange(pos.shape[0]):
        f0 = -kh[i] * (pos[i, 0] - rest[i, 0]) - damping[i] * vel[i, 0]
        f1 = -kh[i] * (pos[i, 1] - rest[i, 1]) - damping[i] * vel[i, 1]
        f2 = -kh[i] * (pos[i, 2] - rest[i, 2]) - damping[i] * vel[i, 2]
        # h^2 K v and h^2 K dv.
        hk = h2 * kh[i]
        kv0, kv1, kv2 = hk * vel[i, 0], hk * vel[i, 1], hk * vel[i, 2]
        kd0, kd1, kd2 = hk * dv[i, 0], hk * dv[i, 1], hk * dv[i, 2]
        base = mass[i] + h * damping[i] + hk
        g0, g1, g2 = base, base, base
        for k in range(ptr[i], ptr[i + 1]):
            j = nbr[k]
            dx, dy, dz, c, a, g = _terms(pos, i, j, rest_len[edge[k]], km[edge[k]], h2)
            he_a[k] = a
            he_g[k] = g
            he_d[k, 0] = dx
            he_d[k, 1] = dy
            he_d[k, 2] = dz
            f0 += c * dx
            f1 += c * dy
            f2 += c * dz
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
            g0 += a + g * dx * dx
            g1 += a + g * dy * dy
            g2 += a + g * dz * dz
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
def _product(p, mass, kh, damping, h, contact, ptr, nbr, he_a, he_g, he_d, q):
    """q = A p = (M + h D + h^2 K) p with the contact row zeroed; returns p . q."""
    h2 = h * h
    pq = 0.0
    for i in nb.prange(p.shape[0]):
        if i == contact:
            q[i, 0], q[i, 1], q[i, 2] = 0.0, 0.0, 0.0
            continue
        p0, p1, p2 = p[i, 0], p[i, 1], p[i, 2]
        base = mass[i] + h * damping[i] + h2 * kh[i]
        q0, q1, q2 = base * p0, base * p1, base * p2
        for k in range(ptr[i], ptr[i + 1]):
            j = nbr[k]
            x, y, z = _block(he_a, he_g, he_d, k, p0 - p[j, 0], p1 - p[j, 1], p2 - p[j, 2])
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
def _direction(zvec, beta, pvec):
    """p = z + beta p."""
    for i in nb.prange(pvec.shape[0]):
        for c in range(3):
            pvec[i, c] = zvec[i, c] + beta * pvec[i, c]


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

    def __init__(self, mesh, incidence=None):
        self.half = HalfEdges(mesh.n_nodes, mesh.edge_nodes, incidence)
        s, n = self.half.n_slots, mesh.n_nodes
        self.he_a, self.he_g, self.he_d = np.zeros(s), np.zeros(s), np.zeros((s, 3))
        self.res, self.z, self.p, self.q, self.diag = (np.zeros((n, 3)) for _ in range(5))

    def step(self, mesh, h, contact, target, tol, force_tol, max_iter, dv):
        """One step of h [s] on `mesh` in place, warm-started from (and leaving) dv; the
        contact node (-1: none) lands on `target`. Returns the CG iterations."""
        m, hf = mesh, self.half
        if contact >= 0:
            for c in range(3):
                dv[contact, c] = (target[c] - m.node_pos[contact, c]) / h - \
                    m.node_vel[contact, c]
        bnorm, rz, rr = _assemble(m.node_pos, m.node_vel, m.node_rest, m.node_mass,
                                  m.node_kh, m.node_damping, m.edge_rest_length, m.edge_km,
                                  h, dv, contact, hf.ptr, hf.nbr, hf.edge, self.he_a,
                                  self.he_g, self.he_d, self.res, self.z, self.p, self.diag)
        threshold = max(tol * np.sqrt(bnorm), h * force_tol)
        it = 0
        while it < max_iter and np.sqrt(rr) > threshold and rz > 0.0:
            pq = _product(self.p, m.node_mass, m.node_kh, m.node_damping, h, contact, hf.ptr,
                          hf.nbr, self.he_a, self.he_g, self.he_d, self.q)
            if pq <= 0.0:
                break
            alpha = rz / pq
            rz_new, rr = _update(alpha, self.p, self.q, dv, self.res, self.z, self.diag)
            _direction(self.z, rz_new / rz, self.p)
            rz = rz_new
            it += 1
        _advance(m.node_pos, m.node_vel, dv, h, contact, np.asarray(target, dtype=np.float64))
        return it
