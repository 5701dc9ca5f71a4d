"""Semi-implicit (symplectic) Euler in sub-steps, and the bound that sizes them.

Each sub-step of h / n: f = -Kh (x - x0) + mesh springs; v <- (v + hs f / m) / (1 + hs D / m)
(damping taken implicitly per node, so that it never limits the step); x += hs v. The held
point moves linearly from where it is to its target over the step, by a mass-weighted
position projection after each sub-step (`held.move_point`). Stable for hs omega_max < 2.
A stiffening tissue's springs follow `laws.py`; a relaxing tissue's nodes feel f - q, and
each sub-step advances their Maxwell arms q with the f it computed (`laws.relax_node`).
"""
import math

import numba as nb
import numpy as np

from hapticsub_ros.core.step import held as hold
from hapticsub_ros.core.laws import relax_node
from hapticsub_ros.core.springs import FAST, JIT, add_pair, edge_delta, home_pull, mesh_pull


@nb.njit(**JIT)
def _add_mesh_rows(model, reach, row):
    """row_i += 2 sum_j Km_ij over node i's edges, a stiffening tissue's Km at its tangent
    at a stretch of `reach` [m], Km e^(b_m reach / r) (the Gershgorin rows' mesh part)."""
    edges, km = model.edge_nodes, model.edge_km
    for e in range(edges.shape[0]):
        k = km[e] if model.mesh_b == 0.0 else \
            km[e] * np.exp(model.mesh_b * reach / model.edge_rest_length[e])
        row[edges[e, 0]] += 2.0 * k
        row[edges[e, 1]] += 2.0 * k


@nb.njit(**JIT)
def omega_max_bound(model, reach=0.0):
    """Upper bound on the highest natural frequency sqrt(lambda_max(M^-1 K)) [rad/s].

    Block Gershgorin on M^-1 K: every edge block has norm <= Km while l >= r/2, so
    lambda_max <= max_i (Kh_i + 2 sum_j Km_ij) / m_i. A stiffening tissue's constants are
    taken at their tangents at displacement `reach` [m] (a mesh spring stretched by as
    much): Kh e^(b_h reach), Km e^(b_m reach / r) (`laws.py`; the transverse stiffness of
    a convex law is below its tangent).
    """
    row = model.node_kh.copy()
    if model.home_b != 0.0:
        row *= np.exp(model.home_b * reach)
    _add_mesh_rows(model, reach, row)
    worst = 0.0
    for i in range(model.node_mass.shape[0]):
        w = row[i] / model.node_mass[i]
        if w > worst:
            worst = w
    return np.sqrt(worst)


@nb.njit(**JIT)
def omega_parts(model):
    """(max_i Kh_i / m_i, max_i 2 sum_j Km_ij / m_i) [rad^2/s^2]: the home and mesh springs'
    shares of `omega_max_bound`'s Gershgorin rows, taken apart so that a stiffening
    tissue's tangent factors can scale each (their sum bounds omega_max^2)."""
    row = np.zeros(model.node_mass.shape[0])
    _add_mesh_rows(model, 0.0, row)
    home = mesh = 0.0
    for i in range(row.shape[0]):
        home = max(home, model.node_kh[i] / model.node_mass[i])
        mesh = max(mesh, row[i] / model.node_mass[i])
    return home, mesh


SAFETY = 0.8    # h_sub omega_max <= 2 SAFETY
# The most sub-steps a stiffening tissue's state may ask for in one step (64: 4 ms of
# sub-steps at 60 us each on the default scene, a haptic step lost already). Beyond, the
# step is unstable and the divergence guard resets the tissue (core/step/guard.py): a tissue
# pressed that far past what its table covers is in no state to be felt.
MAX_SUBSTEPS = 64


@nb.njit(**FAST)
def adapted_substeps(model, state, settings, active):
    """The sub-steps of this step (at least settings.substeps, those chosen at the stability
    reach): where the settings carry the frequency bounds of a stiffening tissue, those its
    springs' tangents need where this step can go, home factor e^(b_h max |u|), mesh
    e^(b_m max |e|) over the active set (`laws.py`), the displacement and strain of the
    step's start plus the travel at its speed, omega^2 <= f_h omega_home2 + f_m
    omega_mesh2. So a press beyond the reach stays stable: the deeper, the more sub-steps.
    (The floor keeps the step length constant within the reach: semi-implicit Euler is
    symplectic only at a fixed step.)"""
    n_sub = settings.substeps
    if settings.omega_home2 == 0.0 and settings.omega_mesh2 == 0.0:
        return n_sub
    pos, vel, rest, edges = state.node_pos, state.node_vel, model.node_rest, model.edge_nodes
    s2 = v2 = 0.0
    for ii in range(active.size[0]):
        i = active.nodes[ii]
        u = (pos[i, 0] - rest[i, 0]) ** 2 + (pos[i, 1] - rest[i, 1]) ** 2 + \
            (pos[i, 2] - rest[i, 2]) ** 2
        s2 = max(s2, u)
        v2 = max(v2, vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2)
    # Within the step a node travels up to its speed times h (and twice that stretches an
    # edge): the tangents are taken where the step can reach, not only where it starts.
    travel = np.sqrt(v2) * settings.h
    low = high = 1.0     # the extremes of (l / r)^2
    shortest = np.inf
    if model.mesh_b != 0.0:
        for ee in range(active.size[1]):
            e = active.edges[ee]
            _dx, _dy, _dz, l2 = edge_delta(pos, edges[e, 0], edges[e, 1])
            r = model.edge_rest_length[e]
            low, high, shortest = min(low, l2 / (r * r)), max(high, l2 / (r * r)), min(shortest, r)
    strain = max(np.sqrt(high) - 1.0, 1.0 - np.sqrt(low))
    if model.mesh_b != 0.0:
        strain += 2.0 * travel / shortest
    w2 = np.exp(model.home_b * (np.sqrt(s2) + travel)) * settings.omega_home2 + \
        np.exp(model.mesh_b * strain) * settings.omega_mesh2
    need = settings.h * np.sqrt(w2) / (2.0 * SAFETY)
    if not need <= MAX_SUBSTEPS:     # NaN and inf too: never an int of them
        need = MAX_SUBSTEPS
    return max(n_sub, int(np.ceil(need)))


def stable_substeps(model, h, *, safety=0.8, reach=0.0):
    """Semi-implicit Euler sub-steps for a stable step of h [s] on a `model.TissueModel`
    (a stiffening one's at displacement `reach` [m], `omega_max_bound`).

    Stable for h_sub * omega_max < 2; with `safety` that is n_sub = ceil(h omega_max /
    (2 safety)) (damping is integrated implicitly and sets no limit).
    """
    return max(1, math.ceil(h * omega_max_bound(model, float(reach)) / (2.0 * safety)))


@nb.njit(**FAST)
def symplectic_steps(model, state, held, settings, work, active):
    """Advance settings.substeps semi-implicit Euler sub-steps of h / substeps [s] in
    place, a stiffening tissue's as many as its state needs (`adapted_substeps`; see the
    module docstring); work.force is the force buffer. One loop nest (the step's cost is a
    few microseconds: calls between kernels would show)."""
    n_sub = adapted_substeps(model, state, settings, active)
    hs = settings.h / n_sub
    pos, vel, rest, mass = state.node_pos, state.node_vel, model.node_rest, model.node_mass
    kh, damping, edges = model.node_kh, model.node_damping, model.edge_nodes
    rest_len, km, force = model.edge_rest_length, model.edge_km, work.force
    nodes, elist, n_nodes, n_edges = active.nodes, active.edges, active.size[0], \
        active.size[1]
    start = work.start
    hb, mb, relaxes = model.home_b, model.mesh_b, model.relax_part > 0.0
    hold.begin(pos, held, start)
    for s in range(n_sub):
        # Home springs, then mesh springs (eq. 2) on the active set.
        for ii in range(n_nodes):
            i = nodes[ii]
            if hb == 0.0:
                for d in range(3):
                    force[i, d] = -kh[i] * (pos[i, d] - rest[i, d])
            else:
                force[i, 0], force[i, 1], force[i, 2] = home_pull(
                    hb, kh[i], pos[i, 0] - rest[i, 0], pos[i, 1] - rest[i, 1],
                    pos[i, 2] - rest[i, 2])
        for ee in range(n_edges):
            e = elist[ee]
            i, j = edges[e, 0], edges[e, 1]
            fx, fy, fz = mesh_pull(pos, i, j, rest_len[e], km[e], mb)
            add_pair(force, i, j, fx, fy, fz)
        if relaxes:   # f - q on each node, its arm advanced with this f
            q = state.node_relax
            for ii in range(n_nodes):
                i = nodes[ii]
                fx, fy, fz = force[i, 0], force[i, 1], force[i, 2]
                for d in range(3):
                    force[i, d] -= q[i, d]
                relax_node(model, state, i, fx, fy, fz, hs)
        # Kick and drift, damping taken implicitly.
        for ii in range(n_nodes):
            i = nodes[ii]
            inv_m = 1.0 / mass[i]
            shrink = 1.0 / (1.0 + hs * damping[i] * inv_m) if settings.damped else 1.0
            for d in range(3):
                vel[i, d] = (vel[i, d] + hs * force[i, d] * inv_m) * shrink
                pos[i, d] += hs * vel[i, d]
        hold.move_point(state, model, held, start, (s + 1.0) / n_sub, hs)


@nb.njit(**FAST)
def symplectic_hold(model, state, held, settings, work, active):
    """`symplectic_steps`, then the held set's reaction: (reaction (3,) [N], 0)."""
    symplectic_steps(model, state, held, settings, work, active)
    return hold.reaction(model, state, held), 0
