"""Calibration time per shipped scene: this checkout against an earlier one, in one run.

    .venv/bin/python benchmarks/bench_calibration.py --before /tmp/a349559 [--out FILE]

Times `hapticsub calibrate --tissue paper_default --scene S --output T.yaml` (table only,
rings 1-3, 50 points; both cores) for each scene, alternating the two checkouts, and checks
that the tables agree. Then, for this checkout only: Newton iterations, factorisations and
fallbacks per table and where the time goes (one process, phases from the job's log), and
the organ cap at its shipped node count and at about 4x that.

`--before` is a source tree whose `hapticsub_ros` is imported through PYTHONPATH (a `git
worktree add /tmp/a349559 a349559`).
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from common import emit, machine  # noqa: E402

ROOT = os.path.dirname(HERE)
SCENES = ('flat_patch', 'hemisphere', 'organ_cap')
CLI = 'import sys; from hapticsub_ros.tools.cli import main; sys.exit(main())'


def timed_command(tree, scene, out, tissue='paper_default'):
    env = dict(os.environ, PYTHONPATH=tree)
    t0 = time.perf_counter()
    result = subprocess.run([sys.executable, '-c', CLI, 'calibrate', '--tissue', tissue,
                             '--scene', scene, '--output', out, '--force'] if tree == ROOT
                            else [sys.executable, '-c', CLI, 'calibrate', '--tissue', tissue,
                                  '--scene', scene, '--output', out],
                            env=env, capture_output=True, text=True, cwd=tree)
    if result.returncode != 0:
        raise SystemExit(f'{tree}: {scene}: {result.stderr[-2000:]}')
    return time.perf_counter() - t0


def arrays(path, scene):
    def leaves(d, prefix=''):
        if isinstance(d, dict):
            for k, v in d.items():
                if k not in ('provenance', 'inputs'):
                    yield from leaves(v, f'{prefix}.{k}')
        elif isinstance(d, list) and d and isinstance(d[0], (int, float)):
            yield prefix, np.asarray(d, dtype=float)
    with open(path) as fh:
        return dict(leaves(yaml.safe_load(fh)['/**']['ros__parameters']['lut'][scene]))


def agreement(a, b, scene):
    la, lb = arrays(a, scene), arrays(b, scene)
    if set(la) != set(lb):
        return f'keys differ: {sorted(set(la) ^ set(lb))[:3]}'
    return f'{max(np.max(np.abs(la[k] / lb[k] - 1.0)) for k in la):.1e}'


def phases(scene, jobs=1):
    """(seconds per phase, solver counts) of one in-process run (one process)."""
    from hapticsub_ros.calibration import job
    from hapticsub_ros.core.statics import lut_calibration
    from hapticsub_ros.core.statics.press_newton import BorderedPress
    stamps = []
    counts = {'iterations': 0, 'factorisations': 0, 'newton_points': 0, 'fallbacks': 0}
    made = []
    original = BorderedPress.__init__

    def init(self, *a, **k):
        original(self, *a, **k)
        made.append(self)
    BorderedPress.__init__ = init
    area_init = lut_calibration.AreaProblem.__init__
    areas = []

    def track(self, *a, **k):
        area_init(self, *a, **k)
        areas.append(self)
    lut_calibration.AreaProblem.__init__ = track
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        job.calibrate_tissue('paper_default', scene, output=os.path.join(tmp, 'T.yaml'),
                             jobs=jobs, force=True,
                             log=lambda m: stamps.append((time.perf_counter() - t0, m)))
    BorderedPress.__init__ = original
    lut_calibration.AreaProblem.__init__ = area_init
    for b in made:
        counts['iterations'] += b.iterations
        counts['factorisations'] += b.factorisations
    for a in areas:
        counts['newton_points'] += a.newton_points
        counts['fallbacks'] += sum(a.fallbacks.values())
    return stamps, counts


def scaled_organ(subdivisions):
    """A scene file of the organ cap made from an icosphere of `subdivisions` (3: shipped)."""
    from hapticsub_ros.core.surface.mesh import icosphere
    v, f = icosphere(subdivisions, 1.0)
    v = v * np.array([0.12, 0.08, 0.05])
    f = f[v[f].mean(axis=1)[:, 2] > 0.012]
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    v, f = v[used] - np.array([0.0, 0.0, 0.05]), remap[f]
    top = int(np.argmax(v[:, 2]))
    folder = tempfile.mkdtemp(prefix='organ_')
    with open(os.path.join(folder, 'organ.obj'), 'w') as fh:
        fh.writelines(f'v {x:.9f} {y:.9f} {z:.9f}\n' for x, y, z in v)
        fh.writelines(f'f {a + 1} {b + 1} {c + 1}\n' for a, b, c in f)
    scene = os.path.join(folder, f'organ_cap_{subdivisions}.yaml')
    with open(scene, 'w') as fh:
        yaml.safe_dump({'scene': {
            'name': f'organ_cap_{subdivisions}', 'geometry': {
                'type': 'mesh_file', 'file': 'organ.obj', 'scale': 1.0},
            'tissue': 'paper_default', 'contact_node': top, 'calibration_samples': 4,
            'rings': 2, 'integrator': 'auto', 'contact': 'point', 'time_step': 0.001,
            'outputs': {'mesh': True}, 'device': {'trajectory': 'press', 'depth': 0.006}}},
            fh)
    return scene, len(v)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--before', default='', help='source tree of the earlier code')
    ap.add_argument('--rounds', type=int, default=1)
    ap.add_argument('--out', default='')
    args = ap.parse_args()
    lines = ['# Calibration time', '', f'Machine: {machine()}.', '',
             '`hapticsub calibrate --tissue paper_default --scene S --output T.yaml` (table '
             'only, rings 1-3, 50 points), wall time; the two checkouts alternate, '
             f'{args.rounds} round(s), the best of each.', '',
             '| scene | before [s] | now [s] | speed-up | tables agree (max relative '
             'difference) |', '| --- | --- | --- | --- | --- |']
    with tempfile.TemporaryDirectory() as tmp:
        for scene in SCENES:
            best = {}
            for _ in range(args.rounds):
                for tree in ([args.before] if args.before else []) + [ROOT]:
                    out = os.path.join(tmp, f'{scene}_{len(best)}_{os.path.basename(tree)}.yaml')
                    dt = timed_command(tree, scene, out)
                    key = 'before' if tree == args.before else 'now'
                    if dt < best.get(key, (1e9, ''))[0]:
                        best[key] = (dt, out)
            shipped = os.path.join(ROOT, 'config', 'tissues', 'paper_default.yaml')
            agree = agreement(best['now'][1], best['before'][1] if 'before' in best else
                              shipped, scene)
            before = f"{best['before'][0]:.1f}" if 'before' in best else '-'
            ratio = f"{best['before'][0] / best['now'][0]:.1f}x" if 'before' in best else '-'
            lines.append(f"| {scene} | {before} | {best['now'][0]:.1f} | {ratio} | {agree} |")
            print(lines[-1], flush=True)
    lines += ['', '## Where the time goes (this checkout, one process)', '',
              '| scene | phase ends at [s] | what | ', '| --- | --- | --- |']
    solver = ['', '## Solver work per run (one process)', '',
              '| scene | points by Newton | fallbacks to Brent | Newton iterations | '
              'factorisations |', '| --- | --- | --- | --- | --- |']
    for scene in SCENES:
        stamps, counts = phases(scene)
        for t, message in stamps:
            if message.startswith(('calibrating', 'node corrections', 'node factors',
                                   'table calibrated', 'wrote')):
                lines.append(f'| {scene} | {t:.2f} | {message[:90]} |')
        solver.append(f"| {scene} | {counts['newton_points']} | {counts['fallbacks']} | "
                      f"{counts['iterations']} | {counts['factorisations']} |")
    lines += solver
    lines += ['', '## Growth with the mesh (organ cap, this checkout, both cores)', '',
              '| icosphere subdivisions | nodes | wall [s] |', '| --- | --- | --- |']
    for level in (3, 4):
        scene, nodes = scaled_organ(level)
        with tempfile.TemporaryDirectory() as tmp:
            dt = timed_command(ROOT, scene, os.path.join(tmp, 'T.yaml'))
        lines.append(f'| {level} | {nodes} | {dt:.1f} |')
        print(lines[-1], flush=True)
    emit('\n'.join(lines) + '\n', args.out)


if __name__ == '__main__':
    main()
