"""Sliding across the tissue: the force along sweeps at constant depth, today's
nodal contact beside the point contact.

Run:  .venv/bin/python benchmarks/bench_sliding.py [--quick]
Writes its section at the end of docs/benchmarks/error_vs_runtime.md (bench_accuracy.py
keeps it) and the plot docs/benchmarks/sliding.png.
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.common import machine, replace_section  # noqa: E402
from hapticsub_ros.core.files.config import load_scene, load_tissue  # noqa: E402
from hapticsub_ros.core.sim.simulator import build_simulator  # noqa: E402

HEADING = '## Sliding across the tissue'
SPAN = 0.06          # [m] the sweep runs from -SPAN to +SPAN (an arc of that length)


ACROSS = 0.0075      # [m] the flat patch's second line, L / 4 off its edges (y = 0)


def tip_path(scene, depth, across=0.0):
    """tip(s) for s in [-SPAN, SPAN]: `depth` below the rest surface along y = `across`
    (the flat patch: 0 runs along the mesh's edges, ACROSS through its triangles), or along
    the meridian through the hemisphere's pole."""
    if scene.name == 'flat_patch':
        return lambda s: np.array([s, across, -depth])
    radius = scene.geometry['radius']
    return lambda s: np.array([(radius - depth) * np.sin(s / radius), 0.0,
                               -radius + (radius - depth) * np.cos(s / radius)])


def sweep(sim, scene, depth, speed, across=0.0):
    """(positions, |force| [N], step us, centre node) of a press at -SPAN, a hold, and
    the slide."""
    for k in range(300):
        sim.step(tip_path(scene, depth * (k + 1) / 300, across)(-SPAN))
    tip = tip_path(scene, depth, across)
    for _ in range(200):
        sim.step(tip(-SPAN))
    n = int(round(2 * SPAN / speed / 1e-3))
    s = np.linspace(-SPAN, SPAN, n + 1)
    force, times = np.empty(n + 1), np.empty(n + 1)
    centre = np.empty(n + 1, dtype=np.int64)
    for k in range(n + 1):
        t0 = time.perf_counter_ns()
        f = sim.step(tip(s[k]))
        times[k] = (time.perf_counter_ns() - t0) / 1e3
        force[k] = np.linalg.norm(f)
        centre[k] = sim.contact
    return s, force, times, centre


def loop_work(sim, scene, depth=0.005, strokes=3):
    """Work [J] the hand does on the tissue over a closed path: a press to `depth` off the
    edges (y = 4 mm), `strokes` slides of 60 mm there and back at 20 and at 100 mm/s, and
    the release, trapezoidal in the force on the stylus. Negative: energy created."""
    def tip(s, d):
        return tip_path(scene, d, 0.004)(s) if scene.name == 'flat_patch' else \
            tip_path(scene, d)(s) + np.array([0.0, 0.004, 0.0])
    path = [tip(-0.03, depth * k / 300) for k in range(1, 301)] + [tip(-0.03, depth)] * 200
    for speed in (0.02, 0.1):
        n = int(0.06 / speed / 1e-3)
        for _ in range(strokes):
            path += [tip(-0.03 + 0.06 * k / n, depth) for k in range(n)]
            path += [tip(0.03 - 0.06 * k / n, depth) for k in range(n)]
    path += [tip(-0.03, depth * (1 - k / 300)) for k in range(301)]
    path += [tip(-0.03, -0.002)] * 300
    sim.reset()
    work, last = 0.0, np.zeros(3)
    for k, p in enumerate(path):
        f = sim.step(p)
        if k:
            work -= 0.5 * float((last + f) @ (p - path[k - 1]))
        last = f
    return work


def hand_energy(scene_name, delay_ms):
    """Energy [J] the device chain gives the hand over the scripted sweep (press, 3 slides
    of 60 mm there and back, release) with the shipped scene's contact, through the
    driver's local force model and passivity controller (`tools/teleop.run_chain`)."""
    from hapticsub_ros.tools.teleop import run_chain
    return run_chain(scene=scene_name, trajectory='sweep', depth=0.005, delay_ms=delay_ms,
                     cycles=3, sweep_length=0.06, ramp_s=0.3, hold_s=2.0).energy


def _row(label, depth, speed, model, s, f, t, centre):
    mean = f.mean()
    steps = np.abs(np.diff(f))
    switched = np.diff(centre) != 0
    return (label, depth, speed, model, (f.max() - f.min()) / 2 / mean, steps.max() / mean,
            steps.max() * 1e3, steps[switched].max() / mean if switched.any() else 0.0,
            float(np.median(t)))


def run(quick):
    rows, curves = [], {}
    for name in ('flat_patch', 'hemisphere'):
        scene = load_scene(name)
        tissue = load_tissue(scene.tissue)
        t0 = time.perf_counter()
        sims = {'node': build_simulator(scene, tissue, contact_kind='node')}
        t1 = time.perf_counter()
        sims['point'] = build_simulator(scene, tissue, contact_kind='point')
        calibrate_s = time.perf_counter() - t1 - (t1 - t0)
        for sim in sims.values():
            sim.precompute()
        for depth in ((0.005,) if quick else (0.002, 0.005, 0.01)):
            for speed in ((0.1,) if quick else (0.02, 0.1)):
                lines = (0.0, ACROSS) if name == 'flat_patch' else (0.0,)
                for across, (model, sim) in ((a, m) for a in lines for m in sims.items()):
                    sim.reset()
                    s, f, t, centre = sweep(sim, scene, depth, speed, across)
                    label = name + (f', y = {across * 1e3:.1f} mm' if across else '')
                    rows.append(_row(label, depth, speed, model, s, f, t, centre))
                    if (speed == 0.02 or quick) and not across:
                        curves[(name, depth, model)] = (s, f)
        rows.append((name, 'calibration', calibrate_s))
        for model, sim in sims.items():
            rows.append((name, 'loop', model, loop_work(sim, scene)))
        for delay in (0.0, 20.0):
            rows.append((name, 'hand', delay, hand_energy(name, delay)))
    return rows, curves


def report(rows):
    lines = [HEADING, '',
             f'Command: `.venv/bin/python benchmarks/bench_sliding.py`. Machine: {machine()}. '
             'Tissue paper_default, 2 rings, the scenes\' integrators. A press to the depth at '
             f'-{SPAN * 1e3:.0f} mm, a hold, then a slide at constant depth to '
             f'+{SPAN * 1e3:.0f} mm (on the flat patch, L = 30 mm, along y = 0, the mesh\'s '
             f'edges, and along y = {ACROSS * 1e3:.1f} mm, across its triangles; along the '
             'meridian through the pole on the hemisphere, L about 20 mm), one step a ms. '
             '"Range": half the spread of |F| along the slide over its mean; "step": the '
             'largest change of |F| in one 1 ms step; "step us": the median time of '
             '`Simulator.step`; "at switches": the largest change in a step where the '
             'subdivided area moved to another centre node. Node: the paper\'s nodal '
             'contact; point: the surface point under the tip held (`contact: point`, the '
             'shipped scenes\'). Target: step below 1% of the force, flat-patch range '
             'within +-2%.', '',
             '| scene | depth mm | speed mm/s | contact | range +-% | step % | step mN | '
             'at switches % | step us |',
             '| --- | --- | --- | --- | --- | --- | --- | --- | --- |']
    notes = []
    for row in rows:
        if row[1] == 'calibration':
            notes.append(f'{row[0]}: calibrating the point contact\'s spread took '
                         f'{row[2]:.1f} s at build time.')
            continue
        if row[1] == 'hand':
            notes.append(f'{row[0]}, at the hand through the device chain with '
                         f'{row[2]:.0f} ms one-way delay (`hand_energy`): '
                         f'{row[3]:+.2e} J given to the hand (<= 0: passive).')
            continue
        if row[1] == 'loop':
            notes.append(f'{row[0]}, {row[2]} contact: work by the hand over a closed path '
                         f'(5 mm deep, 6 strokes of 60 mm there and back, `loop_work`): '
                         f'{row[3]:+.2e} J{" (energy created)" if row[3] < 0 else ""}.')
            continue
        name, depth, speed, model, rng, step, step_mn, at_switch, us = row
        lines.append(f'| {name} | {depth * 1e3:.0f} | {speed * 1e3:.0f} | {model} | '
                     f'{rng * 100:.1f} | {step * 100:.2f} | {step_mn:.1f} | '
                     f'{at_switch * 100:.2f} | {us:.1f} |')
    lines += [''] + notes + ['', '![force along the slides](sliding.png)', '']
    return '\n'.join(lines)


def plot(curves, path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    names = sorted({k[0] for k in curves})
    fig, axes = plt.subplots(1, len(names), figsize=(6 * len(names), 4))
    for ax, name in zip(np.atleast_1d(axes), names):
        for (scene, depth, model), (s, f) in sorted(curves.items()):
            if scene == name:
                ax.plot(s * 1e3, f, '-' if model == 'point' else ':',
                        label=f'{model}, {depth * 1e3:.0f} mm')
        ax.set_title(f'{name}: slide at 20 mm/s')
        ax.set_xlabel('position along the slide [mm]')
        ax.set_ylabel('|F| [N]')
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--quick', action='store_true')
    parser.add_argument('--out', default='docs/benchmarks/error_vs_runtime.md')
    args = parser.parse_args()
    rows, curves = run(args.quick)
    text = report(rows)
    print(text)
    replace_section(args.out, HEADING, text)
    plot(curves, os.path.join(os.path.dirname(args.out) or '.', 'sliding.png'))


if __name__ == '__main__':
    main()
