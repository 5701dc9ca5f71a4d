"""Semi-implicit (symplectic) Euler in sub-steps, and the bound that sizes them.

Each sub-step of h / n: f = -Kh (x - x0) + mesh springs; v <- (v + hs f / m) / (1 + hs D / m)
(damping taken implicitly per node, so that it never limits the step); x += hs v. The held
point moves linearly from where it is to its target over the step, by a mass-weighted
position projection after each sub-step (`held.move_point`). Stable for hs omega_max < 2.
"""
import math

import numba as nb
import numpy as np

from hapticsub_ros.core import held as hold
from hapticsub_ros.core.springs import FAST, JIT, add_pair, spring_pull


@nb.njit(**JIT)
def omega_max_bound(model):
    """Upper bound on the highest natural frequency sqrt(lambda_max(M^-1 K)) [rad/s].

    Block Gershgorin on M^-1 K: every edge block has norm <= Km while l >= r/2, so
    lambda_max <= max_i (Kh_i + 2 sum_j Km_ij) / m_i.
    """
    row = model.node_kh.copy()
    edges, km = model.edge_nodes, model.edge_km
    for e in range(edges.shape[0]):
        row[edges[e, 0]] += 2.0 * km[e]
        row[edges[e, 1]] += 2.0 * km[e]
    worst = 0.0
    for i in range(model.node_mass.shape[0]):
        w = row[i] / model.node_mass[i]
        if w > worst:
            worst = w
    return np.sqrt(worst)


def stable_substeps(model, h, *, safety=0.8):
    """Semi-implicit Euler sub-steps for a stable step of h [s] on a `model.TissueModel`.

    Stable for h_sub * omega_max < 2; with `safety` that is n_sub = ceil(h omega_max /
    (2 safety)) (damping is integrated implicitly and sets no limit).
    """
    return max(1, math.ceil(h * omega_max_bound(model) / (2.0 * safety)))


@nb.njit(**FAST)
def symplectic_steps(model, state, held, settings, work, active):
    """Advance settings.substeps semi-implicit Euler sub-steps of h / substeps [s] in
    place (see the module docstring); work.force is the force buffer. One loop nest (the
    step's cost is a few microseconds: calls between kernels would show)."""
    n_sub = settings.substeps
    hs = settings.h / n_sub
    pos, vel, rest, mass = state.node_pos, state.node_vel, model.node_rest, model.node_mass
    kh, damping, edges = model.node_kh, model.node_damping, model.edge_nodes
    rest_len, km, force = model.edge_rest_length, model.edge_km, work.force
    nodes, elist, n_nodes, n_edges = active.nodes, active.edges, active.size[0], \
        active.size[1]
    start = work.start
    hold.begin(pos, held, start)
    for s in range(n_sub):
        # Home springs, then mesh springs (eq. 2) on the active set.
        for ii in range(n_nodes):
            i = nodes[ii]
            for d in range(3):
                force[i, d] = -kh[i] * (pos[i, d] - rest[i, d])
        for ee in range(n_edges):
            e = elist[ee]
            i, j = edges[e, 0], edges[e, 1]
            fx, fy, fz = spring_pull(pos, i, j, rest_len[e], km[e])
            add_pair(force, i, j, fx, fy, fz)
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
    return hold.reaction(model, state.node_pos, held), 0
