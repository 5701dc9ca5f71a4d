"""The held set's constraint in the step kernels: y = sum_k w_k x_k held at its target.

A `model.Held` names nodes, normalised weights w (|w| = 1) and a target. The constraint
acts on the held nodes only, through the projector P = I - w w^T (per component): the
implicit step solves its system projected by P with y's part of dv fixed; the symplectic
step moves y to its target by the smallest mass-weighted correction. One node of weight 1
is a node held at its target (P zeroes its row), so a held node and a held point are one
code path. No held node: every function here does nothing.

A ball tool's held set (`model.Held` with planes) holds each node k on a plane of its own,
n_k . x_k = goal_k, sliding freely along it: per node the projector P_k = I - n_k n_k^T, the
implicit step's dv along n_k fixed so that the node lands on the plane, the symplectic step's
normal coordinate moved to it over the sub-steps. Node k pushes on the ball with
p_k = -n_k . f_k (f_k: its spring forces, which press it against the ball, towards the
centre); the reaction is sum_k max(0, p_k) (-n_k) (frictionless, unilateral).

Several instruments hold a `model.Held` of groups (each a point or a ball's nodes, on
disjoint nodes): every function here does its part for each group in turn, with the group's
own target, start and reaction (`model.Held`'s `group_out`).
"""
import numba as nb
import numpy as np

from hapticsub_ros.core.model import BALL_GROUP, BEGIN, END, GOAL, KIND, PUSH, REACTION, \
    START, TARGET
from hapticsub_ros.core.springs import FAST, JIT, node_spring_pull


@nb.njit(**FAST)
def weighted_point(y, held, out):
    """out = sum_k w_k y[nodes[k]] (3,)."""
    _weighted(y, held, 0, held.nodes.shape[0], out)


@nb.njit(inline='always', **FAST)
def _weighted(y, held, a, b, out):
    """out = sum_k w_k y[nodes[k]] over k in [a, b) (3,)."""
    for d in range(3):
        out[d] = 0.0
    for k in range(a, b):
        for d in range(3):
            out[d] += held.weights[k] * y[held.nodes[k], d]


@nb.njit(**JIT)
def normalise(rest, nodes, weights, offset, out_weights, out_target):
    """out_weights = weights / |weights| and out_target = sum_k w_k x0_k + offset: the goal
    of the point between `nodes` whose displacement from rest is `offset` (3,) [m]."""
    norm = 0.0
    for k in range(nodes.shape[0]):
        norm += weights[k] * weights[k]
    norm = np.sqrt(norm)
    for k in range(nodes.shape[0]):
        out_weights[k] = weights[k] / norm
    for d in range(3):
        out_target[d] = 0.0
    for k in range(nodes.shape[0]):
        for d in range(3):
            out_target[d] += out_weights[k] * rest[nodes[k], d]
    for d in range(3):
        out_target[d] += offset[d]


@nb.njit(**JIT)
def from_point(rest, found, normal, along, held):
    """Fill `held` (k nodes) from a found point (`contact_geometry.PointFound`, its first
    k nodes and weights): the weights normalised, the target where their weighted rest
    point moves by `along` [m] along `normal` (3,)."""
    k = held.nodes.shape[0]
    offset = np.empty(3)
    for d in range(3):
        offset[d] = normal[d] * along
    held.nodes[:k] = found.nodes[:k]
    normalise(rest, held.nodes, found.weights[:k], offset, held.weights, held.target)


@nb.njit(inline='always', **FAST)
def is_ball(held):
    """True for a ball's held set (per-node planes, no groups)."""
    return held.planes.shape[0] > 0


@nb.njit(inline='always', **FAST)
def n_groups(held):
    """The held set's groups: 1 without `groups` (every node one group)."""
    return max(1, held.groups.shape[0])


@nb.njit(inline='always', **FAST)
def group(held, g):
    """(first node, end, is a ball, its target (3,)) of group g."""
    if held.groups.shape[0] == 0:
        return 0, held.nodes.shape[0], held.planes.shape[0] > 0, held.target
    a = held.groups[g - 1, END] if g > 0 else 0
    return a, held.groups[g, END], held.groups[g, KIND] == BALL_GROUP, \
        held.group_out[g, TARGET:TARGET + 3]


@nb.njit(inline='always', **FAST)
def _along(y, held, k):
    """n_k . y[nodes[k]]: node k's component of y along its normal."""
    i = held.nodes[k]
    n = held.planes
    return n[k, 0] * y[i, 0] + n[k, 1] * y[i, 1] + n[k, 2] * y[i, 2]


@nb.njit(**FAST)
def begin(pos, held, start):
    """Where the held set is at a step's start: the weighted point into `start` (3,) (a
    group's into its BEGIN columns), or each ball node's normal coordinate into its
    plane's START."""
    for g in range(n_groups(held)):
        a, b, ball, _ = group(held, g)
        if ball:
            for k in range(a, b):
                held.planes[k, START] = _along(pos, held, k)
        elif held.groups.shape[0] == 0:
            _weighted(pos, held, a, b, start)
        else:
            _weighted(pos, held, a, b, held.group_out[g, BEGIN:BEGIN + 3])


@nb.njit(**FAST)
def project(y, held):
    """y <- P y on the held nodes: what is left once the held point's part is taken out."""
    for g in range(n_groups(held)):
        a, b, ball, _ = group(held, g)
        if ball:
            for k in range(a, b):
                t = _along(y, held, k)
                i = held.nodes[k]
                for d in range(3):
                    y[i, d] -= held.planes[k, d] * t
            continue
        for d in range(3):
            t = 0.0
            for k in range(a, b):
                t += held.weights[k] * y[held.nodes[k], d]
            for k in range(a, b):
                y[held.nodes[k], d] -= held.weights[k] * t


@nb.njit(**FAST)
def precondition(work, held):
    """z = P diag(A)^-1 r on the held nodes (the projected Jacobi preconditioner); returns
    the change this makes to r . z."""
    res, zvec, diag = work.res, work.zvec, work.diag
    change = 0.0
    for k in range(held.nodes.shape[0]):
        i = held.nodes[k]
        for c in range(3):
            zvec[i, c] = res[i, c] / diag[i, c]
            change -= res[i, c] * zvec[i, c]
    project(zvec, held)
    for k in range(held.nodes.shape[0]):
        i = held.nodes[k]
        for c in range(3):
            change += res[i, c] * zvec[i, c]
    return change


@nb.njit(inline='always', **FAST)
def _point(y, held, a, b, d):
    """sum_k w_k y[nodes[k], d] over k in [a, b): component d of a weighted point of y."""
    out = 0.0
    for k in range(a, b):
        out += held.weights[k] * y[held.nodes[k], d]
    return out


@nb.njit(**FAST)
def fix_dv(state, held, h):
    """The warm start dv with y's part set so that y lands on the target after the step:
    dv_k += w_k ((target - y) / h - y(v) - y(dv)); a ball node's part along n_k so that it
    lands on its plane: dv_k += n_k ((goal_k - n_k . x_k) / h - n_k . v_k - n_k . dv_k)."""
    for g in range(n_groups(held)):
        a, b, ball, target = group(held, g)
        if ball:
            for k in range(a, b):
                step = (held.planes[k, GOAL] - _along(state.node_pos, held, k)) / h - \
                    _along(state.node_vel, held, k) - _along(state.node_dv, held, k)
                for c in range(3):
                    state.node_dv[held.nodes[k], c] += held.planes[k, c] * step
            continue
        for c in range(3):
            y = _point(state.node_pos, held, a, b, c)
            yv = _point(state.node_vel, held, a, b, c)
            yd = _point(state.node_dv, held, a, b, c)
            for k in range(a, b):
                state.node_dv[held.nodes[k], c] += held.weights[k] * (
                    (target[c] - y) / h - yv - yd)


@nb.njit(**FAST)
def first_residual(work, held, h, sums):
    """The held nodes' share of the first CG residual, which the node pass left out: r and
    b projected (P), z = P diag^-1 r, p = z; adds their |P b|^2, r . z and r . r to sums
    (3,). On entry `force` holds f and `qvec` K v at every node (b = h (f - h K v))."""
    res, zvec, pvec, force, qvec = work.res, work.zvec, work.pvec, work.force, work.qvec
    project(res, held)
    precondition(work, held)
    for g in range(n_groups(held)):
        a, b, ball, _ = group(held, g)
        if ball:
            for k in range(a, b):
                i = held.nodes[k]
                along_b = 0.0
                for c in range(3):
                    along_b += held.planes[k, c] * h * (force[i, c] - h * qvec[i, c])
                for c in range(3):
                    pb = h * (force[i, c] - h * qvec[i, c]) - held.planes[k, c] * along_b
                    sums[0] += pb * pb
        else:
            _point_bnorm(work, held, a, b, h, sums)
    for k in range(held.nodes.shape[0]):
        i = held.nodes[k]
        for c in range(3):
            pvec[i, c] = zvec[i, c]
            sums[1] += res[i, c] * zvec[i, c]
            sums[2] += res[i, c] * res[i, c]


@nb.njit(**FAST)
def _point_bnorm(work, held, a, b, h, sums):
    """|P b|^2 of a held point's nodes [a, b) into sums[0]."""
    force, qvec = work.force, work.qvec
    for c in range(3):
        t = 0.0
        for k in range(a, b):
            i = held.nodes[k]
            t += held.weights[k] * (h * (force[i, c] - h * qvec[i, c]))
        for k in range(a, b):
            i = held.nodes[k]
            pb = h * (force[i, c] - h * qvec[i, c]) - held.weights[k] * t
            sums[0] += pb * pb


@nb.njit(**FAST)
def snap(pos, held):
    """Take the round-off left out of y: x_k += w_k (target - y) (a ball node:
    x_k += n_k (goal_k - n_k . x_k))."""
    for g in range(n_groups(held)):
        a, b, ball, target = group(held, g)
        if ball:
            for k in range(a, b):
                gap = held.planes[k, GOAL] - _along(pos, held, k)
                for c in range(3):
                    pos[held.nodes[k], c] += held.planes[k, c] * gap
            continue
        for c in range(3):
            y = _point(pos, held, a, b, c)
            for k in range(a, b):
                pos[held.nodes[k], c] += held.weights[k] * (target[c] - y)


@nb.njit(**FAST)
def move_point(state, model, held, start, t, hs):
    """Put y at start + (target - start) t by the smallest mass-weighted move of the held
    nodes (x_k += w_k / m_k delta / sum_j w_j^2 / m_j), their velocities with it (a
    position projection over a sub-step of hs [s]). A ball node's normal coordinate goes
    from its START to its GOAL the same way, each node on its own. A group's start is its
    BEGIN columns."""
    for g in range(n_groups(held)):
        a, b, ball, _ = group(held, g)
        if ball:
            _move_planes(state, held, a, b, t, hs)
        elif held.groups.shape[0] == 0:
            _move_point(state, model, held, g, start, t, hs)
        else:
            _move_point(state, model, held, g, held.group_out[g, BEGIN:BEGIN + 3], t, hs)


@nb.njit(inline='always', **FAST)
def _move_planes(state, held, a, b, t, hs):
    pos, vel = state.node_pos, state.node_vel
    for k in range(a, b):
        start_k = held.planes[k, START]
        goal = start_k + (held.planes[k, GOAL] - start_k) * t
        gap = goal - _along(pos, held, k)
        for d in range(3):
            move = held.planes[k, d] * gap
            pos[held.nodes[k], d] += move
            vel[held.nodes[k], d] += move / hs


@nb.njit(inline='always', **FAST)
def _move_point(state, model, held, g, start, t, hs):
    a, b, _ball, target = group(held, g)
    pos, vel, mass = state.node_pos, state.node_vel, model.node_mass
    denom = 0.0
    for k in range(a, b):
        denom += held.weights[k] * held.weights[k] / mass[held.nodes[k]]
    for d in range(3):
        delta = start[d] + (target[d] - start[d]) * t - _point(pos, held, a, b, d)
        for k in range(a, b):
            i = held.nodes[k]
            move = held.weights[k] / mass[i] * delta / denom
            pos[i, d] += move
            vel[i, d] += move / hs


@nb.njit(**JIT)
def reaction(model, state, held):
    """sum_k w_k f_k [N], f_k all spring forces on node k (`springs.node_spring_pull`; a
    relaxing tissue's less the node's Maxwell arm, `laws.py`) at `state`'s positions:
    what holding the point takes. A ball: sum_k max(0, p_k) (-n_k) with p_k = -n_k . f_k,
    each node's push on the ball, stored in its plane's PUSH (a node that would pull the ball,
    p_k <= 0, gives nothing and is released by the contact before the next step). With
    groups, each group's own into its REACTION columns; the sum over groups returned."""
    out = np.zeros(3)
    part = np.zeros(3)
    pos, relaxes = state.node_pos, model.relax_part > 0.0
    for g in range(n_groups(held)):
        a, b, ball, _ = group(held, g)
        for d in range(3):
            part[d] = 0.0
        for k in range(a, b):
            fx, fy, fz = node_spring_pull(held.nodes[k], model, pos)
            if relaxes:
                q = state.node_relax
                fx, fy, fz = fx - q[held.nodes[k], 0], fy - q[held.nodes[k], 1], \
                    fz - q[held.nodes[k], 2]
            if ball:
                n = held.planes
                p = -(n[k, 0] * fx + n[k, 1] * fy + n[k, 2] * fz)
                held.planes[k, PUSH] = p
                if p > 0.0:
                    for d in range(3):
                        part[d] -= p * n[k, d]
            else:
                part[0] += held.weights[k] * fx
                part[1] += held.weights[k] * fy
                part[2] += held.weights[k] * fz
        for d in range(3):
            out[d] += part[d]
            if held.groups.shape[0]:
                held.group_out[g, REACTION + d] = part[d]
    return out


@nb.njit(**JIT)
def mark(flags, held, value):
    """flags[i] = value for every held node i."""
    for k in range(held.nodes.shape[0]):
        flags[held.nodes[k]] = value
