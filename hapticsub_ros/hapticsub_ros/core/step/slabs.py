"""The whole-mesh step's structures: the mesh in slabs, one a thread, and the named arrays
its kernels take (`fullstep.py`)."""
from typing import NamedTuple

import numpy as np


class FlatModel(NamedTuple):
    """A `model.TissueModel`'s arrays the passes read, node vectors flat (3N,)."""

    rest: np.ndarray       # (3N,) rest positions [m]
    mass: np.ndarray       # (N,) [kg]
    kh: np.ndarray         # (N,) [N/m]
    damping: np.ndarray    # (N,) [N s/m]
    rest_len: np.ndarray   # (E,) [m]
    km: np.ndarray         # (E,) [N/m]


class FlatState(NamedTuple):
    """Positions, velocities and velocity changes, flat (3N,), in one node order."""

    pos: np.ndarray
    vel: np.ndarray
    dv: np.ndarray


class PartIndex(NamedTuple):
    """`Parts` as the kernels read it."""

    perm: np.ndarray    # (N,) uint32: internal index -> mesh node
    where: np.ndarray   # (N,) uint32: mesh node -> internal index
    eid: np.ndarray     # (S,) uint32: edge ids, by part and kind
    ei: np.ndarray      # (S,) uint32: 3 x first end's internal index
    ej: np.ndarray      # (S,) uint32: 3 x second end's internal index
    mi: np.ndarray      # (S,) uint32: 3 x first end's mesh index
    mj: np.ndarray      # (S,) uint32: 3 x second end's mesh index
    seg: np.ndarray     # (parts, 4) int64: own, cut-i, cut-j starts and the end into eid
    nodes: np.ndarray   # (parts + 1,) int64: the parts' runs of internal indices


class EdgeTerms(NamedTuple):
    """Each listed edge's stiffness terms, in part order (a and g times h^2) and d."""

    a: np.ndarray
    g: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray


class EdgeRun(NamedTuple):
    """A run of listed edges: their ids, where their ends are read and written."""

    eid: np.ndarray
    ri: np.ndarray
    rj: np.ndarray
    wi: np.ndarray
    wj: np.ndarray


class NodeSums(NamedTuple):
    """What an edge adds to its ends while assembling: b, r and diag(A)."""

    bvec: np.ndarray
    res: np.ndarray
    diag: np.ndarray


class Direction(NamedTuple):
    """What a cut edge reads to work its far end's new direction out."""

    p: np.ndarray
    p_old: np.ndarray
    res: np.ndarray
    invd: np.ndarray


class FullWork(NamedTuple):
    """The whole-mesh step's work vectors (3N,), in internal order."""

    posi: np.ndarray   # x
    veli: np.ndarray   # v
    dvi: np.ndarray    # dv
    res: np.ndarray    # r
    invd: np.ndarray   # 1 / diag(A) (diag(A) while assembling)
    p_a: np.ndarray    # p, the two buffers taken in turn
    p_b: np.ndarray
    q: np.ndarray      # A p (b while assembling)
    base: np.ndarray   # m + h D + h^2 Kh
    acc: np.ndarray    # (parts, 3): a part's sums of a pass


class Parts:
    """A mesh's nodes in `n_parts` slabs along its longest rest extent, renumbered so that
    each slab is one run of indices (`perm[k]`: the mesh node at internal index k, the slabs
    at `nodes[t]:nodes[t + 1]`; in a slab, by that coordinate, so that an edge's ends lie
    close in memory), and its edges listed per part: for part t, seg[t] = (own start, cut-i
    start, cut-j start, end) into `eid` (edge ids) and `ei`, `ej` (3 x its end nodes'
    internal indices): own edges have both ends in t, cut-i edges only their first end,
    cut-j edges only their second. A thread then writes only its own run of every node
    vector: two cores share at most the cache line where one run ends and the next
    begins."""

    def __init__(self, rest, edge_nodes, n_parts):
        rest, edges = np.asarray(rest), np.asarray(edge_nodes, dtype=np.int64)
        n = len(rest)
        axis = int(np.argmax(rest.max(axis=0) - rest.min(axis=0))) if n else 0
        self.perm = np.argsort(rest[:, axis], kind='stable').astype(np.uint32)
        where = np.empty(n, dtype=np.int64)
        where[self.perm] = np.arange(n)
        self.nodes = np.linspace(0, n, n_parts + 1).astype(np.int64)
        part = np.searchsorted(self.nodes, where, side='right') - 1
        pi, pj = part[edges[:, 0]], part[edges[:, 1]]
        lists, seg = [], np.zeros((n_parts, 4), dtype=np.int64)
        filled = 0
        for t in range(n_parts):
            for s, sel in enumerate(((pi == t) & (pj == t), (pi == t) & (pj != t),
                                     (pi != t) & (pj == t))):
                seg[t, s] = filled
                ids = np.nonzero(sel)[0]
                lists.append(ids[np.argsort(np.minimum(where[edges[ids, 0]],
                                                       where[edges[ids, 1]]), kind='stable')])
                filled += len(ids)
            seg[t, 3] = filled
        self.eid = np.concatenate(lists).astype(np.uint32)
        self.ei = (3 * where[edges[self.eid, 0]]).astype(np.uint32)
        self.ej = (3 * where[edges[self.eid, 1]]).astype(np.uint32)
        self.mi = (3 * edges[self.eid, 0]).astype(np.uint32)   # the same ends, mesh order
        self.mj = (3 * edges[self.eid, 1]).astype(np.uint32)
        self.where = where.astype(np.uint32)
        self.seg = seg
        self.n_cut = int(np.sum(pi != pj))
        self.n_slots = filled
