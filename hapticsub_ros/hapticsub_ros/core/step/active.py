"""The active set: the nodes that move in a step, and the rings of nodes around them.

A node moves when a displacement or a one-step travel h |v| component exceeds the set's
`tol` [m]; the held nodes always move. A node outside the set has (up to `tol`) no
displacement and no neighbour that moves, so its spring forces are zero: leaving it out of
the step is what a sleeping body is in a rigid-body engine. Nodes leaving the set are frozen
where they are (velocity, warm start and search direction zeroed).
"""
import numba as nb

from hapticsub_ros.core.springs import JIT


@nb.njit(**JIT)
def _moving(state, rest, i, h, tol):
    """True when node i is displaced, or travels in one step, by more than tol [m]."""
    pos, vel = state.node_pos, state.node_vel
    for c in range(3):
        if abs(pos[i, c] - rest[i, c]) > tol or h * abs(vel[i, c]) > tol:
            return True
    return False


@nb.njit(**JIT)
def _add(active, sleep, i, gen, count):
    """Node i into the set of generation `gen` unless it is there; the new count."""
    if sleep.mark[i] != gen:
        sleep.mark[i] = gen
        active.nodes[count] = i
        count += 1
    return count


@nb.njit(**JIT)
def update_active(model, state, held, h, active, sleep):
    """Refresh `active` in place from the nodes it holds now: those that move, the held
    nodes, then `sleep.rings` rings of neighbours; the edges touching the set. The
    previous set is kept in `sleep.old` (for `freeze_inactive`); returns its size."""
    gen = sleep.gen[0] + 1
    n_old = active.size[0]
    count = 0
    for ii in range(n_old):
        i = active.nodes[ii]
        sleep.old[ii] = i
        moving = _moving(state, model.node_rest, i, h, sleep.tol)
        for k in range(held.nodes.shape[0]):
            if i == held.nodes[k]:
                moving = True
        if moving:
            count = _add(active, sleep, i, gen, count)
    for k in range(held.nodes.shape[0]):
        count = _add(active, sleep, held.nodes[k], gen, count)
    lo = 0
    for _ in range(sleep.rings):
        hi = count
        for ii in range(lo, hi):
            i = active.nodes[ii]
            for k in range(sleep.adj_offsets[i], sleep.adj_offsets[i + 1]):
                count = _add(active, sleep, sleep.adj_nodes[k], gen, count)
        lo = hi
    n_edges = 0
    edges = model.edge_nodes
    for ii in range(count):
        i = active.nodes[ii]
        for k in range(model.inc_offsets[i], model.inc_offsets[i + 1]):
            e = model.inc_edges[k]
            other = edges[e, 1] if edges[e, 0] == i else edges[e, 0]
            if sleep.mark[other] != gen or i < other:
                active.edges[n_edges] = e
                n_edges += 1
    sleep.gen[0] = gen
    active.size[0] = count
    active.size[1] = n_edges
    return n_old


@nb.njit(**JIT)
def freeze_inactive(sleep, n_old, state, pvec):
    """Zero velocity, warm start and search direction `pvec` of the nodes of the previous
    set (`sleep.old[:n_old]`) that left it."""
    gen = sleep.gen[0]
    for ii in range(n_old):
        i = sleep.old[ii]
        if sleep.mark[i] != gen:
            for c in range(3):
                state.node_vel[i, c] = 0.0
                state.node_dv[i, c] = 0.0
                pvec[i, c] = 0.0
