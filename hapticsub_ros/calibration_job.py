"""The calibration job shared by `hapticsub calibrate` and the `calibration` node.

Both call `calibrate_tissue` with the same options, so they write identical files.
"""
import os

import numpy as np

from hapticsub_ros.core.calibration import Calibrator, NoSolution, ShapeReference, \
    check_force, choose_ratio_for_shape, default_grid, lut_entry
from hapticsub_ros.core.config import ConfigError, load_scene, load_tissue, lut_to_document, \
    write_tissue

SHAPE_CANDIDATES = (0.25, 0.5, 1.0, 2.0, 4.0)
PAPER_RATIOS = (4.0, 1.0, 0.25)


class CalibrationError(RuntimeError):
    """The calibration could not produce a complete table."""


def parse_ratio(text):
    """'paper' (q = Km / Kh), 'shape' (chosen for shape), or a positive number."""
    if text in ('paper', 'shape'):
        return text
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"ratio must be 'paper', 'shape' or a number > 0, got {text!r}") \
            from None
    if not value > 0:
        raise ConfigError(f'ratio must be > 0, got {value:g}')
    return value


def calibrate_tissue(tissue_name, scene_name, *, output='', report_dir='', rings=(1, 2, 3),
                     points=50, ratio='paper', log=print):
    """Calibrate `tissue_name` on `scene_name`, write the tissue file; return its path.

    The file keeps the tissue's tables for other scenes and replaces this scene's.
    """
    if points < 40:
        raise ConfigError(f'points must be >= 40 (the table grid), got {points}')
    tissue = load_tissue(tissue_name)
    scene = load_scene(scene_name)
    coarse = scene.build_mesh(tissue)
    cal = Calibrator(coarse, scene.contact_node)
    grid = default_grid(points)
    q = _ratio(cal, ratio, max(rings), log)
    log(f'calibrating {tissue.name} on {scene.name}: {coarse.n_nodes} nodes, '
        f'L = {cal.element_size * 1e3:.2f} mm, rings {list(rings)}, q = {q:g}, '
        f'{points} points')
    result = cal.run(grid, rings=rings, ratios=[q])
    try:
        table = lut_entry(result, rings, q)
    except NoSolution as exc:
        raise CalibrationError(f'{tissue.path} on {scene.path}: {exc}') from None
    table['provenance'].update(scene=scene.name, scene_file=os.path.basename(scene.path),
                               geometry={k: v for k, v in scene.geometry.items()},
                               ratio_mode=str(ratio))
    valence = np.diff(coarse.neighbours()[0])
    table['provenance']['contact_valence'] = int(valence[scene.contact_node])
    classes = {}
    for v, node in valence_representatives(coarse, scene.contact_node).items():
        log(f'calibrating valence {v} at node {node}')
        other = Calibrator(coarse, node).run(grid, rings=rings, ratios=[q])
        try:
            classes[v] = lut_entry(other, rings, q)
        except NoSolution as exc:
            raise CalibrationError(f'{tissue.path} on {scene.path}, node {node}: {exc}') \
                from None
        table['provenance'].setdefault('valence_nodes', {})[int(v)] = int(node)
    if classes:
        table['by_valence'] = {f'valence_{v}': {k: e for k, e in entry.items()
                                                if k.startswith('ring')}
                               for v, entry in sorted(classes.items())}
    if scene.calibration_samples > 1:
        spread = sampled_node_errors(coarse, scene.contact_node, scene.calibration_samples,
                                     table, rings)
        for node, err in spread.items():
            log(f'table used at node {node} (valence {valence[node]}): force error up to '
                f'{err * 100:.2f}%')
        table['provenance']['sampled_node_max_force_error'] = {
            int(n): float(e) for n, e in spread.items()}
    luts = {name: lut_to_document(t) for name, t in tissue.lut.items() if name != scene.name}
    luts[scene.name] = table
    luts = dict(sorted(luts.items()))
    path = write_tissue(output or tissue.path, tissue, luts)
    log(f'wrote {path}')
    if report_dir:
        from hapticsub_ros.calibration_report import write_report
        write_report(report_dir, cal, scene, tissue, grid, log=log)
    return path


def _ratio(cal, ratio, rings, log):
    mode = parse_ratio(ratio) if isinstance(ratio, str) else float(ratio)
    if mode == 'paper':
        return cal.km / cal.kh
    if mode == 'shape':
        best, results = choose_ratio_for_shape(cal, rings, default_grid(10), SHAPE_CANDIDATES)
        log('shape error (mean RMS displacement difference / depth) by q: ' + ', '.join(
            f'{q:g}: {np.nanmean(r[2]):.2e}' for q, r in results.items()))
        return best
    return float(mode)


def sample_nodes(coarse, first, count, *, margin=2):
    """`count` nodes spread over the surface (farthest-point sampling from `first`), each
    at least `margin` rings from the mesh boundary."""
    from hapticsub_ros.core.subdivision import Topology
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
    from hapticsub_ros.core.subdivision import Topology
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


def sampled_node_errors(coarse, node, count, table, rings, *, every=5):
    """Largest force error of the scene's table (the class of each node's valence) used at
    the other sampled nodes (every `every`-th grid point): {node: relative error}."""
    from hapticsub_ros.core.config import _parse_lut
    from hapticsub_ros.core.lut import LookupTable
    lut = LookupTable(_parse_lut('calibration', 'lut.', table))
    valence = np.diff(coarse.neighbours()[0])
    grid = lut.grid[::every]
    out = {}
    for other in sample_nodes(coarse, node, count)[1:]:
        cal = Calibrator(coarse, other)
        fc = cal.coarse_force(grid)
        worst = 0.0
        for k in rings:
            for x, f in zip(grid, fc):
                a, b = lut(k, x, int(valence[other]))
                worst = max(worst, abs(check_force(cal, k, x, a, b) / f - 1.0))
        out[other] = worst
    return out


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
        errors = []
        for x, f in zip(grid, fc):
            kh = float(np.interp(x, table.x_over_l, table.kh_scale[k]))
            km = float(np.interp(x, table.x_over_l, table.km_scale[k]))
            errors.append(check_force(cal, k, x, kh, km) / f - 1.0)
        out[k] = np.array(errors)
    return out


def shape_table(cal, grid, rings, ratios):
    """Shape error of each fixed ratio's calibration: {q: errors over grid}."""
    reference = ShapeReference(cal)
    _best, results = choose_ratio_for_shape(cal, rings, grid, ratios, reference=reference)
    return {q: r[2] for q, r in results.items()}
