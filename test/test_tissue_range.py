"""Calibration and an offline press complete, with finite results, across the
tissue range (Km / Kh 1e-3..1e3, stiffness to 1e5 N/m, mass 1e-6..1 kg, L 1..100 mm).

A small patch (37 nodes, 1-ring subdivision) keeps this in the suite; the full-size runs
and their timings are benchmarks/bench_tissue_range.py (docs/benchmarks/stability.md).
"""
import os
import subprocess
import sys

import numpy as np
import pytest

from hapticsub_ros.tools.tissue_range import CASES, write_case
from hapticsub_ros.devices.scripted import ScriptedStylus

from ros_helpers import executable

pytestmark = pytest.mark.slow


@pytest.mark.parametrize('case', [c for c in CASES if c != 'paper_default'])
def test_calibration_and_a_press_session_complete_across_the_tissue_range(case, tmp_path):
    from hapticsub_ros.recording.bags import read_frames
    from hapticsub_ros.calibration.job import calibrate_tissue
    from hapticsub_ros.core.files.config import load_tissue
    from hapticsub_ros.recording.session import make_session
    tissue, scene = write_case(str(tmp_path), case, patch_rings=3, rings=1, samples=1)
    calibrate_tissue(tissue, scene, rings=(1,), points=40, log=lambda *_: None)
    table = load_tissue(tissue).lut[f'{case}_patch']
    assert np.isfinite(table.kh_scale[1]).all() and (table.kh_scale[1] > 0).all()
    bag = str(tmp_path / 'press')
    assert make_session(bag, scene, ScriptedStylus.for_scene(
        scene, trajectory='press', ramp_s=0.6, hold_s=0.4)) > 0
    forces = np.linalg.norm(read_frames(bag)['force'], axis=1)
    assert np.isfinite(forces).all() and forces.max() > 0


@pytest.mark.slow
def test_the_stiff_membrane_report_completes_from_the_command_line(tmp_path):
    """Km / Kh = 1000 crashed the coarse force curve's Newton solve; the report's eq. 5 and
    K'h-unchanged sweeps must give numbers or NaN with a reason, never a traceback."""
    tissue, scene = write_case(str(tmp_path), 'km_over_kh_1e3', patch_rings=3, rings=1,
                               samples=1)
    report = tmp_path / 'report'
    result = subprocess.run([executable('hapticsub'), 'calibrate', '--tissue', tissue,
                             '--scene', scene, '--rings', '1', '2', '--points', '40',
                             '--output', str(tmp_path / 'out.yaml'), '--report', str(report)],
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    assert 'Traceback' not in result.stderr
    summary = (report / 'summary.md').read_text()
    for line in summary.splitlines():  # a NaN point always says why
        if line.startswith('- no solution'):
            assert 'no value in' in line or 'equilibrium not found' in line, line
    for name in ('force_curve.csv', 'calibration_ring1.csv', 'calibration_ring2.csv'):
        assert (report / name).exists()


def test_a_failed_solve_is_one_line_naming_tissue_scene_rings_and_depth(monkeypatch, capsys,
                                                                         tmp_path):
    """A solve that really fails ends `hapticsub calibrate` with one line (exit 2) naming
    the tissue, scene, ring count, x/L and what did not converge; --debug shows the
    traceback."""
    import hapticsub_ros.core.statics.press_problems as calibration
    from hapticsub_ros.tools import cli
    from hapticsub_ros.calibration.job import CalibrationError
    from hapticsub_ros.core.statics.statics import StaticsError
    real = calibration.solve_static

    def failing(mesh, *args, **kwargs):
        if mesh.n_nodes > 127:  # every subdivided mesh of the flat patch
            raise StaticsError('no equilibrium after 300 Newton iterations (test)')
        return real(mesh, *args, **kwargs)
    monkeypatch.setattr(calibration, 'solve_static', failing)
    from hapticsub_ros.core.statics import press_newton

    def unconverged(self, *args, **kwargs):   # the Newton path fails too: the search runs
        if self.mesh.n_nodes > 127:
            raise press_newton.Unconverged('test')
        return real_equilibrium(self, *args, **kwargs)
    real_equilibrium = press_newton.BorderedPress.equilibrium
    monkeypatch.setattr(press_newton.BorderedPress, 'solve', unconverged)
    monkeypatch.setattr(press_newton.BorderedPress, 'equilibrium', unconverged)
    argv = ['calibrate', '--tissue', 'paper_default', '--scene', 'flat_patch', '--rings', '1',
            '--points', '40', '--output', str(tmp_path / 'T.yaml'), '--jobs', '1']
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and 'Traceback' not in err
    for part in ('paper_default', 'flat_patch', '1 rings', 'x/L = 0.02',
                 'no equilibrium after 300 Newton iterations'):
        assert part in err, err
    with pytest.raises(CalibrationError):
        cli.main(['--debug'] + argv)
