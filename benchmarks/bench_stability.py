"""Stability map: stiffness x node mass x time step x depth x stylus speed, per integrator.

Run:  .venv/bin/python benchmarks/bench_stability.py [--out docs/benchmarks/stability.md]

`symplectic` here is plain semi-implicit Euler with one step per h (no sub-steps): the case
an explicit scheme blows up on. `implicit` is the linearised backward-Euler step; `auto`
is what the simulator uses (stable sub-steps or the implicit step). Verdicts and measures
are those of hapticsub_ros/tools/stability_runs.py.
"""
import argparse
import itertools
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.common import emit, machine  # noqa: E402
from hapticsub_ros.tools.stability_runs import ENERGY_FACTOR, FORCE_FACTOR, FORCE_MARGIN, L, run  # noqa

STIFFNESS = (1.0, 1e2, 1e3, 1e4, 1e5)
MASS = (1e-6, 1e-4, 1e-2, 1e-1)
STEP = (1e-4, 1e-3, 5e-3)
DEPTH = (0.5 * L, 3 * L)
SPEED = (0.02, 2.0)
METHODS = ('symplectic', 'implicit', 'auto')
RATIOS = (1e-3, 1e3)   # Km / Kh at the extremes (a stiff membrane over soft tissue, and back)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', default='docs/benchmarks/stability.md')
    args = parser.parse_args()
    results = {}
    for k, m, h, d, v in itertools.product(STIFFNESS, MASS, STEP, DEPTH, SPEED):
        for method in METHODS:
            results[(k, m, h, d, v, method)] = run(
                k, m, h, d, v, method, substeps=1 if method == 'symplectic' else None,
                max_steps=int(min(3000, 0.5 / h)))
    lines = ['# Stability map', '',
             'Command: `.venv/bin/python benchmarks/bench_stability.py`', '',
             f'Machine: {machine()}. Flat patch, 3 rings (37 nodes), L = 30 mm, Kh = Km = k, '
             'node mass m, damping D = sqrt(k m) (ratio 0.5 for a home spring). Press at the '
             f'centre to the depth at the stylus speed, hold up to 0.5 s (at most 3000 steps). '
             f'Stable: finite, energy <= {ENERGY_FACTOR:g} x (max(static, pinned) energy + '
             'm v^2 / 2 of the driven node), peak '
             f'force <= {FORCE_FACTOR:g} x max(static, pinned) force + {FORCE_MARGIN:g} N, '
             'where "pinned" is the state with only the held node moved (the most a fast '
             'press on heavy nodes can feel before the mesh follows; hapticsub_ros/tools/stability_runs.py). '
             '`symplectic` = one semi-implicit Euler step per h, no sub-steps.', '']
    for method in METHODS:
        sub = {key: r for key, r in results.items() if key[5] == method}
        stable = sum(r['stable'] for r in sub.values())
        at_1ms = [r for key, r in sub.items() if key[2] == 1e-3]
        lines.append(f'- **{method}**: stable in {stable} of {len(sub)} cases; at h = 1 ms '
                     f'{sum(r["stable"] for r in at_1ms)} of {len(at_1ms)}; median cost '
                     f'{np.median([r["cost_us"] for r in sub.values()]):.1f} us a step')
    lines += ['', '## Stable cases per stiffness and mass (all steps, depths and speeds: '
              f'{len(STEP) * len(DEPTH) * len(SPEED)} cases a cell)', '']
    for method in METHODS:
        lines += [f'### {method}', '', '| k [N/m] \\ m [kg] | ' + ' | '.join(
            f'{m:g}' for m in MASS) + ' |', '| --- ' * (len(MASS) + 1) + '|']
        for k in STIFFNESS:
            cells = []
            for m in MASS:
                rs = [r for key, r in results.items()
                      if key[0] == k and key[1] == m and key[5] == method]
                cells.append(f'{sum(r["stable"] for r in rs)}/{len(rs)}')
            lines.append(f'| {k:g} | ' + ' | '.join(cells) + ' |')
        lines.append('')
    lines += ['## The automatic choice at h = 1 ms', '',
              '| k | m | depth | speed | picks | sub-steps | stable | settled force error | '
              'cost us |', '| --- ' * 9 + '|']
    for (k, m, h, d, v, method), r in results.items():
        if method == 'auto' and h == 1e-3:
            err = '-' if not np.isfinite(r['force_error']) else f'{r["force_error"]:.1e}'
            lines.append(f'| {k:g} | {m:g} | {d / L:g} L | {v:g} | {r["method"]} | '
                         f'{r["substeps"]} | {"yes" if r["stable"] else "**NO**"} | {err} | '
                         f'{r["cost_us"]:.1f} |')
    lines += ['', '"-" in the force error: not settled within the hold (slow, heavy cases: '
              'periods of seconds).', '']
    lines += ratio_extremes()
    # The tissue-range section is bench_tissue_range.py's: keep it.
    from benchmarks.bench_tissue_range import SECTION
    old = open(args.out).read() if os.path.exists(args.out) else ''
    kept = old[old.index(SECTION):] if SECTION in old else ''
    emit('\n'.join(lines) + '\n' + kept, args.out)


def ratio_extremes():
    """The same press with Km = q Kh at the extreme ratios, at h = 1 ms: stable cases per
    stiffness Kh and mass, implicit and auto."""
    lines = ['## Km / Kh at the extremes (h = 1 ms)', '',
             f'Km = q Kh with q in {", ".join(f"{q:g}" for q in RATIOS)}; Kh = k as above, '
             f'depths {", ".join(f"{d / L:g} L" for d in DEPTH)}, speeds '
             f'{", ".join(f"{v:g}" for v in SPEED)} m/s: '
             f'{len(DEPTH) * len(SPEED)} cases a cell.', '']
    for q in RATIOS:
        for method in ('implicit', 'auto'):
            cells = {}
            for k, m, d, v in itertools.product(STIFFNESS, MASS, DEPTH, SPEED):
                r = run(k, m, 1e-3, d, v, method, q=q, max_steps=500)
                cells.setdefault((k, m), []).append(r['stable'])
            total = sum(sum(c) for c in cells.values())
            lines += [f'### q = {q:g}, {method}: stable in {total} of '
                      f'{sum(len(c) for c in cells.values())}', '',
                      '| Kh [N/m] \\ m [kg] | ' + ' | '.join(f'{m:g}' for m in MASS) + ' |',
                      '| --- ' * (len(MASS) + 1) + '|']
            for k in STIFFNESS:
                lines.append(f'| {k:g} | ' + ' | '.join(
                    f'{sum(cells[(k, m)])}/{len(cells[(k, m)])}' for m in MASS) + ' |')
            lines.append('')
    return lines


if __name__ == '__main__':
    main()
