"""The calibration job shared by `hapticsub calibrate` and the `calibration` node.

Both call `calibrate_tissue` with the same options, so they write identical files.
"""
import os

import numpy as np

from hapticsub_ros.calibration.tables import SHAPE_CANDIDATES, node_corrections_entry, \
    sampled_node_errors, valence_representatives
from hapticsub_ros.core.lut_calibration import Calibrator, NoSolution, SolveError, \
    choose_ratio_for_shape, default_grid, lut_entry
from hapticsub_ros.core.config import ConfigError, load_scene, load_tissue
from hapticsub_ros.core.tissue_files import lut_to_document, write_tissue
from hapticsub_ros.core.errors import HapticsubError
from hapticsub_ros.core.statics import StaticsError


class CalibrationError(HapticsubError, RuntimeError):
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
    try:
        return _calibrate(tissue, scene, output=output, report_dir=report_dir, rings=rings,
                          points=points, ratio=ratio, log=log)
    except (SolveError, StaticsError) as exc:
        raise CalibrationError(f'calibrating tissue {tissue.name} ({tissue.path}) on scene '
                               f'{scene.name}: {exc}') from None


def _calibrate(tissue, scene, *, output, report_dir, rings, points, ratio, log):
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
    if scene.node_corrections and scene.rings in rings:
        calibrated = [scene.contact_node] + list(table['provenance'].get('valence_nodes',
                                                                         {}).values())
        table.update(node_corrections_entry(coarse, table, scene.rings, q, calibrated,
                                            log=log))
        table['provenance']['node_corrections'] = table.pop('_provenance')
    if scene.calibration_samples > 1:
        spread = sampled_node_errors(coarse, scene.contact_node, scene.calibration_samples,
                                     table, rings)
        for node, errors in spread.items():
            log(f'table used at node {node} (valence {valence[node]}): force error up to ' +
                ', '.join(f'{e * 100:.2f}% ({k} rings)' for k, e in errors.items()))
        table['provenance']['sampled_node_max_force_error'] = {
            int(n): {f'rings_{k}': float(e) for k, e in errors.items()}
            for n, errors in spread.items()}
    luts = {name: lut_to_document(t) for name, t in tissue.lut.items() if name != scene.name}
    luts[scene.name] = table
    luts = dict(sorted(luts.items()))
    path = write_tissue(output or default_output(tissue, log), tissue, luts)
    log(f'wrote {path}')
    if report_dir:
        from hapticsub_ros.calibration.report import write_report  # matplotlib: only here
        write_report(report_dir, cal, scene, tissue, grid, log=log)
    return path


def default_output(tissue, log=print):
    """The tissue file itself in a source checkout; from an install space (which the next
    `colcon build` overwrites) the same name in the user's folder, said in the log."""
    from hapticsub_ros.core.config import installed, user_dir
    if not installed() and os.access(tissue.path, os.W_OK):
        return tissue.path
    folder = user_dir('tissue')
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, os.path.basename(tissue.path))
    log(f'{tissue.path} is in the install space: writing the table to {path} (found by the '
        f'name {tissue.name!r} from now on; pass --output to choose)')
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
