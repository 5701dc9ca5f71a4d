"""Plain numpy versions of the same steps, the ratio baseline of the benchmarks."""
import numpy as np


def forces(pos, rest, kh, edges, rest_len, km):
    """Home + mesh spring forces (N, 3) [N], vectorised numpy with bincount scatter."""
    d = pos[edges[:, 1]] - pos[edges[:, 0]]
    length = np.linalg.norm(d, axis=1)
    fe = (km * (length - rest_len) / length)[:, None] * d
    f = -kh[:, None] * (pos - rest)
    n = len(pos)
    for c in range(3):
        f[:, c] += np.bincount(edges[:, 0], fe[:, c], n) - np.bincount(edges[:, 1], fe[:, c], n)
    return f


def symplectic_step(m, h, n_sub, contact, target):
    """Semi-implicit Euler sub-steps with implicit per-node damping (as the numba kernel)."""
    hs = h / n_sub
    start = m.node_pos[contact].copy()
    for s in range(n_sub):
        f = forces(m.node_pos, m.node_rest, m.node_kh, m.edge_nodes, m.edge_rest_length,
                   m.edge_km)
        m.node_vel = (m.node_vel + hs * f / m.node_mass[:, None]) / \
            (1 + hs * m.node_damping / m.node_mass)[:, None]
        m.node_pos = m.node_pos + hs * m.node_vel
        goal = start + (target - start) * (s + 1) / n_sub
        m.node_vel[contact] = (goal - (m.node_pos[contact] - hs * m.node_vel[contact])) / hs
        m.node_pos[contact] = goal


def implicit_step(m, h, contact, target, dv, *, tol=1e-6, force_tol=1e-7, max_iter=100):
    """Linearised backward Euler with Jacobi-preconditioned CG, plain numpy."""
    e = m.edge_nodes
    n = len(m.node_pos)
    d = m.node_pos[e[:, 1]] - m.node_pos[e[:, 0]]
    length = np.linalg.norm(d, axis=1)
    ratio = m.edge_rest_length / length
    a = np.maximum(m.edge_km * (1 - ratio), 0.0)
    g = m.edge_km * ratio / length ** 2
    f = forces(m.node_pos, m.node_rest, m.node_kh, e, m.edge_rest_length, m.edge_km) \
        - m.node_damping[:, None] * m.node_vel
    base = (m.node_mass + h * m.node_damping)[:, None]

    def kmul(x):
        w = x[e[:, 0]] - x[e[:, 1]]
        y = a[:, None] * w + (g * np.einsum('ij,ij->i', d, w))[:, None] * d
        out = m.node_kh[:, None] * x
        for c in range(3):
            out[:, c] += np.bincount(e[:, 0], y[:, c], n) - np.bincount(e[:, 1], y[:, c], n)
        return out

    def amul(x):
        out = base * x + h * h * kmul(x)
        out[contact] = 0.0
        return out

    diag = np.repeat(base + h * h * m.node_kh[:, None], 3, axis=1)
    for c in range(3):
        w = h * h * (a + g * d[:, c] ** 2)
        diag[:, c] += np.bincount(e[:, 0], w, n) + np.bincount(e[:, 1], w, n)
    dv[contact] = (target - m.node_pos[contact]) / h - m.node_vel[contact]
    b = h * (f - h * kmul(m.node_vel))
    b[contact] = 0.0
    r = b - amul(dv)
    z = r / diag
    p = z.copy()
    rz = np.sum(r * z)
    threshold = max(tol * np.linalg.norm(b), h * force_tol)
    it = 0
    while it < max_iter and np.linalg.norm(r) > threshold and rz > 0:
        q = amul(p)
        alpha = rz / np.sum(p * q)
        dv += alpha * p
        r -= alpha * q
        z = r / diag
        rz_new = np.sum(r * z)
        p = z + (rz_new / rz) * p
        rz = rz_new
        it += 1
    m.node_vel = m.node_vel + dv
    m.node_pos = m.node_pos + h * m.node_vel
    m.node_pos[contact] = target
    return it
