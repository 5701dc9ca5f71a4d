"""Triangle meshes of the surface mass-spring model: topology, builders, loaders, checks.

A `Mesh` is what a builder or a loader makes: topology, rest geometry, constants, and a
state to start from (positions, velocities). The step kernels take it apart into a
`model.TissueModel` (`Mesh.model`) and a `model.TissueState`. Every array is
structure-of-arrays, named `<entity>_<quantity>`. Mesh files: `mesh_files.py`.
"""
from dataclasses import dataclass, field

import numpy as np

from hapticsub_ros.core.errors import HapticsubError
from hapticsub_ros.core.laws import LINEAR
from hapticsub_ros.core.limits import MAX_FLAT_PATCH_RINGS, MAX_ICOSPHERE_SUBDIVISIONS, MAX_NODES
from hapticsub_ros.core.model import TissueModel
from hapticsub_ros.core.springs import incidence_csr


class MeshError(HapticsubError, ValueError):
    """A mesh that cannot be simulated; the message names the source and the element."""


@dataclass
class Mesh:
    """A surface mass-spring mesh (paper section 2).

    Attributes
    ----------
    node_rest : (N, 3) float64
        Rest positions x0 [m].
    node_pos : (N, 3) float64
        Current positions x [m].
    node_vel : (N, 3) float64
        Velocities v [m/s].
    node_mass : (N,) float64
        Masses m [kg].
    node_kh : (N,) float64
        Home-spring constants Kh [N/m].
    node_damping : (N,) float64
        Velocity damping D [N s/m].
    node_level : (N,) int8
        Subdivision level (0 coarse, 1 inside a subdivided area).
    edge_nodes : (E, 2) int32
        End nodes of each mesh spring, i < j.
    edge_rest_length : (E,) float64
        Rest length r [m].
    edge_km : (E,) float64
        Mesh-spring constants Km [N/m].
    tri_nodes : (T, 3) int32
        Triangles, counter-clockwise seen from outside.
    law : laws.TissueLaw
        The springs' stiffening and the tissue's relaxation (default linear, elastic).
    """

    node_rest: np.ndarray
    node_pos: np.ndarray
    node_vel: np.ndarray
    node_mass: np.ndarray
    node_kh: np.ndarray
    node_damping: np.ndarray
    node_level: np.ndarray
    edge_nodes: np.ndarray
    edge_rest_length: np.ndarray
    edge_km: np.ndarray
    tri_nodes: np.ndarray
    law: object = LINEAR
    _csr: tuple = field(default=None, repr=False, compare=False)
    _inc: tuple = field(default=None, repr=False, compare=False)

    @property
    def n_nodes(self):
        """Number of nodes N."""
        return len(self.node_rest)

    @property
    def n_edges(self):
        """Number of mesh springs E."""
        return len(self.edge_nodes)

    def neighbours(self):
        """Node adjacency as CSR `(offsets (N+1,) int64, nodes (2E,) int32)`."""
        if self._csr is None:
            self._csr = adjacency_csr(self.n_nodes, self.edge_nodes)
        return self._csr

    def incidence(self):
        """Edges incident to each node as CSR `(offsets (N+1,) int64, edges (2E,) int32)`."""
        if self._inc is None:
            self._inc = incidence_csr(self.n_nodes, self.edge_nodes)
        return self._inc

    def model(self):
        """The mesh's structure and constants as the kernels take them (views of its own
        arrays, no copy): a `model.TissueModel`."""
        offsets, edges = self.incidence()
        law = self.law
        return TissueModel(self.node_rest, self.node_mass, self.node_kh, self.node_damping,
                           self.edge_nodes, self.edge_rest_length, self.edge_km, offsets,
                           edges, float(law.home_b), float(law.mesh_b),
                           float(law.relax_part), float(law.relax_tau))

    def copy(self):
        """Deep copy of arrays (the adjacency caches are shared: topology is immutable)."""
        out = Mesh(*(np.array(getattr(self, f)) for f in FIELDS), law=self.law)
        out._csr, out._inc = self._csr, self._inc
        return out

    def element_size(self):
        """Mean rest edge length L [m]."""
        return float(self.edge_rest_length.mean())

    def fingerprint(self):
        """A short hash of the rest mesh (triangles, and rest positions to 1e-4 L): what
        per-node calibration data is tied to."""
        import hashlib
        digest = hashlib.sha1(np.int64(self.n_nodes).tobytes())
        digest.update(np.ascontiguousarray(self.tri_nodes, dtype=np.int64).tobytes())
        grid = np.round(self.node_rest / (1e-4 * self.element_size())).astype(np.int64)
        digest.update(grid.tobytes())
        return digest.hexdigest()[:16]

    def displacement(self):
        """(N, 3) displacement x - x0 [m]."""
        return self.node_pos - self.node_rest

    def vertex_normals(self, positions=None):
        """(N, 3) unit area-weighted vertex normals of `positions` (default rest)."""
        return vertex_normals(self.node_rest if positions is None else positions,
                              self.tri_nodes)


FIELDS = ('node_rest', 'node_pos', 'node_vel', 'node_mass', 'node_kh', 'node_damping',
          'node_level', 'edge_nodes', 'edge_rest_length', 'edge_km', 'tri_nodes')


def edges_of(faces):
    """Unique undirected edges (E, 2) int32 with i < j, sorted, of a triangle list."""
    faces = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e.sort(axis=1)
    return np.unique(e, axis=0).astype(np.int32)


class EdgeIndex:
    """Edge ids of undirected node pairs, for the sorted unique edges of `edges_of`."""

    def __init__(self, edges, n_nodes):
        self.n_nodes = int(n_nodes)
        self.code = np.asarray(edges[:, 0], dtype=np.int64) * self.n_nodes + edges[:, 1]

    def __call__(self, a, b):
        """Ids of the edges (a, b), in either order (arrays or ints)."""
        a, b = np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        return np.searchsorted(self.code, lo * self.n_nodes + hi)


def adjacency_csr(n_nodes, edge_nodes):
    """CSR adjacency `(offsets, nodes)` of an undirected edge list."""
    e = np.asarray(edge_nodes, dtype=np.int64)
    src = np.concatenate([e[:, 0], e[:, 1]])
    dst = np.concatenate([e[:, 1], e[:, 0]])
    order = np.lexsort((dst, src))
    counts = np.bincount(src, minlength=n_nodes)
    offsets = np.zeros(n_nodes + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    return offsets, dst[order].astype(np.int32)


def vertex_normals(vertices, faces):
    """Unit area-weighted vertex normals (N, 3) of a triangle mesh."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norm > 0, norm, 1.0)


def make_mesh(vertices, faces, *, kh, km, mass, damping, source='mesh', law=LINEAR):
    """Build a `Mesh` at rest from geometry and uniform tissue constants.

    Parameters
    ----------
    vertices : (N, 3) array [m]
    faces : (T, 3) int array
    kh, km : float
        Home and mesh spring constants [N/m].
    mass : float
        Mass of every node [kg].
    damping : float
        Velocity damping of every node [N s/m].
    source : str
        Name used in error messages (a file path, or a builder name).
    law : laws.TissueLaw
        Stiffening and relaxation (default: linear, elastic).
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    validate(vertices, faces, source=source)
    edges = edges_of(faces)
    rest_len = np.linalg.norm(vertices[edges[:, 1]] - vertices[edges[:, 0]], axis=1)
    n = len(vertices)
    return Mesh(
        node_rest=vertices.copy(), node_pos=vertices.copy(), node_vel=np.zeros_like(vertices),
        node_mass=np.full(n, float(mass)), node_kh=np.full(n, float(kh)),
        node_damping=np.full(n, float(damping)), node_level=np.zeros(n, dtype=np.int8),
        edge_nodes=edges, edge_rest_length=rest_len, edge_km=np.full(len(edges), float(km)),
        tri_nodes=faces, law=law)


def validate(vertices, faces, *, source='mesh'):
    """Reject meshes that cannot be simulated, naming `source` and the first bad element.

    Checks: finite coordinates, indices in range, no degenerate (repeated-vertex or zero-area)
    triangles, no duplicate triangles, every edge shared by at most two triangles
    (edge-manifold), consistent orientation across shared edges, no unused vertex.
    """
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise MeshError(f'{source}: vertices must be a non-empty (N, 3) array, got {v.shape}')
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise MeshError(f'{source}: faces must be a non-empty (T, 3) array, got {f.shape}')
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if len(bad):
        raise MeshError(f'{source}: vertex {bad[0]} has a non-finite coordinate {v[bad[0]]}')
    bad = np.flatnonzero(((f < 0) | (f >= len(v))).any(axis=1))
    if len(bad):
        raise MeshError(f'{source}: triangle {bad[0]} {f[bad[0]].tolist()} indexes a vertex '
                        f'outside 0..{len(v) - 1}')
    bad = np.flatnonzero((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2]))
    if len(bad):
        raise MeshError(f'{source}: triangle {bad[0]} {f[bad[0]].tolist()} is degenerate '
                        '(repeated vertex)')
    area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    scale = max(float(np.ptp(v, axis=0).max()), 1e-300)
    bad = np.flatnonzero(area2 <= 1e-12 * scale * scale)
    if len(bad):
        raise MeshError(f'{source}: triangle {bad[0]} {f[bad[0]].tolist()} is degenerate '
                        '(zero area)')
    key = np.sort(f, axis=1)
    _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = np.sort(np.flatnonzero((key == key[first[np.argmax(counts > 1)]]).all(axis=1)))
        raise MeshError(f'{source}: triangle {dup[1]} duplicates triangle {dup[0]} '
                        f'{f[dup[0]].tolist()}')
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).astype(np.int64)
    tri_of = np.tile(np.arange(len(f)), 3)
    und = np.sort(directed, axis=1)
    code = und[:, 0] * len(v) + und[:, 1]
    uniq, inverse, counts = np.unique(code, return_inverse=True, return_counts=True)
    if (counts > 2).any():
        e = uniq[np.argmax(counts > 2)]
        tris = np.sort(tri_of[code == e])
        raise MeshError(f'{source}: edge ({e // len(v)}, {e % len(v)}) is shared by '
                        f'{len(tris)} triangles {tris.tolist()} (non-manifold)')
    dcode = directed[:, 0] * len(v) + directed[:, 1]
    _, dcounts = np.unique(dcode, return_counts=True)
    if (dcounts > 1).any():
        e = np.unique(dcode)[np.argmax(dcounts > 1)]
        raise MeshError(f'{source}: edge ({e // len(v)}, {e % len(v)}) is traversed twice in '
                        'the same direction (inconsistent triangle orientation)')
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    if not used.all():
        raise MeshError(f'{source}: vertex {np.flatnonzero(~used)[0]} belongs to no triangle')


def flat_patch(rings=6, element_size=0.03):
    """The paper's regular equilateral triangular mesh: a hexagon of `rings` rings.

    Node 0 sits at the origin; the patch lies in z = 0 with outward normal +z (the frame
    stylus_base of docs/nodes.md, Frames).
    It has 1 + 3 r (r + 1) nodes and 6 r^2 triangles.

    Returns
    -------
    vertices : (N, 3) float64 [m], faces : (T, 3) int32
    """
    if not 1 <= rings <= MAX_FLAT_PATCH_RINGS:
        raise MeshError(f'flat_patch: rings must be in 1..{MAX_FLAT_PATCH_RINGS} (at most '
                        f'{MAX_NODES} nodes, core/limits.py), got {rings}')
    # Axial hexagonal coordinates (a, b) with |a|, |b|, |a + b| <= rings, ring by ring, each
    # ring in increasing (a, b): for |a| < r only its two ends lo, hi reach max(|a|, |b|,
    # |a + b|) = r.
    coords = [(0, 0)]
    for r in range(1, rings + 1):
        for a in range(-r, r + 1):
            lo, hi = max(-r, -r - a), min(r, r - a)
            coords += [(a, b) for b in range(lo, hi + 1)] if abs(a) == r else [(a, lo), (a, hi)]
    index = {c: i for i, c in enumerate(coords)}
    ab = np.array(coords, dtype=np.float64)
    e1 = np.array([1.0, 0.0])
    e2 = np.array([0.5, np.sqrt(3.0) / 2.0])
    xy = element_size * (ab[:, :1] * e1 + ab[:, 1:] * e2)
    vertices = np.column_stack([xy, np.zeros(len(xy))])
    faces = []
    for (a, b), i in index.items():
        up = index.get((a + 1, b)), index.get((a, b + 1))
        if None not in up:
            faces.append((i, up[0], up[1]))
        down = index.get((a + 1, b - 1)), index.get((a + 1, b))
        if None not in down:
            faces.append((i, down[0], down[1]))
    return vertices, np.array(faces, dtype=np.int32)


def icosphere(subdivisions=2, radius=1.0):
    """Unit icosahedron refined `subdivisions` times (midpoints pushed to the sphere).

    A vertex sits at the north pole (0, 0, radius). Returns (vertices, faces), outward CCW.
    It has 10 4^s + 2 nodes.
    """
    if not 0 <= subdivisions <= MAX_ICOSPHERE_SUBDIVISIONS:
        raise MeshError(f'icosphere: subdivisions must be in 0..{MAX_ICOSPHERE_SUBDIVISIONS} '
                        f'(at most {MAX_NODES} nodes, core/limits.py), got {subdivisions}')
    t = (1.0 + 5.0 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
                  [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
                  [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
                  [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                  [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = v @ _rotation_to_z(v[5]).T
    for _ in range(subdivisions):
        edges = edges_of(f).astype(np.int64)
        mid = v[edges[:, 0]] + v[edges[:, 1]]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        lookup = EdgeIndex(edges, len(v))
        ab, bc, ca = (lookup(f[:, 0], f[:, 1]), lookup(f[:, 1], f[:, 2]),
                      lookup(f[:, 2], f[:, 0]))
        n = len(v)
        v = np.vstack([v, mid])
        f = np.concatenate([np.column_stack([f[:, 0], ab + n, ca + n]),
                            np.column_stack([f[:, 1], bc + n, ab + n]),
                            np.column_stack([f[:, 2], ca + n, bc + n]),
                            np.column_stack([ab + n, bc + n, ca + n])])
    return v * radius, f.astype(np.int32)


def hemisphere(subdivisions=2, radius=0.1):
    """The upper half of an icosphere, pole at the origin and centre at (0, 0, -radius).

    Triangles whose centroid lies above the equator are kept (pole at the origin, centre
    at (0, 0, -radius): docs/nodes.md, Frames).
    """
    v, f = icosphere(subdivisions, radius)
    keep = v[f].mean(axis=1)[:, 2] > 0.0
    f = f[keep]
    used = np.unique(f)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    pole = int(np.argmax(v[used, 2]))
    order = np.arange(len(used))
    order[[0, pole]] = order[[pole, 0]]
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    verts = v[used][order] - np.array([0.0, 0.0, radius])
    faces = inv[remap[f]]
    return verts, faces.astype(np.int32)


def _rotation_to_z(d):
    """Rotation matrix taking unit vector d to +z."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(d, z)
    s, c = np.linalg.norm(axis), float(d @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx
