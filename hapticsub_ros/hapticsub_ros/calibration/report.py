"""Calibration report: the CSV tables and the paper's Figures 5 to 11 from them."""
import contextlib
import csv
import io
import os

import numpy as np

from hapticsub_ros.core.files.atomic_files import write_figure, write_text
from hapticsub_ros.calibration.tables import PAPER_RATIOS, SHAPE_CANDIDATES, flat_table_error, \
    shape_table

FIGURES = {
    5: 'Force magnitude vs x/L, coarse mesh (and subdivided, constants unchanged)',
    6: "K'm/Km vs x/L, one-ring subdivision: eq. 5 (K'h = Kh N/N') and K'h unchanged",
    7: "K'm/Km vs x/L, two-ring subdivision: eq. 5 and K'h unchanged",
    8: "K'h/Kh vs x/L, one-ring subdivision, K'm/K'h = 4, 1, 0.25",
    9: "K'm/Km vs x/L, one-ring subdivision, K'm/K'h = 4, 1, 0.25",
    10: "K'h/Kh vs x/L, two-ring subdivision, K'm/K'h = 4, 1, 0.25",
    11: "K'm/Km vs x/L, two-ring subdivision, K'm/K'h = 4, 1, 0.25",
}


@contextlib.contextmanager
def _csv(path):
    """A csv.writer whose rows are written to `path` at the block's end (atomic_files)."""
    buffer = io.StringIO(newline='')
    yield csv.writer(buffer)
    write_text(path, buffer.getvalue())


def _fmt(v):
    return '' if not np.isfinite(v) else f'{v:.9g}'


def write_report(folder, cal, scene, tissue, grid, *, log=print, shape_points=10,
                 progress=None):
    """Write force_curve.csv, calibration_ring{1,2}.csv, shape.csv, figures into `folder`.

    `progress` (progress.Progress) is advanced per point of the report's sweeps."""
    os.makedirs(folder, exist_ok=True)
    km_over_kh = cal.km / cal.kh
    ratios = sorted(set(PAPER_RATIOS) | {km_over_kh}, reverse=True)
    step = None
    if progress is not None:
        # the coarse press, then per ring count: each ratio, eq. 5, K'h unchanged and the
        # unchanged constants (about one solve a point each)
        progress.plan(len(grid) * (1 + 2 * (len(ratios) + 3)))
        step = lambda k, x: progress.advance(  # noqa: E731
            1.0, f'report, ' + (f'{k} rings' if k else 'coarse press') + f', x/L {x:.2f}')
    res = cal.run(grid, rings=(1, 2), ratios=ratios,
                  methods=('fixed_ratio', 'eq5', 'kh_unchanged'), unchanged=True,
                  progress=step)
    with _csv(os.path.join(folder, 'force_curve.csv')) as w:
        w.writerow(['x_over_l', 'coarse_n', 'ring1_unchanged_n', 'ring2_unchanged_n'])
        for i, x in enumerate(grid):
            w.writerow([_fmt(x), _fmt(res.coarse_force[i]), _fmt(res.unchanged_force[1][i]),
                        _fmt(res.unchanged_force[2][i])])
    for k in (1, 2):
        with _csv(os.path.join(folder, f'calibration_ring{k}.csv')) as w:
            w.writerow(['x_over_l', 'q', 'kh_scale', 'km_scale', 'method'])
            for q in ratios:
                kh, km = res.fixed_ratio[(k, q)]
                for i, x in enumerate(grid):
                    w.writerow([_fmt(x), _fmt(q), _fmt(kh[i]), _fmt(km[i]), 'fixed_ratio'])
            for method, table in (('eq5', res.eq5[k]), ('kh_unchanged', res.kh_unchanged[k])):
                kh, km = table
                for i, x in enumerate(grid):
                    q = km[i] * cal.km / (kh[i] * cal.kh) if np.isfinite(km[i]) else np.nan
                    w.writerow([_fmt(x), _fmt(q), _fmt(kh[i]), _fmt(km[i]), method])
    shape_grid = np.linspace(grid[0], grid[-1], shape_points)
    shapes = {k: shape_table(cal, shape_grid, k, SHAPE_CANDIDATES) for k in (1, 2)}
    with _csv(os.path.join(folder, 'shape.csv')) as w:
        w.writerow(['rings', 'q', 'x_over_l', 'shape_error'])
        for k, table in shapes.items():
            for q, errors in table.items():
                for x, e in zip(shape_grid, errors):
                    w.writerow([k, _fmt(q), _fmt(x), _fmt(e)])
    flat = flat_table_error(cal, tissue, grid) if scene.name != 'flat_patch' else {}
    if flat:
        with _csv(os.path.join(folder, 'flat_table_error.csv')) as w:
            w.writerow(['x_over_l'] + [f'ring{k}_relative_force_error' for k in flat])
            for i, x in enumerate(grid):
                w.writerow([_fmt(x)] + [_fmt(flat[k][i]) for k in flat])
    _figures(folder, res, ratios, shapes, shape_grid, scene, tissue)
    summary = _summary(res, ratios, shapes, flat, cal)
    write_text(os.path.join(folder, 'summary.md'),
               f'# Calibration report: {tissue.name} on {scene.name}\n\n' + summary)
    if progress is not None:
        progress.finish('table and report done')
    log(f'wrote report to {folder}')
    return res, shapes, flat


def _summary(res, ratios, shapes, flat, cal):
    lines = [f'- coarse nodes {cal.coarse.n_nodes}, L = {cal.element_size * 1e3:.3f} mm, '
             f'Kh = {cal.kh:g} N/m, Km = {cal.km:g} N/m',
             '- area sizes (N, N\'): ' + ', '.join(f'{k} ring(s) {v}' for k, v in
                                                   res.n_area.items())]
    for k in (1, 2):
        for q in ratios:
            kh = res.fixed_ratio[(k, q)][0]
            lines.append(f"- {k} ring(s), q = {q:g}: K'h/Kh from {kh[0]:.4f} (x/L = "
                         f'{res.x_over_l[0]:g}) to {kh[-1]:.4f}, range '
                         f'{np.nanmax(kh) - np.nanmin(kh):.4f}')
        eq5 = res.eq5[k][1]
        lines.append(f"- {k} ring(s), eq. 5: K'm/Km = {eq5[0]:.4g} at x/L = "
                     f'{res.x_over_l[0]:g}, {eq5[-1]:.4g} at {res.x_over_l[-1]:g}; '
                     f'{int(np.sum(~np.isfinite(eq5)))} points without a solution')
        khu = res.kh_unchanged[k][1]
        lines.append(f"- {k} ring(s), K'h unchanged: K'm/Km from {khu[0]:.4g} to "
                     f'{khu[-1]:.4g}; {int(np.sum(~np.isfinite(khu)))} points without a '
                     'solution')
        lines.append(f'- {k} ring(s), shape error (mean) by q: ' + ', '.join(
            f'{q:g}: {np.nanmean(e):.2e}' for q, e in shapes[k].items()))
    for what, points in sorted(res.no_solution.items(), key=str):
        label = ', '.join([what[0], f'{what[1]} ring(s)'] + [f'q = {v:g}' for v in what[2:]])
        xs = sorted(points)
        lines.append(f'- no solution ({label}) at {len(xs)} point(s), x/L {xs[0]:g}..{xs[-1]:g}'
                     f' (NaN in the tables): {points[xs[0]]}')
    for k, errors in flat.items():
        lines.append(f'- flat-patch table used here, {k} ring(s): force error '
                     f'{np.nanmin(errors) * 100:+.2f}% .. {np.nanmax(errors) * 100:+.2f}%')
    return '\n'.join(lines) + '\n'


def _figures(folder, res, ratios, shapes, shape_grid, scene, tissue):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    x = res.x_over_l
    title = f'{tissue.name} on {scene.name}'

    def save(number, fig):
        fig.suptitle(f'Figure {number}: {FIGURES[number]}\n{title}', fontsize=9)
        fig.tight_layout()
        write_figure(os.path.join(folder, f'figure{number}.png'), fig, dpi=110)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(x, res.coarse_force, 'k-', label='coarse Fc')
    for k, style in ((1, '--'), (2, ':')):
        ax.plot(x, res.unchanged_force[k], style, label=f'{k}-ring, unchanged constants')
    ax.set(xlabel='x / L', ylabel='force [N]')
    ax.legend()
    save(5, fig)
    for number, k in ((6, 1), (7, 2)):
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(6, 6), sharex=True)
        top.plot(x, res.eq5[k][1], 'b.-')
        top.set(ylabel="K'm/Km", yscale='log', title="eq. 5: K'h = Kh N/N'")
        bottom.plot(x, res.kh_unchanged[k][1], 'r.-')
        bottom.set(xlabel='x / L', ylabel="K'm/Km", title="K'h unchanged")
        save(number, fig)
    for number, k, col, label in ((8, 1, 0, "K'h/Kh"), (9, 1, 1, "K'm/Km"),
                                  (10, 2, 0, "K'h/Kh"), (11, 2, 1, "K'm/Km")):
        fig, ax = plt.subplots(figsize=(6, 4))
        for q in ratios:
            ax.plot(x, res.fixed_ratio[(k, q)][col], label=f"K'm/K'h = {q:g}")
        ax.set(xlabel='x / L', ylabel=label)
        ax.legend()
        save(number, fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for k, style in ((1, '--'), (2, '-')):
        for q, errors in shapes[k].items():
            ax.semilogy(shape_grid, np.maximum(errors, 1e-12), style, label=f'{k} ring, q={q:g}')
    ax.set(xlabel='x / L', ylabel='RMS displacement difference / x',
           title='shape against the globally subdivided reference')
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    write_figure(os.path.join(folder, 'shape.png'), fig, dpi=110)
    plt.close(fig)
