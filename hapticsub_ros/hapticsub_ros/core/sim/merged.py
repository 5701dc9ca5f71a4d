"""Several instruments in one step: their held sets in one grouped `model.Held`, and the
share of a merged subdivided area each instrument's calibrated scales set.

- `GroupedHolds.fill` puts the groups of every touching instrument (a point, a ball's
  nodes, or a grasp's points) into one `model.Held` of groups (`model.grouped_held`), the
  buffers reused per shape. Groups must hold disjoint nodes (their projectors then
  commute): a group that would hold a node an earlier group holds is left out of the step
  (two instruments on the same node: the first holds it, the second feels nothing there).
- `area_owners` splits a merged area (the union of the contacts' ring areas, subdivided
  once: `configurations.ConfigurationCache.get_many`) among the contacts: a fine node
  belongs to the contacts whose own area holds it (by refinement key), the nearest of them
  by rest position (the nearest of all where the closure of the union added it); an edge
  to the owner of its end nearer the nearest contact. Each contact's K'h, K'm then apply on
  its share, so that areas far apart carry each its own contact's scales exactly (the
  single contact's), and areas that meet split where they meet.
"""
import numpy as np

from hapticsub_ros.core.model import BALL_GROUP, END, POINT_GROUP, PUSH, REACTION, TARGET, \
    grouped_held


class GroupedHolds:
    """One step's grouped held set from the instruments' groups."""

    def __init__(self):
        self._buffers = {}     # shape -> (its grouped Held, the group tuples last put in)

    def fill(self, groups):
        """`groups`: [(nodes, weights, target (3,) or None, planes (k, 6) or None), ...]
        (planes: a ball's nodes). Returns (the grouped Held, [index into `groups` of each
        group stepped], [(first, end) node range of each]); groups on nodes already taken
        are left out."""
        taken = set()
        kept = []
        for i, (nodes, _w, _t, _p) in enumerate(groups):
            ids = nodes.tolist()
            if ids and taken.isdisjoint(ids):
                taken.update(ids)
                kept.append(i)
        shape = tuple((len(groups[i][0]), groups[i][3] is not None) for i in kept)
        got = self._buffers.get(shape)
        if got is None:
            kinds = tuple(BALL_GROUP if ball else POINT_GROUP for _k, ball in shape)
            got = self._buffers[shape] = (grouped_held(sum(k for k, _b in shape), kinds),
                                          [None] * len(kept))
        held, last = got
        ranges = []
        a = 0
        for g, i in enumerate(kept):
            nodes, weights, target, planes = groups[i]
            b = a + len(nodes)
            ranges.append((a, b))
            if groups[i] is last[g] and planes is None:
                a = b         # the same group as last time (an instrument that stayed)
                continue
            last[g] = groups[i]
            held.nodes[a:b] = nodes
            held.weights[a:b] = weights
            held.groups[g, END] = b
            if planes is None:
                held.group_out[g, TARGET:TARGET + 3] = target
            else:
                held.planes[a:b] = planes
            a = b
        return held, kept, ranges

    @staticmethod
    def results(held, groups, kept, ranges):
        """Each kept group's reaction [N] (3,), a ball's pushes copied back into its own
        planes (the ball contact reads them in its next step)."""
        out = []
        for g, (i, (a, b)) in enumerate(zip(kept, ranges)):
            planes = groups[i][3]
            if planes is not None:
                planes[:, PUSH] = held.planes[a:b, PUSH]
            out.append(held.group_out[g, REACTION:REACTION + 3].copy())
        return out


def area_owners(merged, singles, contact_rest):
    """Split `merged`'s area (a `subdivision.Refinement`) among the contacts whose own
    refinements are `singles` (at coarse rest positions `contact_rest`, (C, 3) [m]):
    [(area node ids, their unscaled Kh, area edge ids, their unscaled Km), ...] per
    contact, disjoint, their union the whole area (see the module docstring)."""
    rest = merged.mesh.node_rest
    nodes = merged.area_nodes
    keys = merged.keys[nodes]
    dist = np.linalg.norm(rest[nodes][:, None, :] - contact_rest[None, :, :], axis=2)
    own = np.column_stack([np.isin(keys, s.keys[s.area_nodes]) for s in singles])
    none = ~own.any(axis=1)
    own[none] = True
    node_owner = np.argmin(np.where(own, dist, np.inf), axis=1)
    owner_of = np.full(len(rest), -1, dtype=np.int64)
    owner_of[nodes] = node_owner
    ends = merged.mesh.edge_nodes[merged.area_edges]
    a, b = owner_of[ends[:, 0]], owner_of[ends[:, 1]]
    nearer = np.where(dist[np.searchsorted(nodes, ends[:, 0]), a] <=
                      dist[np.searchsorted(nodes, ends[:, 1]), b], a, b)
    edge_owner = np.where(a == b, a, nearer)
    out = []
    for c in range(len(singles)):
        mine = nodes[node_owner == c]
        edges = edge_owner == c
        out.append((mine, merged.coarse_kh[mine], merged.area_edges[edges],
                    merged.coarse_km[edges]))
    return out
