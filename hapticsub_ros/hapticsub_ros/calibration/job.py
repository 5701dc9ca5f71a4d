"""The calibration job shared by `hapticsub calibrate` and the `calibration` node.

Both call `calibrate_tissue` with the same options, so they write identical files.
"""
import os

import numpy as np

from hapticsub_ros.calibration.ball_job import ball_inputs, ball_section, ball_tasks, \
    kept_tables, parse_radii
from hapticsub_ros.calibration.progress import Progress
from hapticsub_ros.calibration.tables import NODE_GRID, SHAPE_CANDIDATES, check_points, \
    node_correction_classes, node_corrections_from_rows, sample_nodes, \
    valence_representatives
from hapticsub_ros.calibration.work import Task, Work
from hapticsub_ros.core.statics.lut_calibration import Calibrator, NoSolution, SolveError, \
    choose_ratio_for_shape, default_grid, lut_entry
from hapticsub_ros.core.files.config import ConfigError, load_scene, load_tissue
from hapticsub_ros.core.files.lut import table_inputs
from hapticsub_ros.core.files.tissue_files import lut_to_document, tissue_document, write_tissue
from hapticsub_ros.core.files.atomic_files import check_writable, locked
from hapticsub_ros.core.errors import HapticsubError
from hapticsub_ros.core.statics.statics import StaticsError


class CalibrationError(HapticsubError, RuntimeError):
    """The calibration could not produce a complete table."""


# Depths checked per sampled node (every 5th of 50, and the node grid's 16 midpoints): the
# progress's estimate before the table, which sets the exact count, is done.
CHECK_POINTS = 26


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
                     points=50, ratio='paper', log=print, jobs=None, progress=None,
                     force=False, tool_radii=()):
    """Calibrate `tissue_name` on `scene_name`, write the tissue file; return its path.

    The file keeps the tissue's tables for other scenes and replaces this scene's. When the
    file to write already holds this scene's table for the same inputs (mesh, constants,
    ring counts, grid, ratio: `core.lut.table_inputs`), nothing is recomputed unless `force`
    (a report, when asked for, is still written). `jobs`: processes (default: the cores
    available). `tool_radii`: ball tools to calibrate too (`ball_job.parse_radii`: metres or
    multiples of L such as '0.5L'); the scene's ball tables become these. Nothing is
    written before the table is complete: a Ctrl-C (KeyboardInterrupt) or an error leaves
    every file as it was.
    """
    if points < 40:
        raise ConfigError(f'points must be >= 40 (the table grid), got {points}')
    tissue = load_tissue(tissue_name)
    scene = load_scene(scene_name)
    progress = progress or Progress(log)
    try:
        return _calibrate(tissue, scene, output=output, report_dir=report_dir, rings=rings,
                          points=points, ratio=ratio, log=log, jobs=jobs, progress=progress,
                          force=force, tool_radii=tool_radii)
    except (SolveError, StaticsError) as exc:
        raise CalibrationError(f'calibrating tissue {tissue.name} ({tissue.path}) on scene '
                               f'{scene.name}: {exc}') from None
    finally:
        progress.abandon()


def _calibrate(tissue, scene, *, output, report_dir, rings, points, ratio, log, jobs,
               progress, force, tool_radii=()):
    path = output or default_output(tissue, log)
    check_writable(path)            # refused now, not after the solve
    if report_dir:
        check_writable(report_dir, folder=True)
    coarse = scene.build_mesh(tissue)
    cal = Calibrator(coarse, scene.contact_node)
    grid = default_grid(points)
    q = _ratio(cal, ratio, max(rings), log)
    current = _table_in(path, scene.name)
    wanted = table_inputs(coarse, tissue, scene.contact_node, rings, grid, q)
    ratios = parse_radii(tool_radii, cal.element_size)
    ball_wanted = ball_inputs(wanted, ratios) if ratios else None
    point_fresh = not force and current is not None and current.inputs == wanted
    ball_fresh = not ratios or (not force and current is not None
                                and current.ball_inputs == ball_wanted)
    if point_fresh and ball_fresh:
        log(f'{path}: the table for {scene.name} is up to date (inputs {wanted["fingerprint"]}:'
            ' the same mesh, constants, ring counts, grid and ratio' +
            (', and the ball radii' if ratios else '') + '); nothing recomputed (--force '
            'recomputes it)')
        return _report(report_dir, cal, scene, tissue, grid, log, progress, path)
    classes_at = valence_representatives(coarse, scene.contact_node)
    log(f'calibrating {tissue.name} on {scene.name}: {coarse.n_nodes} nodes, '
        f'L = {cal.element_size * 1e3:.2f} mm, rings {list(rings)}, q = {q:g}, '
        f'{points} points' + (f', ball R/L {", ".join(f"{r:.3g}" for r in ratios)}'
                              if ratios else ''))
    kept = {} if force else kept_tables(current, wanted, ratios)
    if kept:
        log(f'{path}: the ball tables of R/L {", ".join(f"{r:.3g}" for r in kept)} are up '
            'to date: kept')
    tasks = ball_tasks(scene.contact_node, classes_at, grid, rings, q,
                       [r for r in ratios if r not in kept], cal.element_size)
    with Work(coarse, jobs, progress) as work:
        if point_fresh:
            log(f'{path}: the point table for {scene.name} is up to date: kept')
            table = lut_to_document(current)
            progress.plan(sum(t.solves for t in tasks))
        else:
            table = _point_table(work, coarse, scene, tissue, grid, rings, q, ratio,
                                 classes_at, tasks, log)
        table['inputs'] = wanted
        old_ball = table.pop('ball', None) if point_fresh else \
            (lut_to_document(current).get('ball') if current is not None else None)
        if ratios:
            results = work.run(tasks, plan=False)
            table['ball'] = ball_section(results, kept, classes_at, rings, q, ratios,
                                         ball_wanted, f'{tissue.path} on {scene.path}',
                                         current.ball_provenance if kept else {})
        elif old_ball is not None:
            if old_ball.get('inputs', {}).get('point_fingerprint') == wanted['fingerprint']:
                table['ball'] = old_ball
            else:
                log(f'{path}: the ball tables for {scene.name} were calibrated for other '
                    'inputs: dropped (recalibrate them with --tool-radius)')
    progress.finish('table calibrated')
    path = merge_and_write(path, tissue, scene.name, table)
    log(f'wrote {path}')
    return _report(report_dir, cal, scene, tissue, grid, log, progress, path)


def _point_table(work, coarse, scene, tissue, grid, rings, q, ratio, classes_at, later, log):
    """The point's table (the contact node's, its valence classes', node corrections and
    the sampled nodes' checks), as its file mapping; `later`: tasks planned after it."""
    contact = scene.contact_node
    valence = np.diff(coarse.neighbours()[0])
    per_table = len(grid) * (1 + len(rings))
    tasks = [Task('table', contact, (grid, tuple(rings), q), per_table, 'contact node')]
    tasks += [Task('table', node, (grid, tuple(rings), q), per_table, f'valence {v} node')
              for v, node in sorted(classes_at.items())]
    groups, corrections = [], None
    if scene.node_corrections and scene.rings in rings:
        groups, corrections = node_correction_classes(
            coarse, [contact] + list(classes_at.values()))
        if corrections.get('skipped'):
            log(f"node corrections skipped: {corrections['skipped']}")
        else:
            log(f"node corrections: {corrections['interior_nodes']} interior nodes, "
                f"{len(groups)} classes to calibrate, {scene.rings} rings, {len(NODE_GRID)} "
                'depths each')
        tasks += [Task('factors', g[0], (scene.rings, NODE_GRID, q), 2 * len(NODE_GRID),
                       f'node {g[0]}') for g in groups]
    samples = sample_nodes(coarse, contact, scene.calibration_samples)[1:] \
        if scene.calibration_samples > 1 else []
    # The checks at the sampled nodes come once the table is done: planned now, so that
    # the time left counts them (each: the coarse press and the rings, ~CHECK_POINTS depths).
    check_estimate = len(samples) * CHECK_POINTS * (1 + len(rings))
    work.progress.plan(check_estimate + sum(t.solves for t in later))
    results = work.run(tasks)
    main, others = results[0], results[1:1 + len(classes_at)]
    try:
        table = lut_entry(main, rings, q)
    except NoSolution as exc:
        raise CalibrationError(f'{tissue.path} on {scene.path}: {exc}') from None
    table['provenance'].update(scene=scene.name, scene_file=os.path.basename(scene.path),
                               geometry={k: v for k, v in scene.geometry.items()},
                               ratio_mode=str(ratio))
    table['provenance']['contact_valence'] = int(valence[contact])
    _class_tables(table, others, classes_at, rings, q, tissue, scene)
    if corrections is not None:
        rows = results[1 + len(classes_at):]
        entry = node_corrections_from_rows(coarse, table, scene.rings, groups, rows,
                                           log=log) if groups else \
            {'_provenance': dict(corrections, grid_points=len(NODE_GRID),
                                 rings=int(scene.rings))}
        entry['_provenance'].pop('interior_nodes', None)
        table.update(entry)
        table['provenance']['node_corrections'] = table.pop('_provenance')
    if samples:
        _check_samples(work, coarse, samples, table, rings, check_estimate, log)
    return table


def _report(report_dir, cal, scene, tissue, grid, log, progress, path):
    """Write the report when asked for; return the tissue file's `path`."""
    if report_dir:
        from hapticsub_ros.calibration.report import write_report  # matplotlib: only here
        write_report(report_dir, cal, scene, tissue, grid, log=log, progress=progress)
    return path


def _class_tables(table, others, classes_at, rings, q, tissue, scene):
    """Add the valence classes' tables (`others`, Calibration results) to `table`."""
    by_class = {}
    for (v, node), other in zip(sorted(classes_at.items()), others):
        try:
            by_class[v] = lut_entry(other, rings, q)
        except NoSolution as exc:
            raise CalibrationError(f'{tissue.path} on {scene.path}, node {node}: {exc}') \
                from None
        table['provenance'].setdefault('valence_nodes', {})[int(v)] = int(node)
    if by_class:
        table['by_valence'] = {f'valence_{v}': {k: e for k, e in entry.items()
                                                if k.startswith('ring')}
                               for v, entry in sorted(by_class.items())}


def _check_samples(work, coarse, samples, table, rings, estimate, log):
    """The finished table used at the sampled nodes: their largest force errors, logged and
    kept in the provenance (`estimate`: the solves planned for them before)."""
    valence = np.diff(coarse.neighbours()[0])
    checks = []
    for n in samples:
        points, at = check_points(coarse, n, table, rings)
        checks.append(Task('check', n, (points, at), len(at) * (1 + len(rings)),
                           f'table check at node {n}'))
    work.progress.plan(sum(t.solves for t in checks) - estimate)
    spread = dict(zip(samples, work.run(checks, plan=False)))
    for node, errors in spread.items():
        log(f'table used at node {node} (valence {valence[node]}): force error up to ' +
            ', '.join(f'{e * 100:.2f}% ({k} rings)' for k, e in errors.items()))
    table['provenance']['sampled_node_max_force_error'] = {
        int(n): {f'rings_{k}': float(e) for k, e in errors.items()}
        for n, errors in spread.items()}


def merge_and_write(path, tissue, scene_name, table):
    """Write `table` as `scene_name`'s into the tissue file `path`; return `path`.

    Under the file's lock, the file as it is now is read again and merged: the tables that
    another calibration wrote there meanwhile (another scene of this tissue) are kept. A
    file of other constants is replaced (an --output elsewhere), unless it is the tissue's
    own file, whose constants then changed during the solve: refused, nothing written.
    """
    with locked(path):
        now = _tissue_at(path)
        luts = {name: lut_to_document(t) for name, t in tissue.lut.items()}
        if now is not None and tissue_document(now, {}) == tissue_document(tissue, {}):
            luts.update((name, lut_to_document(t)) for name, t in now.lut.items())
        elif now is not None and os.path.samefile(path, tissue.path):
            raise CalibrationError(f'{path}: its tissue constants changed during the '
                                   'calibration; nothing written (calibrate again)')
        luts[scene_name] = table
        return write_tissue(path, tissue, dict(sorted(luts.items())))


def _tissue_at(path):
    """The tissue file at `path` as it is now (config.Tissue); None when missing or
    unreadable (then it is replaced)."""
    try:
        return load_tissue(os.path.abspath(path)) if os.path.isfile(path) else None
    except ConfigError:
        return None


def _table_in(path, scene_name):
    """The table `path` holds for `scene_name` (config.LutTable), None when it holds none
    or cannot be read (then it is recomputed and the file rewritten)."""
    if not os.path.exists(path):
        return None
    try:
        return load_tissue(path).lut.get(scene_name)
    except ConfigError:
        return None


def default_output(tissue, log=print):
    """The tissue file itself in a source checkout; from an install space (which the next
    `colcon build` overwrites) the same name in the user's folder, said in the log."""
    from hapticsub_ros.core.files.config import installed, user_dir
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
