"""Time integration of the mass-spring model with a held contact node.

- `symplectic`: semi-implicit Euler in `n_sub` sub-steps, damping taken implicitly per node
  (v <- (v + h f/m) / (1 + h D/m)), so damping never limits the step.
- `implicit`: linearised backward Euler (Baraff & Witkin 1998), one Newton step solved by
  Jacobi-preconditioned conjugate gradients, matrix-free with per-edge stiffness blocks
  K_e = a I + b b^T (see `springs.edge_stiffness`), warm-started from the previous step.
- `auto`: from a bound on the highest natural frequency, symplectic sub-steps when few
  suffice, the implicit step otherwise (`choose_method`).

The contacted node C is held at its prescribed position (a Dirichlet condition). The step
returns the reaction force: the sum of all spring forces on C (DESIGN.md).
"""
import math

import numba as nb
import numpy as np

from hapticsub_ros.core.springs import JIT, edge_stiffness, incidence_csr, node_spring_force, \
    stiffness_matvec

METHODS = ('symplectic', 'implicit', 'auto')


@nb.njit(**JIT)
def omega_max_bound(mass, kh, edges, km):
    """Upper bound on the highest natural frequency sqrt(lambda_max(M^-1 K)) [rad/s].

    Block Gershgorin on M^-1 K: every edge block has norm <= Km while l >= r/2, so
    lambda_max <= max_i (Kh_i + 2 sum_j Km_ij) / m_i.
    """
    row = kh.copy()
    for e in range(edges.shape[0]):
        row[edges[e, 0]] += 2.0 * km[e]
        row[edges[e, 1]] += 2.0 * km[e]
    worst = 0.0
    for i in range(mass.shape[0]):
        w = row[i] / mass[i]
        if w > worst:
            worst = w
    return np.sqrt(worst)


@nb.njit(**JIT)
def symplectic_steps(pos, vel, rest, mass, kh, damping, edges, rest_len, km, h, n_sub,
                     contact, start, target, force):
    """Advance `n_sub` semi-implicit Euler sub-steps of h / n_sub [s], in place.

    The contact node (index `contact`, -1 for none) moves linearly from `start` to `target`.
    """
    hs = h / n_sub
    n = pos.shape[0]
    for s in range(n_sub):
        for i in range(n):
            for d in range(3):
                force[i, d] = -kh[i] * (pos[i, d] - rest[i, d])
        for e in range(edges.shape[0]):
            i, j = edges[e, 0], edges[e, 1]
            dx = pos[j, 0] - pos[i, 0]
            dy = pos[j, 1] - pos[i, 1]
            dz = pos[j, 2] - pos[i, 2]
            length = np.sqrt(dx * dx + dy * dy + dz * dz)
            if length > 0.0:
                c = km[e] * (length - rest_len[e]) / length
                force[i, 0] += c * dx
                force[i, 1] += c * dy
                force[i, 2] += c * dz
                force[j, 0] -= c * dx
                force[j, 1] -= c * dy
                force[j, 2] -= c * dz
        for i in range(n):
            inv_m = 1.0 / mass[i]
            shrink = 1.0 / (1.0 + hs * damping[i] * inv_m)
            for d in range(3):
                vel[i, d] = (vel[i, d] + hs * force[i, d] * inv_m) * shrink
                pos[i, d] += hs * vel[i, d]
        if contact >= 0:
            t = (s + 1.0) / n_sub
            for d in range(3):
                goal = start[d] + (target[d] - start[d]) * t
                prev = pos[contact, d] - hs * vel[contact, d]
                vel[contact, d] = (goal - prev) / hs
                pos[contact, d] = goal


@nb.njit(**JIT)
def implicit_step(pos, vel, rest, mass, kh, damping, edges, rest_len, km, h, contact, target,
                  tol, force_tol, max_iter, force, coef_a, coef_b, dv, rhs, res, zvec, pvec, qvec, diag):
    """One linearised backward-Euler step of h [s], in place; returns CG iterations used.

    Solves (M + h D + h^2 K) dv = h (f - h K v) for dv (Baraff-Witkin eq. 6 with the
    damping Jacobian -D), the contact node's dv fixed so that it lands on `target`; then
    v += dv, x += h v. `dv` holds the previous solution on entry (warm start). CG stops when
    the residual (an impulse) is below tol |rhs| or below h * force_tol [N s], whichever is
    larger, so a mesh at rest costs no iteration.
    """
    n = pos.shape[0]
    h2 = h * h
    # f = home + mesh + damping at the current state.
    for i in range(n):
        for d in range(3):
            force[i, d] = -kh[i] * (pos[i, d] - rest[i, d]) - damping[i] * vel[i, d]
    for e in range(edges.shape[0]):
        i, j = edges[e, 0], edges[e, 1]
        dx = pos[j, 0] - pos[i, 0]
        dy = pos[j, 1] - pos[i, 1]
        dz = pos[j, 2] - pos[i, 2]
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        if length > 0.0:
            c = km[e] * (length - rest_len[e]) / length
            force[i, 0] += c * dx
            force[i, 1] += c * dy
            force[i, 2] += c * dz
            force[j, 0] -= c * dx
            force[j, 1] -= c * dy
            force[j, 2] -= c * dz
    edge_stiffness(pos, edges, rest_len, km, True, coef_a, coef_b)
    # Jacobi preconditioner: the diagonal of A = M + h D + h^2 K.
    for i in range(n):
        for d in range(3):
            diag[i, d] = mass[i] + h * damping[i] + h2 * kh[i]
    for e in range(edges.shape[0]):
        i, j = edges[e, 0], edges[e, 1]
        for d in range(3):
            w = h2 * (coef_a[e] + coef_b[e, d] * coef_b[e, d])
            diag[i, d] += w
            diag[j, d] += w
    stiffness_matvec(vel, kh, edges, coef_a, coef_b, qvec)
    for i in range(n):
        for d in range(3):
            rhs[i, d] = h * (force[i, d] - h * qvec[i, d])
    if contact >= 0:
        for d in range(3):
            dv[contact, d] = (target[d] - pos[contact, d]) / h - vel[contact, d]
    # res = rhs - A dv, with the contact row filtered out.
    stiffness_matvec(dv, kh, edges, coef_a, coef_b, qvec)
    bnorm = 0.0
    for i in range(n):
        for d in range(3):
            res[i, d] = rhs[i, d] - (mass[i] + h * damping[i]) * dv[i, d] - h2 * qvec[i, d]
    if contact >= 0:
        for d in range(3):
            res[contact, d] = 0.0
            rhs[contact, d] = 0.0
    for i in range(n):
        for d in range(3):
            bnorm += rhs[i, d] * rhs[i, d]
    bnorm = np.sqrt(bnorm)
    rz = 0.0
    rr = 0.0
    for i in range(n):
        for d in range(3):
            zvec[i, d] = res[i, d] / diag[i, d]
            pvec[i, d] = zvec[i, d]
            rz += res[i, d] * zvec[i, d]
            rr += res[i, d] * res[i, d]
    it = 0
    threshold = max(tol * bnorm, h * force_tol)
    while it < max_iter and np.sqrt(rr) > threshold and rz > 0.0:
        stiffness_matvec(pvec, kh, edges, coef_a, coef_b, qvec)
        pq = 0.0
        for i in range(n):
            for d in range(3):
                qvec[i, d] = (mass[i] + h * damping[i]) * pvec[i, d] + h2 * qvec[i, d]
        if contact >= 0:
            for d in range(3):
                qvec[contact, d] = 0.0
        for i in range(n):
            for d in range(3):
                pq += pvec[i, d] * qvec[i, d]
        if pq <= 0.0:
            break
        alpha = rz / pq
        rz_new = 0.0
        rr = 0.0
        for i in range(n):
            for d in range(3):
                dv[i, d] += alpha * pvec[i, d]
                res[i, d] -= alpha * qvec[i, d]
                zvec[i, d] = res[i, d] / diag[i, d]
                rz_new += res[i, d] * zvec[i, d]
                rr += res[i, d] * res[i, d]
        beta = rz_new / rz
        rz = rz_new
        for i in range(n):
            for d in range(3):
                pvec[i, d] = zvec[i, d] + beta * pvec[i, d]
        it += 1
    for i in range(n):
        for d in range(3):
            vel[i, d] += dv[i, d]
            pos[i, d] += h * vel[i, d]
    if contact >= 0:
        for d in range(3):
            pos[contact, d] = target[d]
    return it


def choose_method(mesh, h, *, safety=0.8, max_substeps=6):
    """Pick ('symplectic', n_sub) or ('implicit', 1) so that a step of h [s] is stable.

    Semi-implicit Euler is stable for h_sub * omega_max < 2; with `safety` it takes
    n_sub = ceil(h omega_max / (2 safety)) sub-steps. Past `max_substeps` (about the cost of
    one implicit step with a few CG iterations) the implicit step is cheaper.
    """
    omega = omega_max_bound(mesh.node_mass, mesh.node_kh, mesh.edge_nodes, mesh.edge_km)
    n_sub = max(1, math.ceil(h * omega / (2.0 * safety)))
    if n_sub <= max_substeps:
        return 'symplectic', n_sub
    return 'implicit', 1


class Stepper:
    """Advances one mesh state by haptic steps of `h` with a held contact node.

    Parameters
    ----------
    mesh : Mesh
        The state advanced in place (positions and velocities).
    h : float
        Haptic step [s] (1 ms at 1 kHz).
    method : str
        'symplectic', 'implicit' or 'auto'.
    substeps : int or None
        Explicit sub-steps; None derives them from the frequency bound.
    cg_tol, cg_force_tol, cg_max_iter : float, float, int
        Relative residual, absolute residual as a force [N] and iteration cap of the
        implicit step's CG.
    """

    def __init__(self, mesh, h=1e-3, *, method='auto', substeps=None, cg_tol=1e-6,
                 cg_force_tol=1e-7, cg_max_iter=100):
        if method not in METHODS:
            raise ValueError(f"integrator must be one of {METHODS}, got {method!r}")
        self.mesh = mesh
        self.h = float(h)
        self.cg_tol = float(cg_tol)
        self.cg_force_tol = float(cg_force_tol)
        self.cg_max_iter = int(cg_max_iter)
        self.requested = method
        auto_method, auto_sub = choose_method(mesh, self.h)
        if method == 'auto':
            self.method, self.substeps = auto_method, auto_sub
        elif method == 'symplectic':
            self.method = 'symplectic'
            self.substeps = auto_sub if substeps is None else int(substeps)
        else:
            self.method, self.substeps = 'implicit', 1
        n, e = mesh.n_nodes, mesh.n_edges
        self._force = np.zeros((n, 3))
        self.inc_offsets, self.inc_edges = incidence_csr(n, mesh.edge_nodes)
        self.last_cg_iterations = 0
        if self.method == 'implicit':
            self._a = np.zeros(e)
            self._b = np.zeros((e, 3))
            self._vecs = [np.zeros((n, 3)) for _ in range(7)]

    def step(self, contact=-1, target=None):
        """Advance one haptic step; return the (3,) reaction force on `contact` [N].

        With contact = -1 the mesh moves freely and the returned force is zero.
        """
        m = self.mesh
        if contact >= 0:
            target = np.asarray(target, dtype=np.float64)
            start = m.node_pos[contact].copy()
        else:
            target = start = np.zeros(3)
        if self.method == 'symplectic':
            symplectic_steps(m.node_pos, m.node_vel, m.node_rest, m.node_mass, m.node_kh,
                             m.node_damping, m.edge_nodes, m.edge_rest_length, m.edge_km,
                             self.h, self.substeps, contact, start, target, self._force)
        else:
            dv, rhs, res, z, p, q, diag = self._vecs
            self.last_cg_iterations = implicit_step(
                m.node_pos, m.node_vel, m.node_rest, m.node_mass, m.node_kh, m.node_damping,
                m.edge_nodes, m.edge_rest_length, m.edge_km, self.h, contact, target,
                self.cg_tol, self.cg_force_tol, self.cg_max_iter, self._force, self._a, self._b, dv, rhs, res,
                z, p, q, diag)
        if contact < 0:
            return np.zeros(3)
        return self.reaction(contact)

    def reaction(self, contact):
        """Sum of all spring forces on node `contact` in the current state [N]."""
        m = self.mesh
        return node_spring_force(contact, m.node_pos, m.node_rest, m.node_kh, m.edge_nodes,
                                 m.edge_rest_length, m.edge_km, self.inc_offsets,
                                 self.inc_edges)
