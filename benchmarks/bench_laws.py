"""Stiffening and relaxing tissues: the fits of `hapticsub identify`, the stability map of
stiffening tissues, and the step time of a stiffening, relaxing tissue against the linear.

Run:  .venv/bin/python benchmarks/bench_laws.py [--out docs/benchmarks/tissue_laws.md]
      [--quick]
"""
import argparse
import itertools
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.bench_core import timed  # noqa: E402
from benchmarks.common import emit, machine  # noqa: E402
from hapticsub_ros.calibration import example_curves as ex  # noqa: E402
from hapticsub_ros.calibration.curves import read_curve, write_curve  # noqa: E402
from hapticsub_ros.calibration.identify import fit_curve  # noqa: E402
from hapticsub_ros.core.files.config import load_scene, load_tissue, package_root  # noqa: E402
from hapticsub_ros.core.laws import LINEAR, TissueLaw  # noqa: E402
from hapticsub_ros.core.surface.mesh import flat_patch, make_mesh  # noqa: E402
from hapticsub_ros.core.sim.simulator import Simulator  # noqa: E402
from hapticsub_ros.tools.stability_runs import L, run  # noqa: E402

CURVES = os.path.join(package_root(), 'config', 'curves')


def shapes():
    """(name, curve, tool radius [m]) of the measured shapes and the shipped examples."""
    return [
        ('power law 1.5 (F = 1 N (d / 10 mm)^1.5)', ex.power_law(1.0, 1.5, 0.01), 0.0),
        ('exponential (F = 0.05 N (e^(250 d) - 1), to 10 mm)', ex.exponential(0.05, 250.0, 0.01),
         0.0),
        ('linear plus relaxation (60 N/m to 10 mm at 5 mm/s, 40% relaxing, tau 2 s, 8 s hold)',
         ex.press_and_hold(lambda d: 60.0 * d, 0.01, 0.005, 8.0, 0.4, 2.0), 0.0),
        ('shipped: silicone_hertz.csv (ball R = 10 mm)',
         read_curve(os.path.join(CURVES, 'silicone_hertz.csv')), 0.01),
        ('shipped: liver_exponential_relaxation.csv',
         read_curve(os.path.join(CURVES, 'liver_exponential_relaxation.csv')), 0.0)]


def fits_section():
    scene = load_scene('flat_patch')
    coarse = scene.build_mesh(load_tissue('paper_default'))
    lines = ['## Fits (flat patch, pressed at its contact node)', '',
             'Each curve fitted by `identify.fit_curve` (what `hapticsub identify` runs before '
             'it calibrates): Kh in closed form, b_h (and with a hold p, tau) by least squares '
             'on the scene\'s static press; Km / Kh = 1 (paper_default).', '',
             '| curve | RMS [% of peak] | largest [% of peak] | Kh [N/m] | b_h [1/m] | '
             'Kh_inf [N/m] | tau [s] | conditioning | fit [s] |', '|---' * 9 + '|']
    detail = []
    for name, curve, radius in shapes():
        t0 = time.perf_counter()
        fit = fit_curve(curve, coarse, scene.contact_node, tool_radius=radius)
        took = time.perf_counter() - t0
        worst = np.abs(fit.model_force - curve.force).max() / fit.peak
        relax = (f'{fit.home_stiffness * (1 - fit.law.relax_part):.4g}',
                 f'{fit.law.relax_tau:.4g}') if fit.law.relaxes else ('-', '-')
        lines.append(f'| {name} | {100 * fit.relative_rms:.3f} | {100 * worst:.3f} | '
                     f'{fit.home_stiffness:.4g} | {fit.law.home_b:.4g} | {relax[0]} | '
                     f'{relax[1]} | {fit.condition:.3g} | {took:.1f} |')
        pick = np.unique(np.linspace(0, len(curve.depth) - 1, 8).round().astype(int))
        detail += [f'### {name}', '', '| ' + ('t [s] | ' if curve.time is not None else '')
                   + 'depth [mm] | data [N] | fit [N] |',
                   '|---' * (4 if curve.time is not None else 3) + '|']
        for k in pick:
            lead = f'{curve.time[k]:.3g} | ' if curve.time is not None else ''
            detail.append(f'| {lead}{1e3 * curve.depth[k]:.3g} | {curve.force[k]:.4g} | '
                          f'{fit.model_force[k]:.4g} |')
        detail.append('')
    return lines + [''] + detail


def command_section():
    """`hapticsub identify` on the liver curve, end to end (fit, table rings 1-3, report)."""
    with tempfile.TemporaryDirectory() as tmp:
        csv = write_curve(os.path.join(tmp, 'c.csv'), read_curve(
            os.path.join(CURVES, 'liver_exponential_relaxation.csv')))
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, '-m', 'hapticsub_ros.tools.cli', 'identify',
                               '--curve', csv, '--name', 'bench_liver', '--output',
                               os.path.join(tmp, 'bench_liver.yaml')],
                              capture_output=True, text=True)
        took = time.perf_counter() - t0
    if done.returncode:
        raise SystemExit(done.stderr)
    return ['## The command', '',
            '`hapticsub identify --curve liver_exponential_relaxation.csv --scene flat_patch '
            f'--name bench_liver --output ...`: **{took:.1f} s** wall, on this machine '
            '(fit, then the table for rings 1-3 with node corrections, then the report); '
            'target: under a minute on 2 cores.', '']


LAWS = (('b_h = 50 1/m (e^1.5 at x = L)', TissueLaw(home_b=50.0)),
        ('b_m = 3 (e^3 at strain 1)', TissueLaw(mesh_b=3.0)),
        ('b_h = 100 1/m, b_m = 3', TissueLaw(home_b=100.0, mesh_b=3.0)),
        ('b_h = 300 1/m (e^9 at x = L)', TissueLaw(home_b=300.0)))
STIFFNESS = (1.0, 1e2, 1e3, 1e4)
MASS = (1e-6, 1e-4, 1e-2)
DEPTH = (0.5 * L, L, 3 * L)
SPEED = (0.02, 2.0)


def stability_section(quick):
    lines = ['## Stability map of stiffening tissues (h = 1 ms)', '',
             'The stability runs of `docs/benchmarks/stability.md` (hapticsub_ros/tools/'
             'stability_runs.py: the flat patch of 37 nodes pressed to the depth at the speed '
             'and held; the same verdicts, against the stiffening statics) with stiffening '
             'springs. `auto` takes its method and sub-steps at the tangent stiffness at one '
             'element size (x = L, `integrators.stability_reach`); 3 L is beyond it.', '',
             '| law | method | depth | ' + ' | '.join(f'k = {k:g}' for k in STIFFNESS) + ' |',
             '|---' * (3 + len(STIFFNESS)) + '|']
    depths = DEPTH[1:] if quick else DEPTH
    for (name, law), method, d in itertools.product(LAWS, ('implicit', 'auto'), depths):
        cells = []
        for k in STIFFNESS:
            rs = [run(k, m, 1e-3, d, v, method, max_steps=300 if quick else 600, law=law)
                  for m, v in itertools.product(MASS, SPEED)]
            cells.append(f'{sum(r["stable"] for r in rs)}/{len(rs)}')
        lines.append(f'| {name} | {method} | {d / L:g} L | ' + ' | '.join(cells) + ' |')
    lines += ['', f'Each cell: node masses {", ".join(f"{m:g}" for m in MASS)} kg x speeds '
              f'{", ".join(f"{v:g}" for v in SPEED)} m/s.', '']
    return lines


def _timed(step, n):
    """The median of n calls of `step` [us] (bench_core's clock)."""
    return timed(step, n)[0]


def step_section(quick):
    """The default scene's 2-ring haptic step, linear against stiffening and relaxing, in
    one run (rounds interleaved): the shipped liver_relaxing against the same constants
    linear, and a stiffer law on paper_default's constants, by each method."""
    v, f = flat_patch(6, 0.03)
    liver = load_tissue('liver_relaxing')
    kh = liver.home_stiffness
    strong = TissueLaw(home_b=100.0, mesh_b=3.0, relax_part=0.35, relax_tau=1.86)
    cases = [(f'linear, Kh = Km = {kh:.3g} N/m', kh, LINEAR, 'auto'),
             ('liver_relaxing (the same, b_h = %.3g 1/m, 35%% relaxing)' % liver.law.home_b,
              kh, liver.law, 'auto')]
    for method in ('auto', 'implicit', 'symplectic'):
        cases += [(f'linear, Kh = Km = 60 N/m', 60.0, LINEAR, method),
                  ('b_h = 100 1/m, b_m = 3, 35% relaxing', 60.0, strong, method)]
    sims = []
    for _name, k, law, method in cases:
        coarse = make_mesh(v, f, kh=k, km=k, mass=1e-3, damping=0.2, source='flat_patch',
                           law=law)
        sim = Simulator(coarse, rings=2, method=method)
        sim.precompute([0])
        tip = np.array([0.0, 0.0, -0.015])
        for _ in range(300):
            sim.step(tip)
        sims.append((sim, tip))
    times = {i: [] for i in range(len(cases))}
    for _round in range(3 if quick else 7):
        for i, (sim, tip) in enumerate(sims):
            times[i].append(_timed(lambda: sim.step(tip), 1000 if quick else 4000))
    lines = ['## Step time', '',
             'The default scene (flat patch, 127 nodes), 2 rings, held 15 mm deep, hot: the '
             'median of each round, rounds interleaved, the median of the rounds; each pair '
             'against its linear line. Target: a stiffening, relaxing tissue within 1.3x the '
             'linear one. A stiffening tissue\'s method and sub-steps are chosen at its '
             'tangent at x = L (`integrators.stability_reach`): where that takes `auto` from '
             'one symplectic step to the implicit step, the step costs what the implicit '
             'step costs; by one method the law itself costs what the last column says.', '',
             '| tissue | asked | method (sub-steps) | step [us] | over linear |',
             '|---|---|---|---|---|']
    for i, (name, _k, _law, method) in enumerate(cases):
        st = sims[i][0].configs.current.stepper
        base = np.median(times[i - (i % 2)])
        lines.append(f'| {name} | {method} | {st.method} ({st.substeps}) | '
                     f'{np.median(times[i]):.1f} | {np.median(times[i]) / base:.2f}x |')
    return lines + ['']


def kernel_section(quick):
    """The law's own cost: the 2-ring configuration's Stepper held 15 mm deep, the same
    method and sub-steps for every law (rounds interleaved)."""
    from hapticsub_ros.core.step.integrators import Stepper
    v, f = flat_patch(6, 0.03)
    laws = (('linear, elastic', LINEAR),
            ('home stiffening b_h = 246 1/m, 35% relaxing (liver_relaxing\'s law)',
             TissueLaw(home_b=246.0, relax_part=0.35, relax_tau=1.86)),
            ('b_h = 100 1/m, b_m = 3', TissueLaw(home_b=100.0, mesh_b=3.0)),
            ('b_h = 100 1/m, b_m = 3, 35% relaxing',
             TissueLaw(home_b=100.0, mesh_b=3.0, relax_part=0.35, relax_tau=1.86)))
    runs = []
    for (method, sub), (name, law) in itertools.product((('symplectic', 3), ('implicit', None)),
                                                        laws):
        coarse = make_mesh(v, f, kh=60.0, km=60.0, mass=1e-3, damping=0.2,
                           source='flat_patch', law=law)
        sim = Simulator(coarse, rings=2, method='implicit')
        cfg = sim.configs.get(0, 2)
        st = Stepper.on(cfg.model, cfg.state, 1e-3, method=method, substeps=sub)
        target = cfg.mesh.node_rest[0] + np.array([0.0, 0.0, -0.015])
        for _ in range(300):
            st.step(0, target)
        runs.append((f'{method}' + (f' ({sub} sub-steps)' if sub else ''), name, st, target))
    times = [[] for _ in runs]
    for _round in range(3 if quick else 7):
        for i, (_m, _n, st, target) in enumerate(runs):
            times[i].append(_timed(lambda: st.step(0, target), 1000 if quick else 4000))
    lines = ['### The law\'s own cost', '',
             'One configuration\'s Stepper (the 2-ring area, 271 nodes) held 15 mm deep, the '
             'same method and sub-steps for every law.', '',
             '| method | law | step [us] | over linear |', '|---|---|---|---|']
    for i, (method, name, _st, _t) in enumerate(runs):
        base = np.median(times[i - i % len(laws)])
        lines.append(f'| {method} | {name} | {np.median(times[i]):.1f} | '
                     f'{np.median(times[i]) / base:.2f}x |')
    return lines + ['']


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', default='docs/benchmarks/tissue_laws.md')
    parser.add_argument('--quick', action='store_true')
    args = parser.parse_args()
    lines = ['# Stiffening and relaxing tissues', '',
             'Command: `.venv/bin/python benchmarks/bench_laws.py`', '',
             f'Machine: {machine()}. The laws: hapticsub_ros/hapticsub_ros/core/laws.py; the '
             'identification: hapticsub_ros/hapticsub_ros/calibration/identify.py.', '']
    lines += step_section(args.quick) + kernel_section(args.quick) + fits_section() + \
        command_section() + stability_section(args.quick)
    emit('\n'.join(lines) + '\n', args.out)


if __name__ == '__main__':
    main()
