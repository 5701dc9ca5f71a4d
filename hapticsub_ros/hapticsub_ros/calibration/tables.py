"""The calibration's tables beyond the contact node's: node sampling, valence classes, the
per-node factors, and the tables the report compares (flat-patch table on a curved scene,
shape error by ratio). Pure numerics over `core.lut_calibration`; the job and the report use them.
"""
import numpy as np

from hapticsub_ros.core.statics.lut_calibration import ShapeReference, check_forces, \
    choose_ratio_for_shape
from hapticsub_ros.core.files.lut_files import parse_lut
from hapticsub_ros.core.files.lut import LookupTable
from hapticsub_ros.core.surface.subdivision import Topology

SHAPE_CANDIDATES = (0.25, 0.5, 1.0, 2.0, 4.0)
PAPER_RATIOS = (4.0, 1.0, 0.25)


def sample_nodes(coarse, first, count, *, margin=2):
    """`count` nodes spread over the surface (farthest-point sampling from `first`), each
    at least `margin` rings from the mesh boundary."""
    topo = Topology(coarse.node_rest, coarse.tri_nodes)
    boundary = np.unique(topo.edges[topo.boundary_edge])
    interior = topo.hops_from(boundary, margin) > margin if len(boundary) else \
        np.ones(coarse.n_nodes, dtype=bool)
    chosen = [int(first)]
    dist = np.linalg.norm(coarse.node_rest - coarse.node_rest[first], axis=1)
    while len(chosen) < count:
        candidates = np.where(interior, dist, -1.0)
        nxt = int(np.argmax(candidates))
        if candidates[nxt] <= 0:
            break
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(coarse.node_rest - coarse.node_rest[nxt],
                                               axis=1))
    return chosen


def node_curvature(coarse):
    """(N,) discrete curvature of the rest surface [1/m]: the mean over a node's neighbours
    of |n_i - n_j| / |x_i - x_j| (rest vertex normals)."""
    normals = coarse.vertex_normals()
    e = coarse.edge_nodes
    k = np.linalg.norm(normals[e[:, 0]] - normals[e[:, 1]], axis=1) / coarse.edge_rest_length
    total = np.bincount(e[:, 0], k, coarse.n_nodes) + np.bincount(e[:, 1], k, coarse.n_nodes)
    return total / np.maximum(np.diff(coarse.neighbours()[0]), 1)


def valence_representatives(coarse, contact, *, margin=2):
    """{valence: node} for the interior valences other than the contact node's.

    The representative is the class's typical node: the one whose curvature is closest to
    the class's median curvature (nearest to the contact node among equals), at least
    `margin` rings off the boundary.
    """
    topo = Topology(coarse.node_rest, coarse.tri_nodes)
    valence = np.diff(topo.offsets)
    boundary = np.unique(topo.edges[topo.boundary_edge])
    interior = topo.hops_from(boundary, margin) > margin if len(boundary) else \
        np.ones(coarse.n_nodes, dtype=bool)
    dist = np.linalg.norm(coarse.node_rest - coarse.node_rest[contact], axis=1)
    curvature = node_curvature(coarse)
    out = {}
    for v in sorted(set(valence[interior].tolist()) - {int(valence[contact])}):
        nodes = np.flatnonzero(interior & (valence == v))
        off = np.abs(curvature[nodes] - np.median(curvature[nodes]))
        typical = nodes[off <= off.min() * (1 + 1e-6) + 1e-12]
        out[int(v)] = int(typical[np.argmin(dist[typical])])
    return out


def check_points(coarse, node, table, rings, *, every=5):
    """What the job checks of a finished table at a sampled `node`: ({rings: [(x / L,
    K'h / Kh, K'm / Km)]}, grid) of the scene's table (the class of the node's valence,
    times the node's factor where the table has one), at every `every`-th grid point and,
    where the table has node factors, half-way between their grid points (where their
    interpolation is worst)."""
    lut = LookupTable(parse_lut('calibration', 'lut.', table))
    valence = int(np.diff(coarse.neighbours()[0])[node])
    grid = lut.grid[::every]
    if lut.node_grid is not None:
        grid = np.union1d(grid, 0.5 * (lut.node_grid[1:] + lut.node_grid[:-1]))
    return {k: [(x, *lut(k, x, valence, node=node)) for x in grid] for k in rings}, grid


# The node factors' grid. The factors are smooth in x / L (on the shipped curved meshes
# one minimum near x / L = 0.3, second differences up to 2e-3 per 0.02 at the small end);
# an 11-point uniform grid left 0.4% between its points, these 17 (0.03-0.05 apart below
# x / L = 0.6, 0.1 above) about 0.1%.
NODE_GRID = np.array([0.02, 0.05, 0.08, 0.12, 0.16, 0.2, 0.25, 0.3, 0.35, 0.4, 0.46, 0.52, 0.6,
                      0.7, 0.8, 0.9, 1.0])


def symmetry_classes(coarse, nodes):
    """`nodes` grouped by a signature a mesh symmetry preserves (valence and the sorted
    distances to every node, to 1e-6 L): the nodes of a group have the same press
    problem up to a rigid motion, so one calibration serves them all."""
    valence = np.diff(coarse.neighbours()[0])
    scale = coarse.element_size()
    groups = {}
    for n in nodes:
        d = np.sort(np.linalg.norm(coarse.node_rest - coarse.node_rest[n], axis=1))
        key = (int(valence[n]), np.round(d / scale, 6).tobytes())
        groups.setdefault(key, []).append(int(n))
    return list(groups.values())


def node_correction_classes(coarse, calibrated, *, max_classes=1000):
    """The node classes the `node_corrections` calibrate: (groups, provenance). Every
    interior node not already calibrated (nor symmetric to one), grouped by
    `symmetry_classes`; no groups (provenance 'skipped') beyond `max_classes`."""
    topo = Topology(coarse.node_rest, coarse.tri_nodes)
    boundary = set(np.unique(topo.edges[topo.boundary_edge]).tolist())
    nodes = [n for n in range(coarse.n_nodes) if n not in boundary]
    groups = [g for g in symmetry_classes(coarse, nodes)
              if not set(g) & {int(c) for c in calibrated}]
    prov = {'interior_nodes': len(nodes), 'classes': len(groups)}
    if len(groups) > max_classes:
        prov['skipped'] = f'{len(groups)} node classes > {max_classes}'
        return [], prov
    return groups, prov


def node_corrections_from_rows(coarse, table, rings, groups, rows, *, grid=NODE_GRID,
                               log=print):
    """The `node_corrections` of a table from each class's K'h / Kh on `grid` (`rows`, None
    where the class's press has no solution): the class's own over its valence class
    table's. Returns {'node_corrections': mapping, '_provenance': dict}; nodes without a
    solution keep their class table (listed under 'uncorrected')."""
    lut = LookupTable(parse_lut('calibration', 'lut.', table))
    valence = np.diff(coarse.neighbours()[0])
    prov = {'grid_points': len(grid), 'rings': int(rings), 'classes': len(groups),
            'uncorrected': []}
    factors = {}
    for group, row in zip(groups, rows):
        if row is None:
            prov['uncorrected'].extend(group)
            continue
        base = np.array([lut(rings, x, int(valence[group[0]]))[0] for x in grid])
        for m in group:
            factors[m] = list(np.asarray(row) / base)
    prov['nodes'] = len(factors)  # (no run time here: the file must not depend on it)
    if not prov['uncorrected']:
        del prov['uncorrected']   # an empty list has no type as a ROS parameter
    if factors:
        spread = np.array(list(factors.values()))
        prov['factor_range'] = [float(spread.min()), float(spread.max())]
        log(f'node factors {spread.min():.4f} .. {spread.max():.4f} over {len(factors)} '
            f'nodes')
    doc = {'mesh_fingerprint': coarse.fingerprint(), 'x_over_l': [float(x) for x in grid],
           f'ring{rings}': {f'node_{m}': [round(float(v), 9) for v in factors[m]]
                            for m in sorted(factors)}}
    return {'node_corrections': doc, '_provenance': prov} if factors else \
        {'_provenance': prov}


def flat_table_error(cal, tissue, grid, rings=(1, 2)):
    """Force error of the tissue's flat-patch table used on `cal`'s (curved) scene.

    Returns {rings: relative error array} or {} when the tissue has no flat-patch table.
    """
    table = tissue.lut.get('flat_patch')
    if table is None:
        return {}
    fc = cal.coarse_force(grid)
    out = {}
    for k in rings:
        if k not in table.kh_scale:
            continue
        points = [(x, float(np.interp(x, table.x_over_l, table.kh_scale[k])),
                   float(np.interp(x, table.x_over_l, table.km_scale[k]))) for x in grid]
        out[k] = np.array(check_forces(cal, k, points)) / fc - 1.0
    return out


def shape_table(cal, grid, rings, ratios):
    """Shape error of each fixed ratio's calibration: {q: errors over grid}."""
    reference = ShapeReference(cal)
    _best, results = choose_ratio_for_shape(cal, rings, grid, ratios, reference=reference)
    return {q: r[2] for q, r in results.items()}
