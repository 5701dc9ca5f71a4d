"""The ball-tipped tool: its force against depth on the coarse mesh and under 1, 2 and 3 rings
of subdivision with the shipped tables, why radii between the shipped ones are not
interpolated, the shape it presses, the step time against the point's, and a figure.

Run:  .venv/bin/python benchmarks/bench_ball.py [--out docs/benchmarks/ball.md]
Also writes docs/benchmarks/ball_mesh.png beside the report (with --out).

- Force against depth (statics, core/statics/ball_statics.py): the coarse mesh pressed by the ball
  (its contact node held at the ball's lowest point, every other node kept out: the
  calibration's target) at R/L = 0 (the point), 1/3, 1/2, 2/3, 1 and 1.5, on the flat patch
  and the hemisphere, at the scenes' contact nodes; beside it the largest deviation over
  the 50-point grid of the subdivided mesh pressed alike with the shipped table's constants
  (fresh solves), for 1, 2 and 3 rings.
- The running simulator (its free, frictionless ball, 2 rings), pressed and held at each
  depth: its deviation from the coarse press. Where a free ball smaller than the fine
  elements is pressed deeper than about its radius it slips off its node (a node pushed by a
  convex obstacle is unstable once push / R exceeds its springs' tangential stiffness).
- Interpolation: a table interpolated linearly in R/L between two shipped radii, checked
  at radii between them: the reason such radii are refused (with the command that
  calibrates them) instead of interpolated.
- The shape at x/L = 0.5: the deepest node's depth and how many nodes the ball holds,
  coarse and 2 rings.
- The step: the default scene's 2-ring hot step (held at x/L = 0.4), point against balls, in
  one run, the cases taking turns.
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.common import emit, machine  # noqa: E402
from hapticsub_ros.core.statics.ball_statics import BallPress  # noqa: E402
from hapticsub_ros.core.files.config import load_scene, load_tissue  # noqa: E402
from hapticsub_ros.core.files.lut import LookupTable  # noqa: E402
from hapticsub_ros.core.statics.lut_calibration import Calibrator, check_forces  # noqa: E402
from hapticsub_ros.core.sim.simulator import build_simulator  # noqa: E402

RATIOS = (0.0, 1 / 3, 0.5, 2 / 3, 1.0, 1.5)
GRID = (0.1, 0.25, 0.5, 0.75, 1.0)     # x / L
BETWEEN = ((0.8, 2 / 3, 1.0), (0.9, 2 / 3, 1.0), (1.25, 1.0, 1.5))   # R/L, its neighbours


def _scene(name):
    scene = load_scene(name)
    tissue = load_tissue(scene.tissue)
    return scene, tissue, scene.build_mesh(tissue)


def _table(tissue, scene, ratio):
    lut = LookupTable.for_scene(tissue, scene.name)
    return lut.for_ball(ratio, 1, '') if ratio else lut


def static_rows(name):
    """[(R/L, coarse forces on GRID [N], {rings: largest deviation on the table's grid})]."""
    scene, tissue, coarse = _scene(name)
    L = coarse.element_size()
    rows = []
    for ratio in RATIOS:
        cal = Calibrator(coarse, scene.contact_node, tool_radius=ratio * L)
        lut = _table(tissue, scene, ratio)
        target = cal.coarse_force(lut.grid)
        worst = {}
        for k in (1, 2, 3):
            pts = [(x, lut.kh[k][i], lut.km[k][i]) for i, x in enumerate(lut.grid)]
            worst[k] = float(np.abs(np.array(check_forces(cal, k, pts)) / target - 1).max())
        rows.append((ratio, [float(np.interp(x, lut.grid, target)) for x in GRID], worst))
    return rows, L


def pressed(name, ratio, x_over_l=0.5, rings=0, steps=1500):
    """The settled press of a ball R = ratio L (0: the point) to x/L: (simulator, centre)."""
    scene, tissue, coarse = _scene(name)
    L = coarse.element_size()
    sim = build_simulator(scene, tissue, rings=rings, tool_radius=ratio * L, sleep_tol=None)
    s, n = sim.coarse.node_rest[scene.contact_node], sim.coarse_normals[scene.contact_node]
    for k in range(steps):
        depth = x_over_l * L * min(1.0, (k + 1) / (steps / 3))
        centre = s + (ratio * L - depth) * n
        sim.step(centre)
    return sim, centre


def dynamic_rows(name, rings=2):
    """[(R/L, deviation of the simulator's settled force from the coarse press on GRID)]."""
    scene, _, coarse = _scene(name)
    L, node = coarse.element_size(), scene.contact_node
    rows = []
    for ratio in RATIOS[1:]:
        press = BallPress(coarse.copy(), coarse.node_rest[node], -coarse.vertex_normals()[node],
                          ratio * L, pin=node)
        devs = []
        for x in GRID:
            sim, centre = pressed(name, ratio, x, rings=rings)
            devs.append(float(np.linalg.norm(sim.step(centre)) / press.force(x * L) - 1.0))
        rows.append((ratio, devs))
    return rows


def interpolation_rows(name='flat_patch', rings=2):
    """[(R/L, its neighbours, largest deviation on the grid of the linear interpolation)]."""
    scene, tissue, coarse = _scene(name)
    L = coarse.element_size()
    rows = []
    for ratio, low, high in BETWEEN:
        a, b = _table(tissue, scene, low), _table(tissue, scene, high)
        w = (ratio - low) / (high - low)
        cal = Calibrator(coarse, scene.contact_node, tool_radius=ratio * L)
        target = cal.coarse_force(a.grid)
        pts = [(x, (1 - w) * a.kh[rings][i] + w * b.kh[rings][i],
                (1 - w) * a.km[rings][i] + w * b.km[rings][i]) for i, x in enumerate(a.grid)]
        dev = np.abs(np.array(check_forces(cal, rings, pts)) / target - 1)
        rows.append((ratio, low, high, float(dev.max()), float(a.grid[int(np.argmax(dev))])))
    return rows


class _Lowest:
    """A simulator whose tip is its ball's lowest point (the sliding benchmark's paths)."""

    def __init__(self, sim, radius):
        self.sim, self.lift = sim, np.array([0.0, 0.0, radius])

    def step(self, tip):
        return self.sim.step(tip + self.lift)

    @property
    def contact(self):
        return self.sim.contact


def sliding_rows(speed=0.02, depth=0.005):
    """[(R/L, rings, y [mm], range +-, largest 1 ms step, at the area's moves)] of the
    sliding benchmark's slide (benchmarks/bench_sliding.py) with a ball."""
    from benchmarks.bench_sliding import ACROSS, sweep
    scene, tissue, coarse = _scene('flat_patch')
    L = coarse.element_size()
    rows = []
    for ratio in (0.5, 1.0, 1.5):
        for rings in (0, 2):
            for across in (0.0, ACROSS):
                sim = build_simulator(scene, tissue, rings=rings, tool_radius=ratio * L)
                _, f, _, centre = sweep(_Lowest(sim, ratio * L), scene, depth, speed, across)
                steps = np.abs(np.diff(f)) / f.mean()
                moved = np.diff(centre) != 0
                rows.append((ratio, rings, across * 1e3, (f.max() - f.min()) / 2 / f.mean(),
                             steps.max(), steps[moved].max() if moved.any() else 0.0))
    return rows


def offset_rows(rings=2, offsets=np.linspace(0.0, 0.5, 5)):
    """[(R/L, depth [m], [deviation of the free ball's static force from the coarse press
    at each lateral offset / L along the mesh's edge])], the shipped table's constants."""
    scene, tissue, coarse = _scene('flat_patch')
    L = coarse.element_size()
    rows = []
    for ratio in (0.5, 1.0):
        cal = Calibrator(coarse, scene.contact_node, tool_radius=ratio * L)
        lut = _table(tissue, scene, ratio)
        area = cal.area(rings)
        for depth in (0.005, 0.015):
            area.refinement.scale_area(*lut(rings, depth / L))
            target = cal.coarse_force([depth / L])[0]
            rows.append((ratio, depth, [BallPress(area.refinement.mesh, [o * L, 0.0, 0.0],
                                                  [0.0, 0.0, -1.0], ratio * L).force(depth)
                                        / target - 1.0 for o in offsets]))
    return rows, offsets


def shape(name):
    """[(R/L, {rings: (deepest node's depth [mm], nodes held)})] at x/L = 0.5."""
    rows = []
    for ratio in RATIOS:
        out = {}
        for rings in (0, 2):
            sim, _centre = pressed(name, ratio, rings=rings)
            n = sim.coarse_normals[load_scene(name).contact_node]
            rest = sim.config.mesh.node_rest
            sink = (rest - sim.positions()) @ n
            held = sim.instruments[0].holder.held_nodes(sim.config) if ratio else None
            out[rings] = (1e3 * float(sink.max()), 'a point' if held is None else len(held))
        rows.append((ratio, out))
    return rows


def step_times(rounds=6, steps=2000, rings=2):
    """{case: median hot step [us]} on the default scene, `rings` rings."""
    cases = {'point': 0.0, 'ball R = L/2': 0.5, 'ball R = L': 1.0}
    sims = {name: pressed('flat_patch', ratio, x_over_l=0.4, rings=rings)
            for name, ratio in cases.items()}
    times = {name: [] for name in cases}
    for _ in range(rounds):
        for name, (sim, centre) in sims.items():
            for _ in range(steps):
                t0 = time.perf_counter_ns()
                sim.step(centre)
                times[name].append((time.perf_counter_ns() - t0) * 1e-3)
    return {name: float(np.median(t)) for name, t in times.items()}


def figure(path, rings=2):
    """The flat patch pressed to x/L = 0.5 with 2 rings by the point and by a ball of R =
    L/2: the section through the contact node along y = 0 (its nodes, and the ball), side by
    side."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, (ratio, title) in zip(axes, ((0.0, 'point'), (0.5, 'ball, R = L/2'))):
        sim, centre = pressed('flat_patch', ratio, rings=rings)
        rest, pos = sim.config.mesh.node_rest * 1e3, sim.positions() * 1e3
        line = np.flatnonzero(np.abs(rest[:, 1]) < 1e-6)
        line = line[np.argsort(rest[line, 0])]
        ax.plot(rest[line, 0], rest[line, 2], 'k--', linewidth=0.8, label='rest')
        ax.plot(pos[line, 0], pos[line, 2], 'o-', markersize=3, label='pressed')
        if ratio:
            r, c = ratio * sim.element_size * 1e3, centre * 1e3
            ax.add_patch(plt.Circle((c[0], c[2]), r, fill=False, color='r'))
        ax.set_title(f'{title}, x/L = 0.5, {rings} rings')
        ax.set_xlabel('x [mm] (y = 0)')
        ax.set_xlim(-90, 90)
        ax.set_aspect('equal')
    axes[0].set_ylabel('z [mm]')
    axes[0].set_ylim(-30, 40)
    axes[0].legend(loc='upper left')
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _pct(v):
    return f'{100 * v:+.3f}%'


def _force_section(name):
    rows, L = static_rows(name)
    lines = [f'## Force against depth, {name} (L = {L * 1e3:.1f} mm)', '',
             'Coarse force [N] at five depths; then the largest deviation of the subdivided '
             "mesh's force (the shipped table, statics) over the table's 50 depths.", '',
             '| R / L | ' + ' | '.join(f'x/L = {x:g}' for x in GRID) +
             ' | 1 ring | 2 rings | 3 rings |', '| --- |' + ' --- |' * (len(GRID) + 3)]
    for ratio, forces, worst in rows:
        lines.append(f'| {ratio:.3g} | ' + ' | '.join(f'{f:.4f}' for f in forces) + ' | ' +
                     ' | '.join(f'{100 * worst[k]:.4f}%' for k in (1, 2, 3)) + ' |')
    lines += ['', f'The running simulator ({name}, 2 rings, its free ball), pressed and held: '
              'its force against the coarse press.', '',
              '| R / L | ' + ' | '.join(f'x/L = {x:g}' for x in GRID) + ' |',
              '| --- |' + ' --- |' * len(GRID)]
    lines += [f'| {r:.3g} | ' + ' | '.join(_pct(d) for d in devs) + ' |'
              for r, devs in dynamic_rows(name)]
    lines += ['', f'## The shape at x/L = 0.5, {name}', '',
              '| R / L | deepest node, coarse [mm] | nodes held, coarse | deepest node, 2 '
              'rings [mm] | nodes held, 2 rings |', '| --- | --- | --- | --- | --- |']
    lines += [f'| {r:.3g} | {o[0][0]:.2f} | {o[0][1]} | {o[2][0]:.2f} | {o[2][1]} |'
              for r, o in shape(name)]
    return lines + ['']


def report():
    lines = ['# The ball-tipped tool', '',
             f'Machine: {machine()}. Command: `.venv/bin/python benchmarks/bench_ball.py '
             '--out docs/benchmarks/ball.md`.', '',
             'R = 0 is the point pressed at the node. The target of the calibration '
             '(`hapticsub calibrate --tool-radius`) is the coarse mesh pressed by the same '
             'ball to the same depth, its contact node held at the ball\'s lowest point '
             '(core/statics/ball_statics.py).', '']
    for name in ('flat_patch', 'hemisphere'):
        lines += _force_section(name)
    lines += ['## Radii between the shipped ones (flat patch, 2 rings)', '',
              'A table interpolated linearly in R/L between the two shipped radii around '
              'R, checked at R (statics, the 50 depths). The scales change with R where the '
              "ball's footprint meets another ring of fine nodes, at a depth that moves with "
              'R: so such a radius is refused, with the command that calibrates it (seconds '
              'on the flat patch).', '',
              '| R / L | between | largest deviation | at x/L |', '| --- | --- | --- | --- |']
    lines += [f'| {r:.3g} | {a:.3g} and {b:.3g} | {100 * d:.2f}% | {x:.2f} |'
              for r, a, b, d, x in interpolation_rows()]
    rows, offsets = offset_rows()
    lines += ['', '## The free ball over the fine nodes (flat patch, 2 rings, statics)', '',
              'The free ball (no node held: what the simulator runs) pressed at a lateral '
              'offset from the contact node along the mesh\'s edge (the fine nodes are L/2 '
              'apart), with the shipped table\'s constants: its force against the coarse press. '
              'Between fine nodes a small ball presses fewer of them, and pressed about its '
              'radius deep it goes between them (-100%): the node-only contact\'s limit, which '
              'the calibration (its node held) does not have.', '',
              '| R / L | depth [mm] | ' + ' | '.join(f'offset {o:.3g} L' for o in offsets) +
              ' |', '| --- | --- |' + ' --- |' * len(offsets)]
    lines += [f'| {r:.3g} | {d * 1e3:.0f} | ' + ' | '.join(_pct(e) for e in errs) + ' |'
              for r, d, errs in rows]
    lines += ['', '## Sliding (flat patch, 5 mm deep, 20 mm/s, -60 to +60 mm)', '',
              "The sliding benchmark's slide with the ball's lowest point on its path. "
              'Target: no 1 ms step above 1% of the force, range within +-2%.', '',
              '| R / L | rings | y [mm] | range +- | largest 1 ms step | at the area\'s moves |',
              '| --- | --- | --- | --- | --- | --- |']
    lines += [f'| {r:.3g} | {k} | {y:.1f} | {100 * a:.1f}% | {100 * b:.2f}% | {100 * c:.2f}% |'
              for r, k, y, a, b, c in sliding_rows()]
    times = step_times()
    base = times['point']
    lines += ['', '## The step (flat patch, 2 rings, held at x/L = 0.4)', '',
              '| tool | median hot step [us] | / point |', '| --- | --- | --- |']
    lines += [f'| {name} | {t:.1f} | {t / base:.2f} |' for name, t in times.items()]
    lines += ['', 'The section through the contact node (y = 0) pressed to x/L = 0.5 with 2 '
              'rings: the point\'s spike beside the ball\'s dimple.', '',
              '![point and ball](ball_mesh.png)', '']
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
