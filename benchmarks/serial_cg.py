"""A plain serial numba version of the full-mesh implicit step: the baseline of the
whole-mesh path (core/step/fullstep.py).

The same linearised backward-Euler step as `hapticsub_ros.core.step.integrators.implicit_step`
(Baraff-Witkin, the damping Jacobian -D, the contact node's velocity change fixed so that it
lands on its target), on every node, written the plain way:

- conjugate gradients from zero each step (no warm start) and without a preconditioner;
- the matrix-free product recomputes each edge's geometry (length, stiffness terms) every
  time it is applied, instead of once per step;
- one pass per quantity, serial loops, scatter-adds over edges.

It is what the package's step is measured against (`bench_core.py`), not a part of the
package: only the equation is shared (it is written out here again on purpose, so that the
comparison is with an independent implementation of the same model).
"""
import numba as nb
import numpy as np

JIT = dict(cache=True, nogil=True, fastmath=False, error_model='numpy')


@nb.njit(inline='always', **JIT)
def _edge(pos, rest_len, km, i, j):
    """Edge ij recomputed from scratch: (d0, d1, d2, c, a, g), d = x_j - x_i, the force
    coefficient c = Km (l - r) / l, the clamped transverse stiffness a = max(c, 0) and
    g = Km r / l^3; zero length: all zero."""
    d0, d1, d2 = pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1], pos[j, 2] - pos[i, 2]
    length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if length <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    c = km * (length - rest_len) / length
    return d0, d1, d2, c, max(c, 0.0), km * rest_len / (length * length * length)


@nb.njit(inline='always', **JIT)
def _k_times(a, g, d0, d1, d2, y, i, j):
    """K_e (y_i - y_j) with K_e = a I + g d d^T, component by component."""
    w0, w1, w2 = y[i, 0] - y[j, 0], y[i, 1] - y[j, 1], y[i, 2] - y[j, 2]
    s = g * (d0 * w0 + d1 * w1 + d2 * w2)
    return a * w0 + s * d0, a * w1 + s * d1, a * w2 + s * d2


@nb.njit(**JIT)
def _force_and_kv(pos, vel, rest, kh, damping, edges, rest_len, km, force, kv):
    """force = f(x, v) (home, mesh springs, damping), kv = K v (clamped K, as the step)."""
    n = pos.shape[0]
    for i in range(n):
        for c in range(3):
            force[i, c] = -kh[i] * (pos[i, c] - rest[i, c]) - damping[i] * vel[i, c]
            kv[i, c] = kh[i] * vel[i, c]
    for e in range(edges.shape[0]):
        i, j = edges[e, 0], edges[e, 1]
        d0, d1, d2, c, a, g = _edge(pos, rest_len[e], km[e], i, j)
        kw = _k_times(a, g, d0, d1, d2, vel, i, j)
        for k, dk in ((0, d0), (1, d1), (2, d2)):
            force[i, k] += c * dk
            force[j, k] -= c * dk
            kv[i, k] += kw[k]
            kv[j, k] -= kw[k]


@nb.njit(**JIT)
def _apply(p, pos, mass, kh, damping, edges, rest_len, km, h, contact, out):
    """out = (M + h D + h^2 K) p, the contact row zeroed; returns p . out."""
    h2 = h * h
    n = pos.shape[0]
    for i in range(n):
        for c in range(3):
            out[i, c] = (mass[i] + h * damping[i] + h2 * kh[i]) * p[i, c]
    for e in range(edges.shape[0]):
        i, j = edges[e, 0], edges[e, 1]
        d0, d1, d2, _c, a, g = _edge(pos, rest_len[e], km[e], i, j)
        kw = _k_times(a, g, d0, d1, d2, p, i, j)
        for k in range(3):
            out[i, k] += h2 * kw[k]
            out[j, k] -= h2 * kw[k]
    if contact >= 0:
        out[contact, :] = 0.0
    return np.sum(p * out)


@nb.njit(**JIT)
def plain_step(pos, vel, rest, mass, kh, damping, edges, rest_len, km, h, contact, target,
               tol, force_tol, max_iter, force, kv, dv, res, p, q):
    """One step of every node; returns the CG iterations. Same system and stopping rule as
    the package's step: |residual| <= max(tol |rhs|, h force_tol) [N s]."""
    dv[:] = 0.0
    if contact >= 0:
        dv[contact] = (target - pos[contact]) / h - vel[contact]
    _force_and_kv(pos, vel, rest, kh, damping, edges, rest_len, km, force, kv)
    b = h * (force - h * kv)
    if contact >= 0:
        b[contact] = 0.0
    # r = b - A dv0 (dv0 is zero but at the contact node, whose row is not solved for).
    _apply(dv, pos, mass, kh, damping, edges, rest_len, km, h, -1, q)
    res[:] = b - q
    if contact >= 0:
        res[contact] = 0.0
    p[:] = res
    rr = np.sum(res * res)
    threshold = max(tol * np.sqrt(np.sum(b * b)), h * force_tol)
    it = 0
    while it < max_iter and np.sqrt(rr) > threshold:
        pq = _apply(p, pos, mass, kh, damping, edges, rest_len, km, h, contact, q)
        if pq <= 0.0:
            break
        alpha = rr / pq
        dv += alpha * p
        res -= alpha * q
        rr_new = np.sum(res * res)
        p[:] = res + (rr_new / rr) * p
        rr = rr_new
        it += 1
    vel += dv
    pos += h * vel
    if contact >= 0:
        pos[contact] = target
    return it


class SerialCG:
    """The plain step on a copy of `mesh`'s state, with the Stepper's `step` interface."""

    def __init__(self, mesh, h=1e-3, *, tol=1e-6, force_tol=1e-7, max_iter=1000):
        self.mesh, self.h = mesh, float(h)
        self.tol, self.force_tol, self.max_iter = float(tol), float(force_tol), int(max_iter)
        self.work = [np.zeros_like(mesh.node_pos) for _ in range(6)]
        self.last_cg_iterations = 0

    def step(self, contact=-1, target=None):
        """Advance one step; the reaction force on the held node [N] (zero without one)."""
        m = self.mesh
        goal = np.zeros(3) if target is None else np.asarray(target, dtype=np.float64)
        self.last_cg_iterations = plain_step(
            m.node_pos, m.node_vel, m.node_rest, m.node_mass, m.node_kh, m.node_damping,
            m.edge_nodes, m.edge_rest_length, m.edge_km, self.h, int(contact), goal,
            self.tol, self.force_tol, self.max_iter, *self.work)
        if contact < 0:
            return np.zeros(3)
        return reaction(m, contact)


def reaction(mesh, node):
    """Sum of the spring forces on `node` (its home spring included) [N], in numpy."""
    pos = mesh.node_pos
    f = -mesh.node_kh[node] * (pos[node] - mesh.node_rest[node])
    e = mesh.edge_nodes
    for col, sign in ((0, 1.0), (1, -1.0)):
        sel = np.flatnonzero(e[:, col] == node)
        d = pos[e[sel, 1]] - pos[e[sel, 0]]
        length = np.linalg.norm(d, axis=1)
        s = mesh.edge_km[sel] * (length - mesh.edge_rest_length[sel]) / length
        f = f + sign * (s[:, None] * d).sum(axis=0)
    return f
