"""Time integration of the mass-spring model with a held contact node.

- `symplectic`: semi-implicit Euler in `n_sub` sub-steps, damping taken implicitly per node
  (v <- (v + h f/m) / (1 + h D/m)), so damping never limits the step.
- `implicit`: linearised backward Euler (Baraff & Witkin 1998), one Newton step solved by
  Jacobi-preconditioned conjugate gradients, matrix-free with per-edge stiffness blocks
  K_e = a I + g d d^T (`springs.spring_terms`, clamped: a = max(0, c)), warm-started from
  the previous step.
- `auto`: from a bound on the highest natural frequency, symplectic sub-steps when few
  suffice, the implicit step otherwise (`choose_method`).

The contacted node C is held at its prescribed position (a Dirichlet condition). The step
returns the reaction force: the sum of all spring forces on C, its home spring included
(`springs.node_spring_force`).
"""
import math

import numba as nb
import numpy as np

from hapticsub_ros.core.errors import InputError
from hapticsub_ros.core.fullstep import FullStep
from hapticsub_ros.core.springs import FAST, JIT, add_pair, edge_delta, incidence_csr, \
    node_spring_force, spring_pull, spring_terms, stiffness_block

METHODS = ('symplectic', 'implicit', 'auto')
# Smallest mesh a Stepper with `threads` steps on the whole-mesh implicit path. Two threads
# against one on that path: 1.3x at 10242 nodes, 1.8x at 40962, nothing at 2562, lost at
# 642; against the one-thread kernel 1.8x and 2.3x (docs/benchmarks/scaling.md). On a
# loaded host they were slower than one (session 6, the former node-parallel path), hence
# opt-in.
FULL_MIN_NODES = 5000
_NO_NODES = np.zeros(0, dtype=np.int64)
_ONE = np.ones(1)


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
def update_active(pos, rest, vel, h, tol, held, rings, offsets, adjacent, inc_offsets,
                  inc_edges, edges, mark, gen, nodes, n_nodes, elist):
    """Refresh the active set: the nodes that move, and `rings` rings around them.

    A node moves when a displacement or a one-step travel h |v| component exceeds `tol` [m];
    the held nodes (`held`: the contact) always move. A node outside the set has (up to
    `tol`) no displacement and no neighbour that moves, so its spring forces are zero:
    leaving it out of the step is what a sleeping body is in a rigid-body engine. Nodes
    leaving the set are frozen where they are (velocity, warm start and search direction
    zeroed). `mark[i] == gen` flags membership; returns (generation, node count, edge count); nodes[:n] and elist[:m] hold
    the set and the edges touching it.
    """
    new_gen = gen + 1
    count = 0
    for ii in range(n_nodes):
        i = nodes[ii]
        moving = False
        for k in range(held.shape[0]):
            if i == held[k]:
                moving = True
        for c in range(3):
            if abs(pos[i, c] - rest[i, c]) > tol or h * abs(vel[i, c]) > tol:
                moving = True
        if moving and mark[i] != new_gen:
            mark[i] = new_gen
            nodes[count] = i
            count += 1
    for k in range(held.shape[0]):
        if mark[held[k]] != new_gen:
            mark[held[k]] = new_gen
            nodes[count] = held[k]
            count += 1
    lo = 0
    for _ in range(rings):
        hi = count
        for ii in range(lo, hi):
            i = nodes[ii]
            for k in range(offsets[i], offsets[i + 1]):
                j = adjacent[k]
                if mark[j] != new_gen:
                    mark[j] = new_gen
                    nodes[count] = j
                    count += 1
        lo = hi
    n_edges = 0
    for ii in range(count):
        i = nodes[ii]
        for k in range(inc_offsets[i], inc_offsets[i + 1]):
            e = inc_edges[k]
            other = edges[e, 1] if edges[e, 0] == i else edges[e, 0]
            if mark[other] != new_gen or i < other:
                elist[n_edges] = e
                n_edges += 1
    return new_gen, count, n_edges


@nb.njit(**JIT)
def freeze_inactive(mark, gen, old_nodes, n_old, vel, dv, pvec):
    """Zero velocity, warm start and search direction of nodes that left the set."""
    for ii in range(n_old):
        i = old_nodes[ii]
        if mark[i] != gen:
            for c in range(3):
                vel[i, c] = 0.0
                dv[i, c] = 0.0
                pvec[i, c] = 0.0


@nb.njit(**FAST)
def symplectic_steps(pos, vel, rest, mass, kh, damping, edges, rest_len, km, h, n_sub,
                     held, wt, target, force, nodes, n_nodes, elist, n_edges, damped):
    """Advance `n_sub` semi-implicit Euler sub-steps of h / n_sub [s], in place.

    Only the active nodes nodes[:n_nodes] move, under the edges elist[:n_edges]. The held
    point y = sum_k wt[k] x[held[k]] (`Stepper.step_point`; one node of weight 1: the
    contact node; none: free) moves linearly from where it is to `target`: a held node is set
    there, several get the mass-weighted correction that puts y there (a position
    projection, the velocity changed with it).
    """
    hs = h / n_sub
    contact = held[0] if held.shape[0] == 1 else -1
    start = np.empty(3)
    held_point(pos, held, wt, start)
    for s in range(n_sub):
        for ii in range(n_nodes):
            i = nodes[ii]
            for d in range(3):
                force[i, d] = -kh[i] * (pos[i, d] - rest[i, d])
        for ee in range(n_edges):
            e = elist[ee]
            i, j = edges[e, 0], edges[e, 1]
            fx, fy, fz = spring_pull(pos, i, j, rest_len[e], km[e])
            add_pair(force, i, j, fx, fy, fz)
        for ii in range(n_nodes):
            i = nodes[ii]
            inv_m = 1.0 / mass[i]
            shrink = 1.0 / (1.0 + hs * damping[i] * inv_m) if damped else 1.0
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
        elif held.shape[0] > 1:
            _hold_point(pos, vel, mass, held, wt, start, target, (s + 1.0) / n_sub, hs)


@nb.njit(**FAST)
def held_point(y, held, wt, out):
    """out = sum_k wt[k] y[held[k]] (3,)."""
    for d in range(3):
        out[d] = 0.0
    for k in range(held.shape[0]):
        for d in range(3):
            out[d] += wt[k] * y[held[k], d]


@nb.njit(**JIT)
def held_goal(rest, held, weights, offset, wt, target):
    """wt = weights / |weights| (one node: 1) and the held point's goal target = sum_k wt_k
    x0_k + offset (one node: x0 + offset, as `Stepper.step` is given it)."""
    if held.shape[0] == 1:
        wt[0] = 1.0
        for d in range(3):
            target[d] = rest[held[0], d] + offset[d]
        return
    norm = 0.0
    for k in range(held.shape[0]):
        norm += weights[k] * weights[k]
    norm = np.sqrt(norm)
    for k in range(held.shape[0]):
        wt[k] = weights[k] / norm
    held_point(rest, held, wt, target)
    for d in range(3):
        target[d] += offset[d]


@nb.njit(**JIT)
def held_reaction(held, wt, pos, rest, kh, edges, rest_len, km, inc_offsets, inc_edges):
    """sum_k wt[k] f_k, f_k all spring forces on node held[k] (`node_spring_force`)."""
    out = np.zeros(3)
    for k in range(held.shape[0]):
        f = node_spring_force(held[k], pos, rest, kh, edges, rest_len, km, inc_offsets,
                              inc_edges)
        for d in range(3):
            out[d] += wt[k] * f[d]
    return out


@nb.njit(**FAST)
def _hold_point(pos, vel, mass, held, wt, start, target, t, hs):
    """Put the held point at start + (target - start) t by the smallest mass-weighted move
    of its nodes (x_k += wt_k / m_k * delta / sum wt^2 / m), their velocities with it."""
    y = np.empty(3)
    held_point(pos, held, wt, y)
    denom = 0.0
    for k in range(held.shape[0]):
        denom += wt[k] * wt[k] / mass[held[k]]
    for d in range(3):
        delta = start[d] + (target[d] - start[d]) * t - y[d]
        for k in range(held.shape[0]):
            move = wt[k] / mass[held[k]] * delta / denom
            pos[held[k], d] += move
            vel[held[k], d] += move / hs


@nb.njit(**FAST)
def _assemble(pos, vel, rest, mass, kh, damping, edges, rest_len, km, h, dv,
              force, coef_a, coef_g, edge_vec, kv, kdv, diag, nodes, n_nodes, elist, n_edges):
    """One pass over the active set: forces f, stiffness terms, K v, K dv, diag(A).

    Per edge with d = x_j - x_i, l = |d|: the force coefficient Km (1 - r/l), and the
    stiffness block K_e = a I + g d d^T with a = max(0, Km (1 - r/l)) (clamped, Baraff-Witkin)
    and g = Km r / l^3, so that K_e y = a y + g (d . y) d needs no second square root.
    """
    h2 = h * h
    for ii in range(n_nodes):
        i = nodes[ii]
        for c in range(3):
            force[i, c] = -kh[i] * (pos[i, c] - rest[i, c]) - damping[i] * vel[i, c]
            kv[i, c] = kh[i] * vel[i, c]
            kdv[i, c] = kh[i] * dv[i, c]
            diag[i, c] = mass[i] + h * damping[i] + h2 * kh[i]
    for ee in range(n_edges):
        e = elist[ee]
        i, j = edges[e, 0], edges[e, 1]
        dx, dy, dz, l2 = edge_delta(pos, i, j)
        if l2 <= 0.0:
            coef_a[e] = 0.0
            coef_g[e] = 0.0
            continue
        c, g = spring_terms(l2, rest_len[e], km[e])
        a = c if c > 0.0 else 0.0
        coef_a[e] = a
        coef_g[e] = g
        edge_vec[e, 0] = dx
        edge_vec[e, 1] = dy
        edge_vec[e, 2] = dz
        add_pair(force, i, j, c * dx, c * dy, c * dz)
        # K_e applied to (y_i - y_j) for y = v and y = dv.
        kx, ky, kz = stiffness_block(a, g, dx, dy, dz, vel, i, j)
        add_pair(kv, i, j, kx, ky, kz)
        kx, ky, kz = stiffness_block(a, g, dx, dy, dz, dv, i, j)
        add_pair(kdv, i, j, kx, ky, kz)
        w = h2 * (a + g * dx * dx)
        diag[i, 0] += w
        diag[j, 0] += w
        w = h2 * (a + g * dy * dy)
        diag[i, 1] += w
        diag[j, 1] += w
        w = h2 * (a + g * dz * dz)
        diag[i, 2] += w
        diag[j, 2] += w


@nb.njit(**FAST)
def _project(y, held, wt):
    """y <- P y on the held nodes, P = I - wt wt^T per component (|wt| = 1): what is left
    once the held point's part is taken out."""
    for d in range(3):
        t = 0.0
        for k in range(held.shape[0]):
            t += wt[k] * y[held[k], d]
        for k in range(held.shape[0]):
            y[held[k], d] -= wt[k] * t


@nb.njit(**FAST)
def _precondition_held(res, zvec, diag, held, wt):
    """z = P diag(A)^-1 r on the held nodes (the projected Jacobi preconditioner); returns
    the change this makes to r . z."""
    change = 0.0
    for k in range(held.shape[0]):
        i = held[k]
        for c in range(3):
            zvec[i, c] = res[i, c] / diag[i, c]
            change -= res[i, c] * zvec[i, c]
    _project(zvec, held, wt)
    for k in range(held.shape[0]):
        i = held[k]
        for c in range(3):
            change += res[i, c] * zvec[i, c]
    return change


@nb.njit(**FAST)
def _apply(p, mass, kh, damping, h, edges, coef_a, coef_g, edge_vec, contact, held, wt, out,
           nodes, n_nodes, elist, n_edges):
    """out = A p with A = M + h D + h^2 K on the active set (contact row zeroed, several held
    nodes' rows projected); p . out."""
    h2 = h * h
    for ii in range(n_nodes):
        i = nodes[ii]
        diag = mass[i] + h * damping[i] + h2 * kh[i]
        for c in range(3):
            out[i, c] = diag * p[i, c]
    for ee in range(n_edges):
        e = elist[ee]
        i, j = edges[e, 0], edges[e, 1]
        gx, gy, gz = stiffness_block(h2 * coef_a[e], h2 * coef_g[e], edge_vec[e, 0],
                                     edge_vec[e, 1], edge_vec[e, 2], p, i, j)
        add_pair(out, i, j, gx, gy, gz)
    if contact >= 0:
        for c in range(3):
            out[contact, c] = 0.0
    elif held.shape[0] > 1:
        _project(out, held, wt)
    dot = 0.0
    for ii in range(n_nodes):
        i = nodes[ii]
        for c in range(3):
            dot += p[i, c] * out[i, c]
    return dot


@nb.njit(**FAST)
def implicit_step(pos, vel, rest, mass, kh, damping, edges, rest_len, km, h, held, wt, target,
                  tol, force_tol, max_iter, force, coef_a, coef_g, edge_vec, dv, res, zvec,
                  pvec, qvec, diag, nodes, n_nodes, elist, n_edges):
    """One linearised backward-Euler step of h [s] on the active set; returns CG iterations.

    Solves (M + h D + h^2 K) dv = h (f - h K v) for dv (Baraff-Witkin eq. 6 with the
    damping Jacobian -D), the contact node's dv fixed so that it lands on `target`, nodes
    outside the set held (dv = 0); then v += dv, x += h v. `dv` holds the previous solution
    on entry (warm start). Jacobi-preconditioned CG stops when the residual, an impulse, is
    below tol |rhs| or h * force_tol [N s], whichever is larger, so rest costs nothing.

    One node in `held` is held at `target`; several (`Stepper.step_point`) hold y = sum_k
    wt[k] x[held[k]] (|wt| = 1) there: dv starts with y's part fixed, and CG runs projected
    (P = I - wt wt^T on the held nodes).
    """
    h2 = h * h
    contact = held[0] if held.shape[0] == 1 else -1
    several = held.shape[0] > 1
    _fix_held_dv(pos, vel, dv, h, contact, held, wt, target)
    # force <- f, qvec <- K v, zvec <- K dv, in one pass.
    _assemble(pos, vel, rest, mass, kh, damping, edges, rest_len, km, h, dv, force, coef_a,
              coef_g, edge_vec, qvec, zvec, diag, nodes, n_nodes, elist, n_edges)
    bnorm = 0.0
    rz = 0.0
    rr = 0.0
    for ii in range(n_nodes):
        i = nodes[ii]
        for c in range(3):
            b = h * (force[i, c] - h * qvec[i, c])
            r = b - (mass[i] + h * damping[i]) * dv[i, c] - h2 * zvec[i, c]
            if i == contact:
                b = 0.0
                r = 0.0
            bnorm += b * b
            res[i, c] = r
            z = r / diag[i, c]
            zvec[i, c] = z
            pvec[i, c] = z
            rz += r * z
            rr += r * r
    if several:
        rz, rr = _restart_held(res, zvec, pvec, diag, held, wt, nodes, n_nodes)
    threshold = max(tol * np.sqrt(bnorm), h * force_tol)
    it = 0
    while it < max_iter and np.sqrt(rr) > threshold and rz > 0.0:
        pq = _apply(pvec, mass, kh, damping, h, edges, coef_a, coef_g, edge_vec, contact, held,
                    wt, qvec, nodes, n_nodes, elist, n_edges)
        if pq <= 0.0:
            break
        alpha = rz / pq
        rz_new = 0.0
        rr = 0.0
        for ii in range(n_nodes):
            i = nodes[ii]
            for c in range(3):
                dv[i, c] += alpha * pvec[i, c]
                r = res[i, c] - alpha * qvec[i, c]
                res[i, c] = r
                z = r / diag[i, c]
                zvec[i, c] = z
                rz_new += r * z
                rr += r * r
        if several:
            rz_new += _precondition_held(res, zvec, diag, held, wt)
        beta = rz_new / rz
        rz = rz_new
        for ii in range(n_nodes):
            i = nodes[ii]
            for c in range(3):
                pvec[i, c] = zvec[i, c] + beta * pvec[i, c]
        it += 1
    for ii in range(n_nodes):
        i = nodes[ii]
        for c in range(3):
            vel[i, c] += dv[i, c]
            pos[i, c] += h * vel[i, c]
    _snap_held(pos, contact, held, wt, target)
    return it


@nb.njit(**FAST)
def _snap_held(pos, contact, held, wt, target):
    """The held node exactly on `target`; several: the round-off left taken out of y."""
    if contact >= 0:
        for c in range(3):
            pos[contact, c] = target[c]
    elif held.shape[0] > 1:
        y = np.empty(3)
        held_point(pos, held, wt, y)
        for k in range(held.shape[0]):
            for c in range(3):
                pos[held[k], c] += wt[k] * (target[c] - y[c])


@nb.njit(**FAST)
def _fix_held_dv(pos, vel, dv, h, contact, held, wt, target):
    """The warm start dv with the held node's (or the held point y's) part set so that it
    lands on `target`: dv_k += wt_k ((target - y) / h - y(v) - y(dv)) (|wt| = 1)."""
    if contact >= 0:
        for c in range(3):
            dv[contact, c] = (target[c] - pos[contact, c]) / h - vel[contact, c]
        return
    if held.shape[0] < 2:
        return
    y, yv, yd = np.empty(3), np.empty(3), np.empty(3)
    held_point(pos, held, wt, y)
    held_point(vel, held, wt, yv)
    held_point(dv, held, wt, yd)
    for k in range(held.shape[0]):
        for c in range(3):
            dv[held[k], c] += wt[k] * ((target[c] - y[c]) / h - yv[c] - yd[c])


@nb.njit(**FAST)
def _restart_held(res, zvec, pvec, diag, held, wt, nodes, n_nodes):
    """The first residual, preconditioned residual and direction projected on the held
    nodes; returns (r . z, r . r)."""
    _project(res, held, wt)
    _precondition_held(res, zvec, diag, held, wt)
    rz = 0.0
    rr = 0.0
    for ii in range(n_nodes):
        i = nodes[ii]
        for c in range(3):
            pvec[i, c] = zvec[i, c]
            rz += res[i, c] * zvec[i, c]
            rr += res[i, c] * res[i, c]
    return rz, rr


def stable_substeps(mesh, h, *, safety=0.8):
    """Semi-implicit Euler sub-steps for a stable step of h [s].

    Stable for h_sub * omega_max < 2; with `safety` that is n_sub = ceil(h omega_max /
    (2 safety)) (damping is integrated implicitly and sets no limit).
    """
    omega = omega_max_bound(mesh.node_mass, mesh.node_kh, mesh.edge_nodes, mesh.edge_km)
    return max(1, math.ceil(h * omega / (2.0 * safety)))


def choose_method(mesh, h, *, safety=0.8, max_substeps=4):
    """Pick ('symplectic', n_sub) or ('implicit', 1) so that a step of h [s] is stable.

    Sub-steps as `stable_substeps`; past `max_substeps` the implicit step is cheaper (one
    implicit step with two CG iterations cost about four sub-steps in
    benchmarks/bench_core.py).
    """
    n_sub = stable_substeps(mesh, h, safety=safety)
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
    active_tol : float or None
        Sleeping threshold [m]: nodes whose displacement and one-step travel stay below it,
        and whose neighbours do too, are left out of the step (see `update_active`). None
        steps every node every time (the reference); 0 leaves out only nodes exactly at rest.
    threads : int or None
        Opt-in: numba threads for the whole-mesh implicit path (`fullstep.FullStep`), taken
        while every node is in the step on meshes of at least `full_min_nodes` nodes
        (FULL_MIN_NODES), with the implicit method and at most one node held (`step`; a
        point held between nodes by `step_point` steps with the kernel). None (the
        default) always steps with the one-thread active-set kernel. The two paths agree to
        round-off; with threads the last bits depend on their number. Threads share the
        cores with the rest of the machine: on a loaded host two threads were slower than
        one.
    """

    def __init__(self, mesh, h=1e-3, *, method='auto', substeps=None, cg_tol=1e-6,
                 cg_force_tol=1e-7, cg_max_iter=100, active_tol=None, threads=None):
        if method not in METHODS:
            raise InputError(f"integrator must be one of {METHODS}, got {method!r}")
        self.mesh = mesh
        self.h = float(h)
        self.cg_tol = float(cg_tol)
        self.cg_force_tol = float(cg_force_tol)
        self.cg_max_iter = int(cg_max_iter)
        self.requested = method
        if method == 'auto':
            self.method, self.substeps = choose_method(mesh, self.h)
        elif method == 'symplectic':
            self.method = 'symplectic'
            self.substeps = stable_substeps(mesh, self.h) if substeps is None \
                else int(substeps)
        else:
            self.method, self.substeps = 'implicit', 1
        n, e = mesh.n_nodes, mesh.n_edges
        # No damping term at all when D = 0 (issue 8: leave out what is not needed).
        self.damped = bool(np.any(mesh.node_damping))
        self._force = np.zeros((n, 3))
        self.inc_offsets, self.inc_edges = incidence_csr(n, mesh.edge_nodes)
        self.last_cg_iterations = 0
        self.active_tol = active_tol
        self._nodes = np.arange(n, dtype=np.int32)
        self._elist = np.arange(e, dtype=np.int32)
        self.n_active, self.n_active_edges = n, e
        if active_tol is not None:
            self._offsets, self._adjacent = mesh.neighbours()
            self._mark = np.zeros(n, dtype=np.int64)
            self._gen = 0
            self._old = np.zeros(n, dtype=np.int32)
        # The whole-mesh implicit path (fullstep.py), opted into with `threads` and built on
        # its first use: taken while every node is in the step, from full_min_nodes nodes.
        if threads is not None and not 1 <= int(threads) <= nb.config.NUMBA_NUM_THREADS:
            raise InputError(f'threads must be 1-{nb.config.NUMBA_NUM_THREADS} '
                             f'(NUMBA_NUM_THREADS) or None, got {threads!r}')
        self.threads = None if threads is None else int(threads)
        self.full_min_nodes = FULL_MIN_NODES
        self._full = None
        if self.method == 'implicit':
            self._a = np.zeros(e)
            self._g = np.zeros(e)
            self._d = np.zeros((e, 3))
            self._vecs = [np.zeros((n, 3)) for _ in range(6)]

    def wake_all(self):
        """Put every node back in the active set (after the state was changed outside)."""
        n = self.mesh.n_nodes
        self._nodes[:] = np.arange(n, dtype=np.int32)
        self.n_active = n
        if self.active_tol is not None:
            self._refresh(_NO_NODES)

    def _refresh(self, held):
        m = self.mesh
        n_old = self.n_active
        self._old[:n_old] = self._nodes[:n_old]
        # A symplectic sub-step moves a disturbance one ring; the implicit solve couples all
        # nodes but its reach decays geometrically per ring: three rings keep the step within
        # ~1e-9 of the full solve at contact onset (test_integrators).
        rings = self.substeps if self.method == 'symplectic' else 3
        self._gen, self.n_active, self.n_active_edges = update_active(
            m.node_pos, m.node_rest, m.node_vel, self.h, self.active_tol, held, rings,
            self._offsets, self._adjacent, self.inc_offsets, self.inc_edges, m.edge_nodes,
            self._mark, self._gen, self._nodes, n_old, self._elist)
        # The symplectic path keeps no warm start: its force buffer stands in (harmless).
        dv = self._vecs[0] if self.method == 'implicit' else self._force
        p = self._vecs[3] if self.method == 'implicit' else self._force
        freeze_inactive(self._mark, self._gen, self._old, n_old, m.node_vel, dv, p)

    def step(self, contact=-1, target=None):
        """Advance one haptic step; return the (3,) reaction force on `contact` [N].

        With contact = -1 the mesh moves freely and the returned force is zero.
        """
        if contact >= 0:
            target = np.asarray(target, dtype=np.float64)
            held = np.array([contact], dtype=np.int64)
        else:
            target, held = np.zeros(3), _NO_NODES
        self._advance(held, _ONE, target)
        if contact < 0:
            return np.zeros(3)
        return self.reaction(contact)

    def step_point(self, nodes, weights, offset):
        """Advance one haptic step holding a point between nodes (issue 17): the nodes'
        weighted displacement sum_k w_k (x_k - x0_k), w = weights / |weights|, at `offset`
        (3,) [m]. Returns the reaction sum_k w_k f_k [N] (f_k: all spring forces on node k).

        One node of weight 1 is `step(node, x0 + offset)`, bit for bit. With barycentric
        weights of a point in a triangle the point's dimple moves with it; normalised by
        |weights| the three nodes share the press so that a tissue whose nodes stand on
        their home springs takes the same force at a node and between nodes (point_contact.py).
        """
        held = np.asarray(nodes, dtype=np.int64)
        w = np.empty(len(held))
        target = np.empty(3)
        held_goal(self.mesh.node_rest, held, np.asarray(weights, dtype=np.float64),
                  np.asarray(offset, dtype=np.float64), w, target)
        self._advance(held, w, target)
        return self.reaction_point(held, w)

    def _advance(self, held, wt, target):
        m = self.mesh
        if self.active_tol is not None:
            self._refresh(held)
        if self.method == 'symplectic':
            symplectic_steps(m.node_pos, m.node_vel, m.node_rest, m.node_mass, m.node_kh,
                             m.node_damping, m.edge_nodes, m.edge_rest_length, m.edge_km,
                             self.h, self.substeps, held, wt, target, self._force,
                             self._nodes, self.n_active, self._elist, self.n_active_edges,
                             self.damped)
        elif self.threads is not None and self.n_active == m.n_nodes and \
                m.n_nodes >= self.full_min_nodes and len(held) <= 1:
            self.last_cg_iterations = self._full_step(held[0] if len(held) else -1, target)
        else:
            dv, res, z, p, q, diag = self._vecs
            self.last_cg_iterations = implicit_step(
                m.node_pos, m.node_vel, m.node_rest, m.node_mass, m.node_kh, m.node_damping,
                m.edge_nodes, m.edge_rest_length, m.edge_km, self.h, held, wt, target,
                self.cg_tol, self.cg_force_tol, self.cg_max_iter, self._force, self._a,
                self._g, self._d, dv, res, z, p, q, diag, self._nodes, self.n_active,
                self._elist, self.n_active_edges)

    def _full_step(self, contact, target):
        """The implicit step on every node, a slab of the mesh a thread (`fullstep.FullStep`)."""
        if self._full is None:
            self._full = FullStep(self.mesh, self.threads)
        ambient = nb.get_num_threads()
        if ambient != self.threads:   # numba's setting is the calling thread's own
            nb.set_num_threads(self.threads)
        try:
            return self._full.step(self.mesh, self.h, contact, target, self.cg_tol,
                                   self.cg_force_tol, self.cg_max_iter, self._vecs[0])
        finally:
            if ambient != self.threads:
                nb.set_num_threads(ambient)

    def reaction_point(self, nodes, weights):
        """sum_k weights[k] f_k over `nodes`, f_k all spring forces on node k [N]: the
        reaction of a held point (`step_point`; weights already normalised)."""
        m = self.mesh
        return held_reaction(nodes, weights, m.node_pos, m.node_rest, m.node_kh, m.edge_nodes,
                             m.edge_rest_length, m.edge_km, self.inc_offsets, self.inc_edges)

    def reaction(self, contact):
        """Sum of all spring forces on node `contact` in the current state [N]."""
        m = self.mesh
        return node_spring_force(contact, m.node_pos, m.node_rest, m.node_kh, m.edge_nodes,
                                 m.edge_rest_length, m.edge_km, self.inc_offsets,
                                 self.inc_edges)
