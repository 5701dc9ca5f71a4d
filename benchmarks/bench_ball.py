"""The ball-tipped tool on the coarse mesh: its force against depth beside the point's, the
shape it presses, the step time against the point's, and a figure of the two dimples.

Run:  .venv/bin/python benchmarks/bench_ball.py [--out docs/benchmarks/ball.md]
Also writes docs/benchmarks/ball_mesh.png beside the report (with --out): the pressed
section through the contact node for the point and two balls.

- Force against depth: the ball's static curve (ForceCurve.of_ball: the simulator's step
  held at each depth until at rest) at R/L = 1/3, 2/3, 1 and 1.5, the point's (R = 0:
  ForceCurve.of_node, statics) beside it, on the flat patch and the hemisphere, at the
  scenes' contact nodes. Coarse mesh only: subdivision with a ball needs a table with an
  R/L coordinate, which the calibration cannot make yet.
- The shape at x/L = 0.5: the deepest node's depth below the rest surface, and how many
  nodes the ball holds.
- The step: the default scene's coarse hot step (held at x/L = 0.4), point against ball, in
  one run, the cases taking turns.
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.common import emit, machine  # noqa: E402
from hapticsub_ros.core.config import load_scene, load_tissue  # noqa: E402
from hapticsub_ros.core.local_model import ForceCurve  # noqa: E402
from hapticsub_ros.core.simulator import build_simulator  # noqa: E402

RATIOS = (0.0, 1 / 3, 2 / 3, 1.0, 1.5)
GRID = (0.1, 0.25, 0.5, 0.75, 1.0)     # x / L


def curves(scene_name):
    """{R/L: (forces [N] on GRID)} and L [m] on a scene's coarse mesh."""
    scene = load_scene(scene_name)
    coarse = scene.build_mesh(load_tissue(scene.tissue))
    L = coarse.element_size()
    out = {}
    for ratio in RATIOS:
        curve = ForceCurve.of_ball(coarse, scene.contact_node, ratio * L) if ratio else \
            ForceCurve.of_node(coarse, scene.contact_node)
        out[ratio] = [curve.force(x * L) for x in GRID]
    return out, L


def pressed(scene_name, ratio, x_over_l=0.5, steps=1500):
    """The settled press of a ball R = ratio L (0: the point) to x/L: (simulator, centre)."""
    scene = load_scene(scene_name)
    tissue = load_tissue(scene.tissue)
    L = scene.build_mesh(tissue).element_size()
    sim = build_simulator(scene, tissue, rings=0, tool_radius=ratio * L)
    s, n = sim.coarse.node_rest[scene.contact_node], sim.coarse_normals[scene.contact_node]
    for k in range(steps):
        depth = x_over_l * L * min(1.0, (k + 1) / (steps / 3))
        centre = s + (ratio * L - depth) * n
        sim.step(centre)
    return sim, centre


def shape(scene_name):
    """[(R/L, deepest node's depth [mm], nodes held)] at x/L = 0.5."""
    rows = []
    for ratio in RATIOS:
        sim, _centre = pressed(scene_name, ratio)
        n = sim.coarse_normals[load_scene(scene_name).contact_node]
        sink = (sim.coarse.node_rest - sim.positions()) @ n
        held = sim.holder.held_nodes(sim.config) if ratio else None
        rows.append((ratio, 1e3 * float(sink.max()),
                     'a point' if held is None else str(len(held))))
    return rows


def step_times(rounds=6, steps=2000):
    """{case: median hot step [us]} on the default scene's coarse mesh."""
    cases = {'point': 0.0, 'ball R = L/2': 0.5, 'ball R = L': 1.0}
    sims = {name: pressed('flat_patch', ratio, x_over_l=0.4) for name, ratio in cases.items()}
    times = {name: [] for name in cases}
    for _ in range(rounds):
        for name, (sim, centre) in sims.items():
            for _ in range(steps):
                t0 = time.perf_counter_ns()
                sim.step(centre)
                times[name].append((time.perf_counter_ns() - t0) * 1e-3)
    return {name: float(np.median(t)) for name, t in times.items()}


def figure(path):
    """The flat patch pressed to x/L = 0.5 by the point and by balls R = L/2 and L: the
    section through the contact node along y = 0 (the nodes on it, and the ball), side by
    side."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharey=True)
    for ax, (ratio, title) in zip(axes, ((0.0, 'point'), (0.5, 'ball, R = L/2'),
                                         (1.0, 'ball, R = L'))):
        sim, centre = pressed('flat_patch', ratio)
        rest, pos = sim.coarse.node_rest * 1e3, sim.positions() * 1e3
        line = np.flatnonzero(np.abs(rest[:, 1]) < 1e-6)
        line = line[np.argsort(rest[line, 0])]
        ax.plot(rest[line, 0], rest[line, 2], 'k--', linewidth=0.8, label='rest')
        ax.plot(pos[line, 0], pos[line, 2], 'o-', markersize=3, label='pressed')
        if ratio:
            r, c = ratio * sim.element_size * 1e3, centre * 1e3
            ax.add_patch(plt.Circle((c[0], c[2]), r, fill=False, color='r'))
        ax.set_title(f'{title}, x/L = 0.5 (coarse)')
        ax.set_xlabel('x [mm] (y = 0)')
        ax.set_xlim(-90, 90)
        ax.set_aspect('equal')
    axes[0].set_ylabel('z [mm]')
    axes[0].set_ylim(-30, 40)
    axes[0].legend(loc='upper left')
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def report():
    lines = ['# The ball-tipped tool (coarse mesh)', '',
             f'Machine: {machine()}. Command: `.venv/bin/python benchmarks/bench_ball.py '
             '--out docs/benchmarks/ball.md`.', '',
             'Coarse mesh only: a ball with subdivision is refused until the tables have an '
             'R/L coordinate (the calibration cannot make one yet), so the columns of 1, 2 '
             'and 3 rings are not here. R = 0 is the point pressed at the node (statics).', '',
             'What the tables show: while one node is held the ball presses as the point '
             'does; a ball of R >= L takes more nodes once deep enough (more force). A ball '
             'of R = L/3 pressed past about 2R slips off the node it holds (frictionless) '
             'and goes between the coarse nodes, which hold it no more (the triangles do '
             'not push: a node-only contact): on the coarse mesh use R >= 2L/3 or shallow '
             'presses, until the subdivided area, whose nodes are L/2^rings apart, can take '
             'the ball.', '']
    for scene in ('flat_patch', 'hemisphere'):
        table, L = curves(scene)
        lines += [f'## Force against depth [N], {scene} (L = {L * 1e3:.1f} mm)', '',
                  '| R / L | ' + ' | '.join(f'x/L = {x:g}' for x in GRID) + ' |',
                  '| --- |' + ' --- |' * len(GRID)]
        for ratio, forces in table.items():
            lines.append(f'| {ratio:.3g} | ' + ' | '.join(f'{f:.4f}' for f in forces) + ' |')
        lines += ['', f'## The shape at x/L = 0.5, {scene}', '',
                  '| R / L | deepest node [mm] | nodes held |', '| --- | --- | --- |']
        lines += [f'| {r:.3g} | {d:.2f} | {c} |' for r, d, c in shape(scene)]
        lines.append('')
    times = step_times()
    base = times['point']
    lines += ['## The step (flat patch, coarse, held at x/L = 0.4)', '',
              '| tool | median hot step [us] | / point |', '| --- | --- | --- |']
    lines += [f'| {name} | {t:.1f} | {t / base:.2f} |' for name, t in times.items()]
    lines += ['', 'The section through the contact node (y = 0) pressed to x/L = 0.5: the '
              'point, and balls of R = L/2 and L, each holding the contact node alone; the '
              'coarse edges from it cut through the larger ball (a node-only contact on '
              'elements of the ball\'s size).', '', '![point and ball](ball_mesh.png)', '']
    return '\n'.join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', default='', help='write the report there (and the figure '
                        'beside it)')
    args = parser.parse_args()
    emit(report(), args.out)
    if args.out:
        figure(os.path.join(os.path.dirname(args.out), 'ball_mesh.png'))


if __name__ == '__main__':
    main()
