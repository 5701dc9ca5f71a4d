"""Loop subdivision, global and local: stencils, topology, mass, constants, state transfer."""
import math

import numpy as np
import pytest

from hapticsub_ros.core.surface.mesh import edges_of, icosphere, validate
from hapticsub_ros.core.surface.subdivision import Topology, loop_beta, loop_subdivide, refine, \
    transfer_state, coarse_refinement

from meshes import dome, patch, perturbed, ring_refinement


def reference_loop(vertices, faces):
    """Loop (1987) written the plain way, dict by dict, as an independent check."""
    v = [np.asarray(p, dtype=float) for p in vertices]
    edge_faces, nbrs = {}, {i: set() for i in range(len(v))}
    for t, (a, b, c) in enumerate(faces):
        for x, y, z in ((a, b, c), (b, c, a), (c, a, b)):
            edge_faces.setdefault(frozenset((x, y)), []).append(z)
            nbrs[x].add(y)
            nbrs[y].add(x)
    boundary = {e for e, opp in edge_faces.items() if len(opp) == 1}
    new_vertex = []
    for i, p in enumerate(v):
        bn = [j for j in nbrs[i] if frozenset((i, j)) in boundary]
        if bn:
            new_vertex.append(0.75 * p + 0.125 * (v[bn[0]] + v[bn[1]]))
        else:
            k = len(nbrs[i])
            beta = (5 / 8 - (3 / 8 + math.cos(2 * math.pi / k) / 4) ** 2) / k
            new_vertex.append((1 - k * beta) * p + beta * sum(v[j] for j in nbrs[i]))
    edge_point = {}
    for e, opp in edge_faces.items():
        a, b = sorted(e)
        if len(opp) == 1:
            edge_point[(a, b)] = 0.5 * (v[a] + v[b])
        else:
            edge_point[(a, b)] = 3 / 8 * (v[a] + v[b]) + 1 / 8 * (v[opp[0]] + v[opp[1]])
    return np.array(new_vertex), edge_point


@pytest.mark.parametrize('name', ['closed', 'boundary'])
def test_global_loop_matches_reference_stencils(name):
    if name == 'closed':
        v, f = icosphere(1, 1.0)
    else:
        m = perturbed(dome(2), 0.003, seed=3)
        v, f = m.node_pos, m.tri_nodes
    new_v, new_f = loop_subdivide(v, f)
    ref_vertex, ref_edge = reference_loop(v, f)
    np.testing.assert_allclose(new_v[:len(v)], ref_vertex, atol=1e-14)
    edges = edges_of(f)
    for k, (a, b) in enumerate(edges):
        np.testing.assert_allclose(new_v[len(v) + k], ref_edge[(a, b)], atol=1e-14)
    assert len(new_f) == 4 * len(f)
    validate(new_v, new_f, source='loop')


def test_loop_beta_is_three_sixteenths_for_valence_three_and_one_sixteenth_for_six():
    assert loop_beta(3) == pytest.approx(3 / 16)
    assert loop_beta(6) == pytest.approx(1 / 16)


def test_global_loop_keeps_a_closed_mesh_closed_and_its_vertices_converge():
    v, f = icosphere(1, 1.0)
    n0 = len(v)
    moves, prev = [], v[:n0]
    for _ in range(4):
        v, f = loop_subdivide(v, f)
        assert _euler(v, f) == 2
        moves.append(np.abs(v[:n0] - prev).max())
        prev = v[:n0]
    # Type-1 points approach the limit surface geometrically (sub-dominant eigenvalue 1/4
    # at regular vertices, smaller steps at the valence-5 ones).
    assert all(later < 0.6 * earlier for earlier, later in zip(moves, moves[1:]))


def _euler(v, f):
    return len(v) - len(edges_of(f)) + len(f)


def _boundary_edges(f):
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return uniq[counts == 1]


@pytest.mark.parametrize('rings', [1, 2, 3])
@pytest.mark.parametrize('shape', ['patch', 'dome'])
def test_local_subdivision_is_a_manifold_without_cracks_or_t_junctions(shape, rings):
    coarse = patch(5) if shape == 'patch' else dome(2)
    topo, ref = ring_refinement(coarse, rings)
    fine = ref.mesh
    validate(fine.node_rest, fine.tri_nodes, source='local')
    assert _euler(fine.node_rest, fine.tri_nodes) == _euler(coarse.node_rest, coarse.tri_nodes)
    # A crack or a T-junction shows up as an interior edge used by one triangle only: the
    # fine boundary must be the coarse boundary (with split boundary edges halved).
    coarse_bnd = _boundary_edges(coarse.tri_nodes)
    fine_bnd = _boundary_edges(fine.tri_nodes)
    keys = ref.keys
    n = coarse.n_nodes
    for a, b in fine_bnd:
        ends = [keys[a], keys[b]]
        coarse_ends = set()
        for k in ends:
            coarse_ends |= {int(k)} if k < n else set(map(int, topo.edges[k - n]))
        assert len(coarse_ends) == 2 and tuple(sorted(coarse_ends)) in set(
            map(tuple, coarse_bnd.tolist())), f'fine boundary edge {a, b} is off the boundary'


@pytest.mark.parametrize('rings', [1, 2])
def test_local_subdivision_equals_global_loop_inside_the_area(rings):
    coarse = perturbed(dome(2), 0.002, seed=11)
    coarse.node_rest = coarse.node_pos.copy()
    _topo, ref = ring_refinement(coarse, rings)
    global_v, _ = loop_subdivide(coarse.node_rest, coarse.tri_nodes)
    area = ref.area_nodes
    # Keys are the global Loop numbering: vertex points first, then edge points by edge id.
    np.testing.assert_allclose(ref.mesh.node_rest[area], global_v[ref.keys[area]], atol=1e-15)
    outside = np.setdiff1d(np.arange(ref.mesh.n_nodes), area)
    np.testing.assert_array_equal(ref.mesh.node_rest[outside], coarse.node_rest[outside])


def test_mass_is_conserved_and_shared_as_m_n_over_n_prime():
    coarse = patch(5)
    _topo, ref = ring_refinement(coarse, 2)
    fine = ref.mesh
    assert fine.node_mass.sum() == pytest.approx(coarse.node_mass.sum(), rel=1e-14)
    n, n_prime = ref.n_area_coarse, ref.n_area_fine
    assert (n, n_prime) == (19, 61)
    np.testing.assert_allclose(fine.node_mass[ref.area_nodes], coarse.node_mass[0] * n / n_prime)
    assert fine.node_damping.sum() == pytest.approx(coarse.node_damping.sum(), rel=1e-14)
    assert set(np.unique(fine.node_level[ref.area_nodes])) == {1}
    assert fine.node_level.sum() == n_prime


def test_area_constants_and_crack_edges():
    coarse = patch(5)
    _topo, ref = ring_refinement(coarse, 1)
    ref.scale_area(0.5, 0.25)
    fine = ref.mesh
    assert np.all(fine.node_kh[ref.area_nodes] == 30.0)
    outside = np.setdiff1d(np.arange(fine.n_nodes), ref.area_nodes)
    assert np.all(fine.node_kh[outside] == 60.0)
    assert np.all(fine.edge_km[ref.area_edges] == 15.0)
    others = np.setdiff1d(np.arange(fine.n_edges), ref.area_edges)
    assert np.all(fine.edge_km[others] == 60.0)
    # 1-ring on the regular patch: 6 triangles split, 6 crack triangle pairs, 6 crack edges.
    crack = [e for e in others if max(fine.edge_nodes[e]) >= coarse.n_nodes]
    assert len(crack) == 6
    assert len(fine.tri_nodes) == len(coarse.tri_nodes) - 6 - 6 + 24 + 12


def test_nearby_contacts_never_subdivide_a_region_twice():
    coarse = patch(5)
    topo = Topology(coarse.node_rest, coarse.tri_nodes)
    a, b = topo.ring_triangles(0, 2), topo.ring_triangles(1, 2)
    assert (a & b).any()
    union = refine(coarse, topo, a | b)
    # Every split edge gives exactly one fine node, every area triangle exactly four.
    assert len(np.unique(union.keys)) == len(union.keys)
    split = np.zeros(len(topo.edges), dtype=bool)
    split[topo.tri_edges[union.tri_mask].ravel()] = True
    assert union.mesh.n_nodes == coarse.n_nodes + split.sum()
    assert union.mesh.node_level.max() == 1
    validate(union.mesh.node_rest, union.mesh.tri_nodes, source='union')
    assert union.mesh.node_mass.sum() == pytest.approx(coarse.node_mass.sum())


def test_outside_triangle_with_two_split_edges_joins_the_area():
    coarse = patch(4)
    topo = Topology(coarse.node_rest, coarse.tri_nodes)
    mask = np.zeros(len(coarse.tri_nodes), dtype=bool)
    # Split the two neighbours of triangle 0 across two of its sides: triangle 0 would then
    # have two split edges, and the closure must take it into the area.
    sides = topo.tri_edges[0, :2]
    for e in sides:
        mask[[t for t in topo.edge_tris[e] if t not in (0, -1)]] = True
    assert not mask[0] and mask.sum() == 2
    closed, split = topo.close(mask)
    assert closed[0]
    outside = ~closed
    assert (split[topo.tri_edges[outside]].sum(axis=1) <= 1).all()
    fine = refine(coarse, topo, mask).mesh
    validate(fine.node_rest, fine.tri_nodes, source='closure')


def test_subdivide_then_coarsen_returns_the_original_mesh_and_state():
    coarse = patch(5)
    topo = Topology(coarse.node_rest, coarse.tri_nodes)
    base = coarse_refinement(coarse, topo)
    state = perturbed(coarse, 0.002, seed=5)
    base.mesh.node_pos[:] = state.node_pos
    base.mesh.node_vel[:] = 0.01
    fine = refine(coarse, topo, topo.ring_triangles(0, 2))
    transfer_state(base, base.mesh, fine, fine.mesh)
    back = coarse_refinement(coarse, topo)
    transfer_state(fine, fine.mesh, back, back.mesh)
    np.testing.assert_array_equal(back.mesh.tri_nodes, coarse.tri_nodes)
    np.testing.assert_array_equal(back.mesh.edge_nodes, coarse.edge_nodes)
    np.testing.assert_allclose(back.mesh.node_rest, coarse.node_rest)
    np.testing.assert_allclose(back.mesh.node_pos, state.node_pos, atol=1e-15)
    np.testing.assert_allclose(back.mesh.node_vel, 0.01)


def test_refined_state_is_the_loop_surface_of_the_deformed_mesh():
    """No jump: new nodes sit on the subdivided deformed surface (fine = P coarse)."""
    coarse = dome(2)
    topo = Topology(coarse.node_rest, coarse.tri_nodes)
    base = coarse_refinement(coarse, topo)
    base.mesh.node_pos[:] = perturbed(coarse, 0.002, seed=8).node_pos
    fine = refine(coarse, topo, topo.ring_triangles(0, 2))
    transfer_state(base, base.mesh, fine, fine.mesh)
    new = np.arange(coarse.n_nodes, fine.mesh.n_nodes)
    np.testing.assert_allclose(fine.mesh.node_pos[new], (fine.prolong @ base.mesh.node_pos)[new],
                               atol=1e-15)
    jump = np.linalg.norm(fine.mesh.node_pos[:coarse.n_nodes] - fine.mesh.node_rest[
        :coarse.n_nodes] - (base.mesh.node_pos - base.mesh.node_rest), axis=1)
    assert jump.max() < 1e-15  # type-1 nodes keep their displacement exactly
