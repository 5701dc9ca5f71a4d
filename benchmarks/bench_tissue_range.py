"""Calibration across the tissue range: each case's table, report and offline press.

Run:  .venv/bin/python benchmarks/bench_tissue_range.py [--out docs/benchmarks/stability.md]

For every case of hapticsub_ros/tools/tissue_range.py (Km / Kh 1e-3..1e3, stiffness to 1e5 N/m, node
mass 1e-6..1 kg, element size 1..100 mm) on the paper's flat patch (127 nodes, 2-ring
subdivision, per-node factors and 3 sampled nodes, as the shipped scene): the time of
`hapticsub calibrate` with `--report`, the Newton iterations of its equilibrium solves, the
largest force error of the written table against the coarse mesh (2 rings, half-way
between grid points, every 5th, pressed along a loading path), the report's points without a
solution, and an offline press session (`hapticsub make-session --trajectory press --ramp-s
0.6 --hold-s 0.4`). The section is written into the stability page (replacing an older one).
"""
import argparse
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.common import machine  # noqa: E402
from hapticsub_ros.tools.tissue_range import CASES, constants, write_case  # noqa: E402

SECTION = '## Calibration across the tissue range'


class NewtonCounter:
    """Counts the equilibrium solves of the press problems and their Newton iterations:
    statics.solve_static (the search's) and the bordered Newton solves (press_newton),
    patched in until `restore`."""

    def __init__(self):
        import hapticsub_ros.core.statics.press_problems as problems
        from hapticsub_ros.core.statics.press_newton import BorderedPress
        self.module, self.original = problems, problems.solve_static
        self.bordered = {name: getattr(BorderedPress, name) for name in ('solve',
                                                                         'equilibrium')}
        self.solves = self.iterations = 0
        problems.solve_static = self
        for name, method in self.bordered.items():
            setattr(BorderedPress, name, self._counted(method))

    def _counted(self, method):
        def counted(press, *args, **kwargs):
            before = press.iterations
            try:
                return method(press, *args, **kwargs)
            finally:
                self.solves += 1
                self.iterations += press.iterations - before
        return counted

    def __call__(self, *args, **kwargs):
        result = self.original(*args, **kwargs)
        self.solves += 1
        self.iterations += result.iterations
        return result

    def restore(self):
        from hapticsub_ros.core.statics.press_newton import BorderedPress
        self.module.solve_static = self.original
        for name, method in self.bordered.items():
            setattr(BorderedPress, name, method)


def loaded_force(cal, rings, x_over_l, kh_scale, km_scale, steps=12):
    """Force of the subdivided mesh with the given scales at x / L [N], pressed there
    along a loading path (12 depths from x / L = 0.02, each solve starting from the last),
    as a haptic press gets there. A stiff membrane over soft tissue (Km / Kh = 1e3) has
    several equilibria at one depth; a solve from rest can land on a buckled one that a
    press never reaches (there the table looked 20% off when checked from rest)."""
    area = cal.area(rings)
    area.set_constants(kh_scale * cal.kh, km_scale * cal.km)
    area._guess.clear()
    for x in np.linspace(min(0.02, x_over_l), x_over_l, steps):
        force = area.force(x * cal.element_size)
    return force


def run_case(case, folder):
    from hapticsub_ros.calibration.job import calibrate_tissue
    from hapticsub_ros.core.statics.lut_calibration import Calibrator
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    from hapticsub_ros.core.files.lut import LookupTable
    from hapticsub_ros.devices.scripted import ScriptedStylus
    from hapticsub_ros.recording.session import make_session
    tissue, scene = write_case(folder, case)
    counter = NewtonCounter()
    t0 = time.perf_counter()
    # one process: the counter's patches do not reach a helper process
    calibrate_tissue(tissue, scene, report_dir=os.path.join(folder, f'{case}_report'),
                     log=lambda *_: None, jobs=1)
    seconds = time.perf_counter() - t0
    counter.restore()
    sc, ti = load_scene(scene), load_tissue(tissue)
    coarse = sc.build_mesh(ti)
    lut = LookupTable.for_scene(ti, sc.name)
    cal = Calibrator(coarse, sc.contact_node)
    grid = (0.5 * (lut.grid[1:] + lut.grid[:-1]))[::5]   # between grid points: interpolated
    errors = [abs(loaded_force(cal, 2, x, *lut(2, x, 6)) / f - 1.0)
              for x, f in zip(grid, cal.coarse_force(grid))]
    summary = open(os.path.join(folder, f'{case}_report', 'summary.md')).read()
    nan_points = sum(int(line.split(' at ')[1].split(' point')[0])
                     for line in summary.splitlines() if line.startswith('- no solution'))
    bag = os.path.join(folder, f'{case}_press')
    steps = make_session(bag, scene, ScriptedStylus.for_scene(
        scene, trajectory='press', ramp_s=0.6, hold_s=0.4))
    from hapticsub_ros.recording.bags import read_frames
    forces = np.linalg.norm(read_frames(bag)['force'], axis=1)
    return {'seconds': seconds, 'solves': counter.solves, 'iterations': counter.iterations,
            'max_error': max(errors), 'nan_points': nan_points, 'steps': steps,
            'finite': bool(np.isfinite(forces).all()), 'peak': float(forces.max())}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', default='docs/benchmarks/stability.md')
    parser.add_argument('--cases', nargs='*', default=list(CASES))
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.cases:
            r = run_case(case, tmp)
            c = constants(case)
            rows.append(f"| {case} | {c['home_stiffness']:g} | {c['mesh_stiffness']:g} | "
                        f"{c['node_mass']:g} | {c['element_size'] * 1e3:g} | "
                        f"{r['seconds']:.1f} | {r['solves']} | "
                        f"{r['iterations'] / max(r['solves'], 1):.1f} | "
                        f"{r['max_error']:.1e} | {r['nan_points']} | "
                        f"{'yes' if r['finite'] else '**NO**'} ({r['steps']} steps, peak "
                        f"{r['peak']:.4g} N) |")
            print(rows[-1], flush=True)
    text = '\n'.join([
        SECTION, '',
        'Command: `.venv/bin/python benchmarks/bench_tissue_range.py`', '',
        f'Machine: {machine()}. Each case changes one thing from the paper\'s constants '
        '(hapticsub_ros/tools/tissue_range.py) on the paper\'s flat patch (127 nodes, 2 rings, node '
        'factors, 3 sampled nodes). Time: `hapticsub calibrate --report` (table for 1-3 '
        'rings, per-node factors, sampled-node checks, then the report\'s eq. 5, K\'h '
        'unchanged, four ratios and the shape study). Newton: equilibrium solves and '
        'iterations per solve (statics.solve_static). Table error: the written 2-ring table '
        'against the coarse force along a loading path (`loaded_force`), half-way between every 5th '
        'pair of grid points '
        '(where the interpolation is worst). No solution: report '
        'points that are NaN with their reason (eq. 5 at small x/L, where no K\'m reaches '
        'the coarse force). Press: `hapticsub make-session --trajectory press`.'
        ' At Km/Kh = 1e3 the membrane buckles and has several equilibria at one depth: '
        'solved from rest instead of along the path, the same table looked 10-23% off at '
        'some depths, the distance to a buckled branch a press never reaches.', '',
        '| case | Kh [N/m] | Km [N/m] | m [kg] | L [mm] | time [s] | solves | Newton its '
        '| table force error (relative) | no solution | press finite |',
        '| --- ' * 11 + '|', *rows, ''])
    page = open(args.out).read() if os.path.exists(args.out) else ''
    if SECTION in page:
        page = page[:page.index(SECTION)].rstrip() + '\n\n'
    with open(args.out, 'w') as fh:
        fh.write(page + text)
    print(text)


if __name__ == '__main__':
    main()
