"""Small meshes and tissues shared by the core tests."""
import numpy as np

from hapticsub_ros.core.surface.mesh import flat_patch, hemisphere, make_mesh
from hapticsub_ros.core.surface.subdivision import Topology, refine

L = 0.03       # [m] the paper's element size
KH = 60.0      # [N/m] the paper's 0.06 N/mm
KM = 60.0      # [N/m]
MASS = 1e-3    # [kg] per node
DAMP = 0.05    # [N s/m] per node


def patch(rings=4, *, kh=KH, km=KM, mass=MASS, damping=DAMP):
    v, f = flat_patch(rings, L)
    return make_mesh(v, f, kh=kh, km=km, mass=mass, damping=damping, source='patch')


def dome(subdivisions=2, radius=0.1, *, kh=KH, km=KM, mass=MASS, damping=DAMP):
    v, f = hemisphere(subdivisions, radius)
    return make_mesh(v, f, kh=kh, km=km, mass=mass, damping=damping, source='dome')


def perturbed(mesh, scale, seed=0):
    rng = np.random.default_rng(seed)
    m = mesh.copy()
    m.node_pos += scale * rng.standard_normal(m.node_pos.shape)
    return m


def ring_refinement(coarse, rings, node=0):
    """(topology, refinement) of `coarse` with the `rings`-ring area of `node` subdivided."""
    topo = Topology(coarse.node_rest, coarse.tri_nodes)
    return topo, refine(coarse, topo, topo.ring_triangles(node, rings))
