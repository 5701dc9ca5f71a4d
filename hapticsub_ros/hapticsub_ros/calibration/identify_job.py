"""`hapticsub identify`: a curve file in, a calibrated tissue file and a report out.

Steps: read and check the curve (`curves.read_curve`), fit the tissue on the scene's coarse
mesh (`identify.fit_curve`), write the tissue file, calibrate its table on the scene
(`job.calibrate_tissue`, the same as `hapticsub calibrate`; a ball tool's table too with
a tool radius), and write the report (data against fit, the residual, the constants with
their standard errors and the fit's conditioning, the warnings).
"""
import contextlib
import dataclasses
import os
import tempfile

import numpy as np

from hapticsub_ros.calibration.curves import read_curve
from hapticsub_ros.calibration.identify import ILL_CONDITIONED, TARGET_RMS, fit_curve
from hapticsub_ros.core.files.config import ConfigError, Tissue, installed, load_scene, load_tissue, \
    package_root, user_dir
from hapticsub_ros.core.files.atomic_files import check_writable, lock_path, locked, write_bytes, \
    write_text
from hapticsub_ros.core.laws import LINEAR
from hapticsub_ros.core.files.tissue_files import write_tissue

UNITS = {'home_stiffness': 'N/m', 'home_stiffening': '1/m', 'mesh_stiffening': '',
         'relaxed_home_stiffness': 'N/m', 'relaxation_time_s': 's'}


def default_output(name):
    """config/tissues/NAME.yaml of a source checkout; from an install space the user's
    tissue folder (`config.user_dir`), where tissues are found by name."""
    folder = user_dir('tissue') if installed() else os.path.join(package_root(), 'config',
                                                                   'tissues')
    os.makedirs(folder, exist_ok=True)
    return os.path.join(folder, f'{name}.yaml')


def _check_output(path, name, given):
    """A file of another tissue is not replaced unless it was named (--output)."""
    if given or not os.path.exists(path):
        return
    try:
        other = load_tissue(path).name
    except ConfigError:
        other = None
    if other != name:
        raise ConfigError(f'{path}: holds another tissue ({other!r}); pass --output to '
                          'write elsewhere, or to replace it')


def identify_tissue(curve_path, scene_name, name, *, tool_radius=0.0, output='',
                    base_tissue='paper_default', fit_mesh=False, rings=(1, 2, 3), points=50,
                    jobs=None, report='', source='', log=print):
    """Fit, write and calibrate the tissue `name` from `curve_path`; (tissue file, report
    file, `identify.Fit`)."""
    if not tool_radius >= 0.0:
        raise ConfigError(f'--tool-radius must be >= 0 [m], got {tool_radius!r}')
    curve = read_curve(curve_path)
    scene = load_scene(scene_name)
    base = dataclasses.replace(load_tissue(base_tissue), law=LINEAR)
    path = os.path.abspath(output) if output else default_output(name)
    _check_output(path, name, bool(output))
    report = report or os.path.splitext(path)[0] + '.identify.md'
    check_writable(path)            # refused now, not after the fit and the solve
    check_writable(report)
    coarse = scene.build_mesh(base)
    kind = f'a ball of R = {tool_radius * 1e3:g} mm' if tool_radius else 'its contact node'
    log(f'identify {name}: {len(curve.depth)} points of {curve_path} (peak '
        f'{curve.peak:.4g} N at {curve.depth.max() * 1e3:.4g} mm'
        f'{", with a hold" if len(curve.hold) else ""}); {scene.name} pressed by {kind}')
    fit = fit_curve(curve, coarse, scene.contact_node, tool_radius=tool_radius,
                    fit_mesh=fit_mesh, progress=lambda text: log(f'  {text}'))
    for text in fit.warnings:
        log(f'warning: {text}')
    log(f'fit: {100 * fit.relative_rms:.3f}% RMS of the peak ({fit.evaluations} evaluations, '
        f'{fit.solves} static solves)')
    what = f'fitted by hapticsub identify to {os.path.basename(curve_path)} on {scene.name} ' \
           f'({kind}): RMS error {100 * fit.relative_rms:.2f}% of the peak force ' \
           f'{curve.peak:.4g} N'
    if fit.warnings:     # a poor fit says so in the file too, not only in the log
        what += '; WARNING: ' + '; '.join(fit.warnings)
    tissue = Tissue(name=name, home_stiffness=fit.home_stiffness,
                    mesh_stiffness=fit.mesh_stiffness, node_mass=base.node_mass,
                    damping=base.damping, description=what,
                    source=source or ' '.join(curve.comments) or str(curve_path), law=fit.law)
    _write_calibrated(path, tissue, scene, rings, points, jobs, tool_radius, log)
    write_report(report, curve, fit, scene.name, kind, path)
    log(f'{report}: the report')
    return path, report, fit


def _write_calibrated(path, tissue, scene, rings, points, jobs, tool_radius, log):
    """Write `tissue` and calibrate its table as a draft beside `path` (a fresh name, made
    by mkstemp), then write that file to `path` (`atomic_files`): an error or a Ctrl-C
    leaves the file that was there as it was."""
    fd, draft = tempfile.mkstemp(prefix=f'.{os.path.basename(path)}.', suffix='.draft.yaml',
                                 dir=os.path.dirname(path))
    os.close(fd)
    try:
        write_tissue(draft, tissue, {})
        log(f'{path}: fitted; calibrating its table on {scene.name}')
        from hapticsub_ros.calibration.job import calibrate_tissue
        calibrate_tissue(draft, scene.path, output=draft, rings=tuple(rings), points=points,
                         jobs=jobs, log=log, tool_radii=(repr(float(tool_radius)),)
                         if tool_radius else ())
        with open(draft, 'rb') as fh:
            data = fh.read()
        with locked(path):
            write_bytes(path, data, check=load_tissue)
        log(f'{path}: the tissue file, with its table')
    finally:
        for name in (draft, lock_path(draft)):
            with contextlib.suppress(FileNotFoundError):
                os.remove(name)


def write_report(path, curve, fit, scene, kind, tissue_path):
    """The fit's report as Markdown: constants, quality, warnings, data against fit."""
    shown = os.path.relpath(tissue_path, os.path.dirname(os.path.abspath(path)))
    lines = [f'# Tissue fitted to `{os.path.basename(curve.path)}`', '',
             f'Scene {scene}, pressed by {kind}; tissue file `{shown}`.', '',
             f'- RMS error: {fit.rms:.4g} N = **{100 * fit.relative_rms:.3f}%** of the peak '
             f'{fit.peak:.4g} N (target {100 * TARGET_RMS:g}%); largest error '
             f'{np.abs(fit.model_force - curve.force).max():.4g} N.',
             f'- Conditioning: {fit.condition:.3g} (condition number of the Jacobian in '
             f'relative parameters; above {ILL_CONDITIONED:g} some constants are not told '
             'apart by this curve).',
             f'- Mesh stiffness Km = {fit.mesh_stiffness:.6g} N/m (Km / Kh kept from the '
             'base tissue).', '',
             '| constant | value | standard error | unit |', '|---|---|---|---|']
    for name, value, err in zip(fit.names, fit.values, fit.errors):
        lines.append(f'| {name} | {value:.6g} | {err:.3g} | {UNITS.get(name, "")} |')
    lines += [''] + [f'**Warning**: {w}.' for w in fit.warnings] + ([''] if fit.warnings
                                                                      else [])
    timed = curve.time is not None
    lines += ['| ' + ('time [s] | ' if timed else '') + 'depth [mm] | data [N] | fit [N] | '
              'error [% of peak] |', '|---' * (5 if timed else 4) + '|']
    for k in range(len(curve.depth)):
        lead = f'{curve.time[k]:.4g} | ' if timed else ''
        err = 100 * (fit.model_force[k] - curve.force[k]) / fit.peak
        lines.append(f'| {lead}{curve.depth[k] * 1e3:.4g} | {curve.force[k]:.5g} | '
                     f'{fit.model_force[k]:.5g} | {err:+.3f} |')
    return write_text(path, '\n'.join(lines) + '\n')
