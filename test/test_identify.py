"""`hapticsub identify`: curve files checked line by line, a tissue fitted to curves of
known constants and to the Hertz law, a curve no press can follow fitted with a warning,
and the command from a CSV to a calibrated tissue file and its report."""
import os
import subprocess

import numpy as np
import pytest

from ros_helpers import PACKAGE_DIR, executable
from hapticsub_ros.calibration import example_curves
from hapticsub_ros.calibration.curves import Curve, CurveError, read_curve, write_curve
from hapticsub_ros.calibration.identify import PressCurve, TARGET_RMS, fit_curve, \
    relaxed_response
from hapticsub_ros.core.files.config import load_scene, load_tissue

CURVES = os.path.join(PACKAGE_DIR, 'config', 'curves')


@pytest.fixture(scope='module')
def patch_scene():
    scene = load_scene('flat_patch')
    return scene, scene.build_mesh(load_tissue('paper_default'))


def _timed_truth(coarse, node):
    """A press to 15 mm in 1.5 s and a 6 s hold of Kh = 80 N/m, b_h = 60 1/m, 40% relaxing
    with tau = 1.86 s, made by the identification's own forward model."""
    press = PressCurve(coarse, node, 0.015)
    t = np.concatenate([np.linspace(0, 1.5, 16), 1.5 + np.linspace(0.2, 6, 20)])
    d = np.concatenate([np.linspace(0, 0.015, 16), np.full(20, 0.015)])
    return Curve(d, relaxed_response(t, 80.0 * press.unit_force(60.0, 0.0, d), 0.4, 1.86), t)


def test_a_curve_of_known_constants_gives_them_back(patch_scene):
    scene, coarse = patch_scene
    fit = fit_curve(_timed_truth(coarse, scene.contact_node), coarse, scene.contact_node)
    assert fit.home_stiffness == pytest.approx(80.0, rel=0.02)
    assert fit.mesh_stiffness == pytest.approx(80.0, rel=0.02)    # Km / Kh of the base: 1
    assert fit.law.home_b == pytest.approx(60.0, rel=0.02)
    assert fit.law.relax_part == pytest.approx(0.4, rel=0.02)
    assert fit.law.relax_tau == pytest.approx(1.86, rel=0.02)
    assert fit.relative_rms < 1e-4 and not fit.warnings
    assert fit.names == ['home_stiffness', 'home_stiffening', 'relaxed_home_stiffness',
                         'relaxation_time_s']
    assert all(np.isfinite(fit.errors)) and 1.0 <= fit.condition < 1e4


def test_a_hertz_curve_is_fitted_within_three_percent(patch_scene):
    """The shipped silicone curve (Hertz, E = 54.2 kPa, R = 10 mm): F ~ d^1.5 starts with
    no slope, a spring's press with one; the stiffening home spring follows it to 1.5%."""
    scene, coarse = patch_scene
    curve = read_curve(os.path.join(CURVES, 'silicone_hertz.csv'))
    fit = fit_curve(curve, coarse, scene.contact_node)
    assert fit.relative_rms < TARGET_RMS
    assert fit.law.home_b > 100.0 and not fit.law.relaxes and not fit.warnings
    # Home and mesh stiffening from one press: fitted, and said to be told apart badly.
    both = fit_curve(curve, coarse, scene.contact_node, fit_mesh=True)
    assert both.relative_rms < TARGET_RMS
    assert any('does not determine mesh_stiffening' in w for w in both.warnings)


def test_a_curve_no_press_can_follow_is_fitted_with_a_warning(patch_scene):
    scene, coarse = patch_scene
    d = np.linspace(0.0, 0.01, 12)
    falling = Curve(d, 0.5 * np.sin(np.pi * d / 0.01))     # up, then down as d grows
    fit = fit_curve(falling, coarse, scene.contact_node)
    assert fit.relative_rms > TARGET_RMS and np.isfinite(fit.home_stiffness)
    text = ' '.join(fit.warnings)
    assert 'falls as the depth grows' in text and 'RMS of the peak' in text


def test_the_shipped_curves_are_their_stated_laws(tmp_path):
    for path in example_curves.write_examples(str(tmp_path)):
        with open(path, encoding='utf-8') as fh, \
                open(os.path.join(CURVES, os.path.basename(path)), encoding='utf-8') as shipped:
            assert fh.read() == shipped.read()
    hertz = read_curve(os.path.join(CURVES, 'silicone_hertz.csv'))
    e, r = 54.2e3, 0.01
    np.testing.assert_allclose(hertz.force, 16 / 9 * e * np.sqrt(r) * hertz.depth ** 1.5,
                               rtol=1e-8)
    liver = read_curve(os.path.join(CURVES, 'liver_exponential_relaxation.csv'))
    assert len(liver.hold) > 50 and liver.force[-1] < 0.75 * liver.peak


@pytest.mark.parametrize('tissue, csv', [('silicone_phantom', 'silicone_hertz.csv'),
                                         ('liver_relaxing',
                                          'liver_exponential_relaxation.csv')])
def test_the_shipped_tissues_cite_their_curve_and_error(tissue, csv):
    t = load_tissue(tissue)
    assert csv in t.description and '% of the peak' in t.description
    assert 'NOT a measurement' in t.source
    assert 'flat_patch' in t.lut and not t.law.linear
    assert t.law.relaxes == (tissue == 'liver_relaxing')


def _csv(tmp_path, text):
    path = tmp_path / 'c.csv'
    path.write_text(text)
    return str(path)


GOOD = ''.join(f'{d:g},{f:g}\n' for d, f in [(0, 0), (0.001, 0.1), (0.002, 0.25),
                                            (0.003, 0.45), (0.004, 0.7)])


@pytest.mark.parametrize('text, line, reason', [
    ('depth_m\n0\n0.001\n', 1, 'missing column force_n'),
    ('depth_m,force_n,speed\n' + GOOD, 1, "unknown column 'speed'"),
    ('depth_m,force_n\n' + GOOD.replace('0.003,', '0.0015,'), 5, 'depth_m does not increase'),
    ('depth_m,force_n\n' + GOOD.replace('0.25', '-0.25'), 4, 'force_n is negative'),
    ('depth_m,force_n\n' + GOOD.replace('0.45', 'nan'), 5, 'force_n is not finite'),
    ('depth_m,force_n\n' + GOOD.replace('0.45', 'abc'), 5, 'force_n is not a number'),
    ('depth_m,force_n\n' + GOOD.replace('0.7', '0.7,3'), 6, '3 values, the header names 2'),
    ('# a comment\ndepth_m,force_n\n0,0\n0.001,0.1\n', 4, '2 data points, at least 5'),
    ('depth_m,force_n\n0,0\n0.001,0\n0.002,0\n0.003,0\n0.004,0\n', 6, 'every force is 0'),
    ('\ufeffdepth_m,force_n\n0,0\n0.001,0.1\n', 3, '2 data points'),   # a BOM is no column
    ('time_s,depth_m,force_n\n0,0,0\n1,0.001,0.1\n1,0.002,0.2\n3,0.003,0.3\n4,0.003,0.2\n',
     4, 'time_s does not increase'),
    ('time_s,depth_m,force_n\n0,0,0\n1,0.002,0.1\n2,0.001,0.2\n3,0.003,0.3\n4,0.003,0.2\n',
     4, 'depth_m falls')])
def test_a_bad_curve_file_is_one_line_naming_file_line_and_reason(tmp_path, text, line,
                                                                  reason):
    path = _csv(tmp_path, text)
    with pytest.raises(CurveError) as err:
        read_curve(path)
    message = str(err.value)
    assert message.startswith(f'{path}:{line}: ') and reason in message, message
    assert '\n' not in message


def test_the_command_writes_a_calibrated_tissue_and_its_report(tmp_path, patch_scene):
    scene, coarse = patch_scene
    curve = _timed_truth(coarse, scene.contact_node)
    csv = write_curve(str(tmp_path / 'lab.csv'), curve, ['from our indenter, 2026'])
    out = tmp_path / 'lab_liver.yaml'
    run = subprocess.run([executable('hapticsub'), 'identify', '--curve', csv, '--scene',
                          'flat_patch', '--name', 'lab_liver', '--output', str(out),
                          '--rings', '2', '--jobs', '1'],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert 'press curve' in run.stdout and 'fit: ' in run.stdout   # progress shown
    assert 'warning' not in run.stdout.lower()
    tissue = load_tissue(str(out))
    assert tissue.name == 'lab_liver' and tissue.source == 'from our indenter, 2026'
    assert tissue.home_stiffness == pytest.approx(80.0, rel=1e-3)
    assert tissue.law.relax_tau == pytest.approx(1.86, rel=1e-3)
    assert set(tissue.lut['flat_patch'].kh_scale) == {2}
    report = (tmp_path / 'lab_liver.identify.md').read_text()
    assert '| relaxation_time_s | 1.86' in report and 'Conditioning' in report
    assert sorted(os.listdir(tmp_path)) == ['.lab_liver.yaml.lock', 'lab.csv',  # no draft
                                            'lab_liver.identify.md', 'lab_liver.yaml']
    # A curve no press follows: written with its warning in the log, the report and the
    # file's description (never a silent bad tissue).
    d = np.linspace(0.0, 0.01, 12)
    falling = write_curve(str(tmp_path / 'falling.csv'),
                          Curve(d, 0.5 * np.sin(np.pi * d / 0.01)))
    out = tmp_path / 'falling.yaml'
    run = subprocess.run([executable('hapticsub'), 'identify', '--curve', falling, '--name',
                          'falling', '--output', str(out), '--rings', '2', '--jobs', '1'],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert 'warning: the force falls as the depth grows' in run.stdout
    assert 'WARNING: the force falls' in load_tissue(str(out)).description
    assert '**Warning**' in (tmp_path / 'falling.identify.md').read_text()
    # A bad file: one line, exit 2, nothing written.
    bad = _csv(tmp_path, 'depth_m\n0\n')
    run = subprocess.run([executable('hapticsub'), 'identify', '--curve', bad, '--name',
                          'x', '--output', str(tmp_path / 'x.yaml')], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 2 and run.stderr.count('\n') == 1, run.stderr
    assert f'{bad}:1: missing column force_n' in run.stderr
    assert not (tmp_path / 'x.yaml').exists()
