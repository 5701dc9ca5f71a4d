"""Haptic subdivision: Loop's scheme on the physical mesh, globally or around a contact.

Loop (1987) stencils with Loop's original beta, evaluated on the coarse mesh:

    edge point (type 2)                    vertex point (type 1), valence K
            c 1/8                               b . . . b
           /    \\                              /  \\ beta /  \\
      a 3/8 ---- b 3/8                      b -- (1 - K beta) v -- b
           \\    /                              \\  /  beta \\  /
            d 1/8                               b . . . b
    beta(K) = (1/K) (5/8 - (3/8 + cos(2 pi / K) / 4)^2)
    boundary edge: 1/2, 1/2; boundary vertex: 3/4 v + 1/8 (each boundary neighbour)

Local subdivision splits every triangle of the k-ring area 1 -> 4 and smooths every type-1
node of the area; each coarse triangle left outside with one split edge is cut in two by
joining the edge point to the opposite vertex (crack filling). An outside triangle that would
get two or three split edges joins the area instead (red closure), so no triangle is ever
split twice and a union of nearby contact areas is subdivided once: this is what the
per-node level labels of the paper guard.

Fine nodes keep the coarse vertex numbering (fine node i < N is coarse vertex i) and append
edge points; each fine node has a key (coarse vertex id, or N + coarse edge id) so that state
moves between configurations without a jump.
"""
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from hapticsub_ros.core.surface.mesh import EdgeIndex, Mesh, adjacency_csr, edges_of


def loop_beta(valence):
    """Loop's original vertex weight beta(K) = (1/K)(5/8 - (3/8 + cos(2 pi/K)/4)^2)."""
    k = np.asarray(valence, dtype=np.float64)
    return (5.0 / 8.0 - (3.0 / 8.0 + np.cos(2.0 * np.pi / k) / 4.0) ** 2) / k


class Topology:
    """Coarse-mesh connectivity and Loop stencils, computed once per coarse mesh.

    Attributes
    ----------
    edges : (E, 2) int32
        Unique edges, i < j (the same list as `mesh.edges_of`).
    tri_edges : (T, 3) int64
        Edge ids of each triangle's sides (v0v1, v1v2, v2v0).
    edge_opposite : (E, 2) int64
        Opposite vertex in each adjacent triangle (-1 where the edge is on the boundary).
    vertex_stencil : (N, N) CSR
        Row i: Loop weights of vertex point i.
    edge_stencil : (E, N) CSR
        Row e: Loop weights of edge point e.
    """

    def __init__(self, vertices, faces):
        faces = np.asarray(faces, dtype=np.int64)
        n = len(vertices)
        self.n_nodes = n
        self.faces = faces
        self.edges = edges_of(faces)
        self.edge_id = EdgeIndex(self.edges, n)   # edge_id(a, b): ids of pairs (a, b)
        sides = [(0, 1, 2), (1, 2, 0), (2, 0, 1)]
        self.tri_edges = np.column_stack([self.edge_id(faces[:, a], faces[:, b])
                                          for a, b, _ in sides])
        e = len(self.edges)
        # Half-edges (edge id, opposite vertex, triangle); an edge has one or two of them.
        ids = self.tri_edges.T.ravel()
        third = np.concatenate([faces[:, c] for _a, _b, c in sides])
        owner = np.tile(np.arange(len(faces)), 3)
        order = np.argsort(ids, kind='stable')
        ids_s = ids[order]
        second = np.zeros(len(ids_s), dtype=np.int64)
        second[1:] = ids_s[1:] == ids_s[:-1]
        opp = np.full((e, 2), -1, dtype=np.int64)
        tris = np.full((e, 2), -1, dtype=np.int64)
        opp[ids_s, second] = third[order]
        tris[ids_s, second] = owner[order]
        self.edge_opposite = opp
        self.edge_tris = tris
        self.boundary_edge = opp[:, 1] < 0
        self.offsets, self.adjacent = adjacency_csr(n, self.edges)
        self.vertex_stencil = self._vertex_stencil(n)
        self.edge_stencil = self._edge_stencil(n)

    def _edge_stencil(self, n):
        e = len(self.edges)
        rows = np.repeat(np.arange(e), 4)
        a, b = self.edges[:, 0], self.edges[:, 1]
        c, d = self.edge_opposite[:, 0], self.edge_opposite[:, 1]
        inner = ~self.boundary_edge
        wa = np.where(inner, 3.0 / 8.0, 0.5)
        wc = np.where(inner, 1.0 / 8.0, 0.0)
        cols = np.column_stack([a, b, c, np.where(inner, d, c)]).ravel()
        vals = np.column_stack([wa, wa, wc, wc]).ravel()
        return sp.csr_matrix((vals, (rows, cols)), shape=(e, n))

    def _vertex_stencil(self, n):
        valence = np.diff(self.offsets)
        bnd_edges = self.edges[self.boundary_edge].astype(np.int64)
        bnd_count = np.bincount(bnd_edges.ravel(), minlength=n)
        boundary = bnd_count > 0
        rows, cols, vals = [np.arange(n)], [np.arange(n)], []
        beta = loop_beta(np.maximum(valence, 3))
        centre = np.where(boundary, 0.75, 1.0 - valence * beta)
        vals.append(centre)
        # Interior vertices: beta on every neighbour.
        src = np.repeat(np.arange(n), valence)
        inner = ~boundary[src]
        rows.append(src[inner])
        cols.append(self.adjacent[inner].astype(np.int64))
        vals.append(beta[src[inner]])
        # Boundary vertices: 1/8 on each boundary neighbour.
        for x, y in ((0, 1), (1, 0)):
            rows.append(bnd_edges[:, x])
            cols.append(bnd_edges[:, y])
            vals.append(np.full(len(bnd_edges), 0.125))
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                     np.concatenate(cols))), shape=(n, n))

    def hops_from(self, nodes, max_hops):
        """(N,) int hop distance from any of `nodes`, capped at max_hops + 1."""
        dist = np.full(self.n_nodes, max_hops + 1, dtype=np.int64)
        frontier = np.unique(np.atleast_1d(nodes)).astype(np.int64)
        dist[frontier] = 0
        for hop in range(1, max_hops + 1):
            if not len(frontier):
                break
            nxt = np.concatenate([self.adjacent[self.offsets[v]:self.offsets[v + 1]]
                                  for v in frontier]).astype(np.int64)
            nxt = np.unique(nxt[dist[nxt] > hop])
            dist[nxt] = hop
            frontier = nxt
        return dist

    def ring_triangles(self, nodes, rings):
        """(T,) bool: triangles whose three vertices are within `rings` hops of `nodes`."""
        dist = self.hops_from(nodes, rings)
        return (dist[self.faces] <= rings).all(axis=1)

    def close(self, tri_mask):
        """Red closure: add every outside triangle that has two or more split edges."""
        mask = np.array(tri_mask, dtype=bool)
        while True:
            split = np.zeros(len(self.edges), dtype=bool)
            split[self.tri_edges[mask].ravel()] = True
            grow = (~mask) & (split[self.tri_edges].sum(axis=1) >= 2)
            if not grow.any():
                return mask, split
            mask |= grow


def loop_subdivide(vertices, faces):
    """One global step of Loop subdivision (boundary rules included).

    Parameters
    ----------
    vertices : (N, 3) array
    faces : (T, 3) int array

    Returns
    -------
    vertices : (N + E, 3) float64
        The N vertex points (type 1, same order) followed by the E edge points (type 2) in
        the order of the sorted unique edge list.
    faces : (4T, 3) int32
        Each triangle (a, b, c) becomes (a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca).
    """
    v = np.asarray(vertices, dtype=np.float64)
    topo = Topology(v, faces)
    new_v = np.vstack([topo.vertex_stencil @ v, topo.edge_stencil @ v])
    return new_v, _children(topo.faces, topo.tri_edges + len(v)).astype(np.int32)


def _children(tris, mids):
    """The four Loop children of triangles `tris` with edge-point ids `mids` (ab, bc, ca)."""
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    ab, bc, ca = mids[:, 0], mids[:, 1], mids[:, 2]
    return np.concatenate([np.column_stack([a, ab, ca]), np.column_stack([b, bc, ab]),
                           np.column_stack([c, ca, bc]), np.column_stack([ab, bc, ca])])


@dataclass
class Refinement:
    """A locally subdivided configuration of a coarse mesh.

    Attributes
    ----------
    tri_mask : (T,) bool
        Subdivided coarse triangles (after closure).
    keys : (N', ) int64
        Fine node -> coarse vertex id, or n_coarse + coarse edge id for an edge point.
    prolong : (N', N) CSR
        Fine rest = prolong @ coarse rest; also maps coarse displacements.
    mesh : Mesh
        The fine mesh at rest with the coarse constants (K'h, K'm applied by scale_area).
    area_nodes : (A,) int64
        Fine nodes inside the subdivided area (mass m', home constant K'h, level 1).
    area_edges : (B,) int64
        Fine edges of subdivided triangles (constant K'm).
    n_area_coarse : int
        N: coarse nodes of the area before subdivision.
    coarse_kh : (N',) float64
        Home constants of the fine nodes before K'h is applied [N/m].
    coarse_km : (B,) float64
        Mesh constants of the area edges before K'm is applied [N/m].
    """

    tri_mask: np.ndarray
    keys: np.ndarray
    prolong: sp.csr_matrix
    mesh: Mesh
    area_nodes: np.ndarray
    area_edges: np.ndarray
    n_area_coarse: int
    coarse_kh: np.ndarray
    coarse_km: np.ndarray

    @property
    def n_area_fine(self):
        """N': nodes of the area after subdivision."""
        return len(self.area_nodes)

    def scale_area(self, kh_scale, km_scale, mesh=None):
        """Set K'h = kh_scale * Kh on area nodes and K'm = km_scale * Km on area edges."""
        m = self.mesh if mesh is None else mesh
        m.node_kh[self.area_nodes] = kh_scale * self.coarse_kh[self.area_nodes]
        m.edge_km[self.area_edges] = km_scale * self.coarse_km


def refine(coarse, topo, tri_mask):
    """Build the configuration of `coarse` (a Mesh at rest) with `tri_mask` subdivided.

    Masses: every node of the area gets m' = (sum of the area's coarse masses) / N', which is
    m N / N' for uniform masses (paper eq. 3); damping is shared out the same way so that the
    area's total damping, like its mass, is unchanged. Home constants of area nodes and the
    mesh constants of edges of subdivided triangles start at the coarse values (call
    `Refinement.scale_area` for K'h, K'm); crack edges and everything outside keep theirs.
    """
    mask, split = topo.close(tri_mask)
    n = coarse.n_nodes
    split_ids = np.flatnonzero(split)
    emap = np.full(len(topo.edges), -1, dtype=np.int64)
    emap[split_ids] = n + np.arange(len(split_ids))
    faces = topo.faces
    inside = faces[mask]
    children = _children(inside, emap[topo.tri_edges[mask]])
    out_ids = np.flatnonzero(~mask)
    nsplit = split[topo.tri_edges[out_ids]]
    keep = faces[out_ids[nsplit.sum(axis=1) == 0]]
    crack_rows = out_ids[nsplit.sum(axis=1) == 1]
    side = np.argmax(split[topo.tri_edges[crack_rows]], axis=1)
    rot = faces[crack_rows[:, None], (side[:, None] + np.arange(3)[None, :]) % 3]
    mid = emap[topo.tri_edges[crack_rows, side]]
    cracks = np.concatenate([np.column_stack([rot[:, 0], mid, rot[:, 2]]),
                             np.column_stack([mid, rot[:, 1], rot[:, 2]])])
    fine_faces = np.concatenate([keep, cracks, children]).astype(np.int32)
    n_fine = n + len(split_ids)

    area_vertices = np.unique(inside)
    is_area_vertex = np.zeros(n, dtype=bool)
    is_area_vertex[area_vertices] = True
    # Prolongation: identity outside, Loop vertex rows for area vertices, edge rows after.
    ident = sp.diags(np.where(is_area_vertex, 0.0, 1.0)).tocsr()
    vrows = sp.diags(is_area_vertex.astype(np.float64)) @ topo.vertex_stencil
    prolong = sp.vstack([ident + vrows, topo.edge_stencil[split_ids]]).tocsr()
    prolong.eliminate_zeros()
    rest = prolong @ coarse.node_rest

    area_nodes = np.concatenate([area_vertices, n + np.arange(len(split_ids))])
    mass = np.concatenate([coarse.node_mass, np.zeros(len(split_ids))])
    damping = np.concatenate([coarse.node_damping, np.zeros(len(split_ids))])
    kh = np.concatenate([coarse.node_kh, np.zeros(len(split_ids))])
    if len(area_nodes):
        mass[area_nodes] = coarse.node_mass[area_vertices].sum() / len(area_nodes)
        damping[area_nodes] = coarse.node_damping[area_vertices].sum() / len(area_nodes)
        kh[area_nodes] = coarse.node_kh[area_vertices].mean()
    level = np.zeros(n_fine, dtype=np.int8)
    level[area_nodes] = 1

    edges = edges_of(fine_faces)
    ecode = edges[:, 0].astype(np.int64) * n_fine + edges[:, 1]
    cedges = edges_of(children)
    area_edges = np.searchsorted(ecode, cedges[:, 0].astype(np.int64) * n_fine + cedges[:, 1])
    # Constants of every fine edge: a coarse edge keeps its Km; a half of a split edge and
    # an interior edge of a subdivided triangle get the Km of its coarse parent triangle's
    # edges (uniform here), crack edges the Km of the edge they cross.
    km = np.full(len(edges), float(np.mean(coarse.edge_km)))
    both_coarse = edges[:, 1] < n
    km[both_coarse] = coarse.edge_km[topo.edge_id(edges[both_coarse, 0],
                                                  edges[both_coarse, 1])]
    rest_len = np.linalg.norm(rest[edges[:, 1]] - rest[edges[:, 0]], axis=1)
    keys = np.concatenate([np.arange(n), n + split_ids]).astype(np.int64)
    mesh = Mesh(node_rest=rest, node_pos=rest.copy(), node_vel=np.zeros_like(rest),
                node_mass=mass, node_kh=kh.copy(), node_damping=damping, node_level=level,
                edge_nodes=edges, edge_rest_length=rest_len, edge_km=km,
                tri_nodes=fine_faces, law=coarse.law)
    return Refinement(tri_mask=mask, keys=keys, prolong=prolong, mesh=mesh,
                      area_nodes=area_nodes, area_edges=area_edges,
                      n_area_coarse=len(area_vertices), coarse_kh=kh,
                      coarse_km=km[area_edges].copy())


def coarse_refinement(coarse, topo):
    """The identity configuration (nothing subdivided) in the same form as `refine`."""
    return refine(coarse, topo, np.zeros(len(topo.faces), dtype=bool))


def identity_refinement(coarse):
    """The coarse mesh itself as a configuration, built without any Loop machinery (for
    scenes with subdivision off)."""
    n = coarse.n_nodes
    return Refinement(tri_mask=np.zeros(len(coarse.tri_nodes), dtype=bool),
                      keys=np.arange(n, dtype=np.int64), prolong=sp.identity(n, format='csr'),
                      mesh=coarse.copy(), area_nodes=np.zeros(0, dtype=np.int64),
                      area_edges=np.zeros(0, dtype=np.int64), n_area_coarse=0,
                      coarse_kh=coarse.node_kh.copy(), coarse_km=np.zeros(0))


def transfer_state(src, src_mesh, dst, dst_mesh, relax=None):
    """Move positions and velocities from configuration `src` to `dst` without a jump.

    Nodes present in both (same key) keep their displacement from rest and velocity. New
    nodes get the Loop prolongation of the coarse displacement and velocity, where a coarse
    vertex's displacement is that of its type-1 node in `src`. `relax` = (the Maxwell arms
    of `src`, those of `dst`) (`model.TissueState.node_relax`, a relaxing tissue's internal
    forces [N]) moves them the same way: kept by key, prolonged for new nodes.
    """
    n = dst.prolong.shape[1]
    u_src = src_mesh.node_pos - src_mesh.node_rest
    u_coarse = u_src[:n]
    v_coarse = src_mesh.node_vel[:n]
    u = dst.prolong @ u_coarse
    v = dst.prolong @ v_coarse
    common, i_src, i_dst = np.intersect1d(src.keys, dst.keys, assume_unique=True,
                                          return_indices=True)
    u[i_dst] = u_src[i_src]
    v[i_dst] = src_mesh.node_vel[i_src]
    dst_mesh.node_pos[:] = dst_mesh.node_rest + u
    dst_mesh.node_vel[:] = v
    if relax is not None and len(relax[0]):
        q = dst.prolong @ relax[0][:n]
        q[i_dst] = relax[0][i_src]
        relax[1][:] = q

