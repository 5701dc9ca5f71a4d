"""The linearised backward-Euler step (Baraff & Witkin 1998) on the active set.

Solves (M + h D + h^2 K) dv = h (f - h K v) for dv (Baraff-Witkin eq. 6 with the damping
Jacobian -D), then v += dv, x += h v. K is matrix-free, per edge a block
K_e = a I + g d d^T (`springs.spring_terms`; a = max(0, c), clamped), plus Kh on the
diagonal. The held point's part of dv is fixed so that it lands on its target, and CG runs
projected on the held nodes (`held.py`); nodes outside the active set stay (dv = 0).
Jacobi-preconditioned CG, warm-started from the previous step's dv, stops when the residual,
an impulse, is below cg_tol |P b| or h cg_force_tol [N s], whichever is larger, so rest
costs nothing.

A stiffening tissue (`laws.py`) steps on its springs' tangent blocks: a mesh spring's
(c, g) from `springs.law_terms`, a home spring's c I + w u u^T (`laws.home_terms`, kept in
work.home for the products). A relaxing tissue's Maxwell arms q enter f as -q, taken at the
step's start (explicit: their time scale tau is seconds, the step a millisecond), and are
advanced after the solve with the step's elastic force (`laws.relax_node`).
"""
import numba as nb
import numpy as np

from hapticsub_ros.core.step import held as hold
from hapticsub_ros.core.laws import home_terms, relax_node
from hapticsub_ros.core.springs import FAST, add_pair, edge_delta, law_terms, \
    stiffness_block


@nb.njit(**FAST)
def _assemble_nodes(model, state, h, work, active):
    """The node terms of one pass: f = -Kh (x - x0) - D v, K v and K dv (home springs'
    part), diag(A) = m + h D + h^2 Kh; a stiffening home spring's block instead of Kh, a
    relaxing node's -q in f."""
    h2 = h * h
    pos, vel, dv = state.node_pos, state.node_vel, state.node_dv
    kh, damping, mass, rest = model.node_kh, model.node_damping, model.node_mass, \
        model.node_rest
    for ii in range(active.size[0]):
        i = active.nodes[ii]
        if model.home_b == 0.0:
            for c in range(3):
                work.force[i, c] = -kh[i] * (pos[i, c] - rest[i, c]) - damping[i] * vel[i, c]
                work.qvec[i, c] = kh[i] * vel[i, c]
                work.zvec[i, c] = kh[i] * dv[i, c]
                work.diag[i, c] = mass[i] + h * damping[i] + h2 * kh[i]
        else:
            _stiffening_home(model, state, h, work, i)
        if model.relax_part > 0.0:
            for c in range(3):
                work.force[i, c] -= state.node_relax[i, c]


@nb.njit(inline='always', **FAST)
def _stiffening_home(model, state, h, work, i):
    """`_assemble_nodes` of node i's stiffening home spring: its block c I + w u u^T
    kept in work.home."""
    pos, vel, dv, rest = state.node_pos, state.node_vel, state.node_dv, model.node_rest
    ux, uy, uz = pos[i, 0] - rest[i, 0], pos[i, 1] - rest[i, 1], pos[i, 2] - rest[i, 2]
    a, w = home_terms(model.home_b, model.node_kh[i], ux, uy, uz)
    home = work.home
    home[i, 0], home[i, 1], home[i, 2], home[i, 3], home[i, 4] = a, w, ux, uy, uz
    uv = w * (ux * vel[i, 0] + uy * vel[i, 1] + uz * vel[i, 2])
    ud = w * (ux * dv[i, 0] + uy * dv[i, 1] + uz * dv[i, 2])
    base = model.node_mass[i] + h * model.node_damping[i]
    for c in range(3):
        u = home[i, 2 + c]
        work.force[i, c] = -a * u - model.node_damping[i] * vel[i, c]
        work.qvec[i, c] = a * vel[i, c] + uv * u
        work.zvec[i, c] = a * dv[i, c] + ud * u
        work.diag[i, c] = base + h * h * (a + w * u * u)


@nb.njit(**FAST)
def _relax(model, state, work, active, h):
    """Advance every active node's Maxwell arm over the step with its elastic force
    f_e = f + D v + q at the step's start (work.force holds f - D v - q)."""
    vel, q, damping = state.node_vel, state.node_relax, model.node_damping
    for ii in range(active.size[0]):
        i = active.nodes[ii]
        relax_node(model, state, i, work.force[i, 0] + damping[i] * vel[i, 0] + q[i, 0],
                   work.force[i, 1] + damping[i] * vel[i, 1] + q[i, 1],
                   work.force[i, 2] + damping[i] * vel[i, 2] + q[i, 2], h)


@nb.njit(**FAST)
def _assemble_edges(model, state, h, work, active):
    """The edge terms of the same pass: per edge with d = x_j - x_i, l = |d|, the force
    coefficient c = Km (1 - r/l) and the block K_e = a I + g d d^T, a = max(0, c),
    g = Km r / l^3 (stored for the products), added into f, K v (qvec), K dv (zvec) and
    diag(A)."""
    h2 = h * h
    pos, vel, dv = state.node_pos, state.node_vel, state.node_dv
    edges = model.edge_nodes
    for ee in range(active.size[1]):
        e = active.edges[ee]
        i, j = edges[e, 0], edges[e, 1]
        dx, dy, dz, l2 = edge_delta(pos, i, j)
        if l2 <= 0.0:
            work.edge_a[e] = 0.0
            work.edge_g[e] = 0.0
            continue
        c, g = law_terms(model.mesh_b, l2, model.edge_rest_length[e], model.edge_km[e])
        a = c if c > 0.0 else 0.0
        work.edge_a[e] = a
        work.edge_g[e] = g
        work.edge_vec[e, 0] = dx
        work.edge_vec[e, 1] = dy
        work.edge_vec[e, 2] = dz
        add_pair(work.force, i, j, c * dx, c * dy, c * dz)
        kx, ky, kz = stiffness_block(a, g, dx, dy, dz, vel, i, j)
        add_pair(work.qvec, i, j, kx, ky, kz)
        kx, ky, kz = stiffness_block(a, g, dx, dy, dz, dv, i, j)
        add_pair(work.zvec, i, j, kx, ky, kz)
        diag = work.diag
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
def _first_residual(model, state, h, work, active, sums):
    """r = b - A dv with b = h (f - h K v), z = diag(A)^-1 r, p = z over the active set;
    sums (3,) = (|b|^2, r . z, r . r) over the nodes not held (the held nodes' share comes
    projected from `held.first_residual`)."""
    h2 = h * h
    dv, mass, damping = state.node_dv, model.node_mass, model.node_damping
    bnorm = rz = rr = 0.0
    for ii in range(active.size[0]):
        i = active.nodes[ii]
        for c in range(3):
            b = h * (work.force[i, c] - h * work.qvec[i, c])
            r = b - (mass[i] + h * damping[i]) * dv[i, c] - h2 * work.zvec[i, c]
            work.res[i, c] = r
            z = r / work.diag[i, c]
            work.zvec[i, c] = z
            work.pvec[i, c] = z
            if work.held_flag[i] == 0:
                bnorm += b * b
                rz += r * z
                rr += r * r
    sums[0], sums[1], sums[2] = bnorm, rz, rr


@nb.njit(**FAST)
def _apply(model, h, work, held, active):
    """qvec = A p with A = M + h D + h^2 K on the active set, projected on the held nodes;
    returns p . A p."""
    h2 = h * h
    p, out = work.pvec, work.qvec
    mass, kh, damping, edges = model.node_mass, model.node_kh, model.node_damping, \
        model.edge_nodes
    for ii in range(active.size[0]):
        i = active.nodes[ii]
        if model.home_b == 0.0:
            diag = mass[i] + h * damping[i] + h2 * kh[i]
            for c in range(3):
                out[i, c] = diag * p[i, c]
        else:   # the home spring's block c I + w u u^T (`_stiffening_home`)
            home = work.home
            diag = mass[i] + h * damping[i] + h2 * home[i, 0]
            up = h2 * home[i, 1] * (home[i, 2] * p[i, 0] + home[i, 3] * p[i, 1]
                                    + home[i, 4] * p[i, 2])
            for c in range(3):
                out[i, c] = diag * p[i, c] + up * home[i, 2 + c]
    for ee in range(active.size[1]):
        e = active.edges[ee]
        i, j = edges[e, 0], edges[e, 1]
        gx, gy, gz = stiffness_block(h2 * work.edge_a[e], h2 * work.edge_g[e],
                                     work.edge_vec[e, 0], work.edge_vec[e, 1],
                                     work.edge_vec[e, 2], p, i, j)
        add_pair(out, i, j, gx, gy, gz)
    hold.project(out, held)
    dot = 0.0
    for ii in range(active.size[0]):
        i = active.nodes[ii]
        for c in range(3):
            dot += p[i, c] * out[i, c]
    return dot


@nb.njit(**FAST)
def _cg_update(state, work, active, alpha):
    """dv += alpha p, r -= alpha A p, z = diag(A)^-1 r; returns (r . z, r . r)."""
    dv = state.node_dv
    rz = rr = 0.0
    for ii in range(active.size[0]):
        i = active.nodes[ii]
        for c in range(3):
            dv[i, c] += alpha * work.pvec[i, c]
            r = work.res[i, c] - alpha * work.qvec[i, c]
            work.res[i, c] = r
            z = r / work.diag[i, c]
            work.zvec[i, c] = z
            rz += r * z
            rr += r * r
    return rz, rr


@nb.njit(**FAST)
def _new_direction(work, active, beta):
    """p = z + beta p."""
    for ii in range(active.size[0]):
        i = active.nodes[ii]
        for c in range(3):
            work.pvec[i, c] = work.zvec[i, c] + beta * work.pvec[i, c]


@nb.njit(**FAST)
def _advance(state, h, active):
    """v += dv, x += h v on the active set."""
    pos, vel, dv = state.node_pos, state.node_vel, state.node_dv
    for ii in range(active.size[0]):
        i = active.nodes[ii]
        for c in range(3):
            vel[i, c] += dv[i, c]
            pos[i, c] += h * vel[i, c]


@nb.njit(**FAST)
def implicit_step(model, state, held, settings, work, active):
    """One linearised backward-Euler step of settings.h [s] (see the module docstring);
    `state` advanced in place, its node_dv the next step's warm start. Returns the CG
    iterations."""
    h = settings.h
    hold.mark(work.held_flag, held, 1)
    hold.fix_dv(state, held, h)
    _assemble_nodes(model, state, h, work, active)
    _assemble_edges(model, state, h, work, active)
    sums = work.sums
    _first_residual(model, state, h, work, active, sums)
    hold.first_residual(work, held, h, sums)
    bnorm, rz, rr = sums[0], sums[1], sums[2]
    threshold = max(settings.cg_tol * np.sqrt(bnorm), h * settings.cg_force_tol)
    it = 0
    while it < settings.cg_max_iter and np.sqrt(rr) > threshold and rz > 0.0:
        pq = _apply(model, h, work, held, active)
        if pq <= 0.0:
            break
        alpha = rz / pq
        rz_new, rr = _cg_update(state, work, active, alpha)
        rz_new += hold.precondition(work, held)
        beta = rz_new / rz
        rz = rz_new
        _new_direction(work, active, beta)
        it += 1
    if model.relax_part > 0.0:
        _relax(model, state, work, active, h)
    _advance(state, h, active)
    hold.snap(state.node_pos, held)
    hold.mark(work.held_flag, held, 0)
    return it


@nb.njit(**FAST)
def implicit_hold(model, state, held, settings, work, active):
    """`implicit_step`, then the held set's reaction: (reaction (3,) [N], CG iterations)."""
    it = implicit_step(model, state, held, settings, work, active)
    return hold.reaction(model, state, held), it
