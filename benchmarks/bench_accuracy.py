"""Error against run time: coarse, local 1-3 rings and auto, global subdivision once and twice.

Run:  .venv/bin/python benchmarks/bench_accuracy.py [--quick] [--out docs/benchmarks/error_vs_runtime.md]

For each scene and level of detail: microseconds per haptic step (median, p99; a press held
at x/L = 0.5 after a ramp), node count, the static force error against the coarse target
Fc(x) with calibrated constants (the shipped table for local levels, a direct calibration
for global ones) and with unchanged constants, and the displacement error near the contact
(RMS over the coarse vertices within 2 rings of it, divided by x) against the finest global
reference, at x/L = 0.25, 0.5 and 1.
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.common import emit, kept_section, machine  # noqa: E402
from benchmarks.bench_sliding import HEADING as SLIDING_HEADING  # noqa: E402
from hapticsub_ros.core.statics.lut_calibration import AreaProblem, PressProblem, solve_monotone  # noqa
from hapticsub_ros.core.files.config import load_scene, load_tissue  # noqa: E402
from hapticsub_ros.core.files.lut import LookupTable  # noqa: E402
from hapticsub_ros.core.surface.mesh import flat_patch, make_mesh  # noqa: E402
from hapticsub_ros.core.sim.ring_choice import RingChooser  # noqa: E402
from hapticsub_ros.core.sim.simulator import Simulator  # noqa: E402
from hapticsub_ros.core.surface.subdivision import Topology, refine  # noqa: E402

DEPTHS = (0.25, 0.5, 1.0)


def scenes(quick):
    tissue = load_tissue('paper_default')
    out = []
    for name in ('flat_patch', 'hemisphere'):
        scene = load_scene(name)
        out.append((name, scene.build_mesh(tissue), LookupTable.for_scene(tissue, name),
                    ('coarse', 1, 2, 3, 'auto', 'global1', 'global2'), 'global2'))
    rings = 20 if quick else 58
    v, f = flat_patch(rings, 0.03)
    big = make_mesh(v, f, kh=tissue.home_stiffness, km=tissue.mesh_stiffness,
                    mass=tissue.node_mass, damping=tissue.damping, source='big_patch')
    # The 6-ring patch's table serves the large patch (same L, interior node: the
    # deformation has decayed long before the edge of either).
    # Its global levels (41k, 164k nodes) are timed, but their static solves (direct sparse
    # factorisations of 123k+ unknowns inside a root search) take too long here: the
    # displacement reference is local 3 rings.
    out.append((f'flat_patch_{big.n_nodes}', big,
                LookupTable.for_scene(tissue, 'flat_patch').without_node_factors(),
                ('coarse', 1, 2, 3, 'auto', 'global1'), 3))
    return out


def global_mesh(coarse, times):
    mesh = coarse
    for _ in range(times):
        topo = Topology(mesh.node_rest, mesh.tri_nodes)
        ref = refine(mesh, topo, np.ones(len(mesh.tri_nodes), dtype=bool))
        mesh = ref.mesh
        mesh.node_level[:] = 0
    return mesh


def level_problem(coarse, level):
    """(PressProblem-like object, mesh) for a level; local levels are AreaProblems."""
    kh, km = float(coarse.node_kh[0]), float(np.mean(coarse.edge_km))
    direction = -coarse.vertex_normals()[0]
    if level == 'coarse':
        return PressProblem(coarse.copy(), 0, direction), None
    topo = Topology(coarse.node_rest, coarse.tri_nodes)
    if isinstance(level, int):
        ref = refine(coarse, topo, topo.ring_triangles(0, level))
        return AreaProblem(ref, 0, direction, kh, km), ref
    times = int(level[-1])
    mesh = global_mesh(coarse, times)

    class Whole(AreaProblem):
        def set_constants(self, kh_area, km_area):
            self.mesh.node_kh[:] = kh_area
            self.mesh.edge_km[:] = km_area
    problem = Whole.__new__(Whole)
    PressProblem.__init__(problem, mesh, 0, direction)
    problem.kh, problem.km = kh, km
    return problem, None


def static_errors(coarse, lut, level, fc, reference_u, ref_keys):
    """Force errors (calibrated, unchanged) and displacement errors at DEPTHS."""
    problem, _ref = level_problem(coarse, level)
    kh, km = float(coarse.node_kh[0]), float(np.mean(coarse.edge_km))
    L = coarse.element_size()
    out = []
    for x, target in zip(DEPTHS, fc):
        depth = x * L
        if level == 'coarse':
            f_cal = f_unch = problem.force(depth)
            scales = (1.0, 1.0)
        else:
            problem.set_constants(kh, km)
            f_unch = problem.force(depth)
            if isinstance(level, int):
                scales = lut(level, x)
            else:
                s = solve_monotone(lambda v: problem.force_with(depth, v * kh, v * km),
                                   target, 0.7)
                scales = (s, s)
            problem.set_constants(scales[0] * kh, scales[1] * km)
            f_cal = problem.force(depth)
        pos = problem.solve(depth)
        u = pos - problem.mesh.node_rest
        disp = np.nan
        if reference_u is not None:
            near = ref_keys
            disp = float(np.sqrt(np.mean(np.sum((u[near] - reference_u[x][near]) ** 2,
                                                axis=1))) / depth)
        out.append((f_cal / target - 1, f_unch / target - 1, disp, scales))
    return out


def step_time(coarse, lut, level, scales, repeats):
    """Median and p99 [us] of Simulator.step holding x/L = 0.5."""
    if level == 'coarse':
        sim = Simulator(coarse, rings=0)
    elif level == 'auto':
        bound = tuple(max(lut.bound(k)[i] for k in (1, 2, 3)) for i in (0, 1))
        sim = Simulator(coarse, rings='auto', scales=lut, scale_bound=bound)
        sim.precompute([0])
    elif isinstance(level, int):
        sim = Simulator(coarse, rings=level, scales=lut, scale_bound=lut.bound(level))
        sim.precompute([0])
    else:
        mesh = global_mesh(coarse, int(level[-1]))
        mesh.node_kh[:] *= scales[0]
        mesh.edge_km[:] *= scales[1]
        sim = Simulator(mesh, rings=0)
    L = coarse.element_size()
    normal = coarse.vertex_normals()[0]
    start = coarse.node_rest[0] + 1e-4 * normal
    target = coarse.node_rest[0] - 0.5 * L * normal
    for k in range(200):
        sim.step(start + (target - start) * min(1.0, k / 150))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        sim.step(target)
        samples.append(time.perf_counter_ns() - t0)
    s = np.array(samples) / 1e3
    return float(np.median(s)), float(np.percentile(s, 99)), sim.mesh.n_nodes, \
        sim.config.stepper.method


def run(quick):
    rows = []
    for name, coarse, lut, levels, finest in scenes(quick):
        L = coarse.element_size()
        fc = [PressProblem(coarse.copy(), 0, -coarse.vertex_normals()[0]).force(x * L)
              for x in DEPTHS]
        static_levels = [v for v in levels[:levels.index(finest) + 1] if v != 'auto']
        ref_problem, _ = level_problem(coarse, finest)
        reference_u = None
        near = np.flatnonzero(Topology(coarse.node_rest, coarse.tri_nodes).hops_from(0, 2)
                              <= 2)
        errs = {}
        for level in reversed(static_levels):
            e = static_errors(coarse, lut, level, fc, reference_u, near)
            errs[level] = e
            if level == finest:
                problem, _ = level_problem(coarse, finest)
                kh, km = float(coarse.node_kh[0]), float(np.mean(coarse.edge_km))
                reference_u = {}
                for x, (_a, _b, _c, scales) in zip(DEPTHS, e):
                    problem.set_constants(scales[0] * kh, scales[1] * km)
                    pos = problem.solve(x * L)
                    reference_u[x] = pos - problem.mesh.node_rest
                errs[level] = static_errors(coarse, lut, level, fc, reference_u, near)
        # `rings: auto` holds each depth with the count its chooser takes there (a point).
        errs['auto'] = [errs[RingChooser().choose(x)][i] for i, x in enumerate(DEPTHS)]
        for level in levels:
            if level not in errs:
                # Time the global level with the local 3-ring calibration of the middle depth.
                errs[level] = [(np.nan, np.nan, np.nan, errs[3][1][3])] * len(DEPTHS)
            scales = errs[level][1][3]
            med, p99, nodes, method = step_time(coarse, lut, level, scales,
                                                300 if quick else 2000)
            rows.append((name, level, nodes, method, med, p99, errs[level]))
            print(rows[-1][:6], flush=True)
        del ref_problem
    return rows


def report(rows, quick, out_dir):
    lines = ['# Error against run time', '',
             f'Command: `.venv/bin/python benchmarks/bench_accuracy.py{" --quick" if quick else ""}`',
             f'Machine: {machine()}. Tissue paper_default (Kh = Km = 60 N/m). Step: whole '
             '`Simulator.step` holding x/L = 0.5 (median, p99 us, one thread). Force error: '
             'static, against the coarse target Fc(x), with calibrated constants (the shipped '
             'table for local levels, a direct calibration for global ones) and with unchanged '
             'constants. Displacement error: RMS over the coarse vertices within 2 rings of '
             'the contact, over x, against the finest global level of the scene.', '',
             '| scene | level | nodes | integrator | step us (p99) | force err. calibrated '
             f'x/L = {", ".join(str(d) for d in DEPTHS)} | force err. unchanged | '
             'displacement err. |', '| --- ' * 8 + '|']
    for name, level, nodes, method, med, p99, errs in rows:
        label = {1: 'local 1 ring', 2: 'local 2 rings', 3: 'local 3 rings',
                 'auto': 'local auto (rings by depth)'}.get(level, level)
        cal = ', '.join('-' if not np.isfinite(e[0]) else f'{e[0] * 100:+.3f}%' for e in errs)
        unch = ', '.join('-' if not np.isfinite(e[1]) else f'{e[1] * 100:+.2f}%' for e in errs)
        disp = ', '.join('-' if not np.isfinite(e[2]) else 'ref' if e[2] < 1e-12
                         else f'{e[2]:.2e}' for e in errs)
        lines.append(f'| {name} | {label} | {nodes} | {method} | {med:.1f} ({p99:.1f}) | '
                     f'{cal} | {unch} | {disp} |')
    lines += ['', '![error against run time](error_vs_runtime.png)', '',
              '"ref": the level is the reference. "-": not computed. The 10k-node scene has '
              'no "global twice" level (about 164k nodes), and its global once level (41k '
              'nodes) is only timed: its static solves take too long for this benchmark; the '
              'displacement reference there is local 3 rings. Its local levels use the flat '
              'patch\'s table (same L). "local auto": `rings: auto` (core/sim/ring_choice.py), '
              'each depth with the count chosen there (x/L = 0.25: 1 ring, 0.5: 2, 1.0: 3), '
              'its step timed at x/L = 0.5.']
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for scene in dict.fromkeys(r[0] for r in rows):
        sub = [r for r in rows if r[0] == scene]
        t = [r[4] for r in sub]
        e = [max(1e-7, np.nanmean([x[2] for x in r[6]])) if np.isfinite(
            np.nanmean([x[2] for x in r[6]])) and np.nanmean([x[2] for x in r[6]]) > 0
            else np.nan for r in sub]
        ax.loglog(t, e, 'o-', label=scene)
        for r, ti, ei in zip(sub, t, e):
            if np.isfinite(ei):
                ax.annotate(str(r[1]), (ti, ei), fontsize=7)
    ax.set(xlabel='time per haptic step [us]', ylabel='displacement error near contact / x',
           title='error against run time (reference: finest global level)')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, 'error_vs_runtime.png'), dpi=110)
    plt.close(fig)
    return '\n'.join(lines) + '\n'


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true')
    parser.add_argument('--out', default='docs/benchmarks/error_vs_runtime.md')
    args = parser.parse_args()
    rows = run(args.quick)
    # The sliding section (benchmarks/bench_sliding.py) is another script's: kept as it is.
    kept = kept_section(args.out, SLIDING_HEADING)
    emit(report(rows, args.quick, os.path.dirname(args.out) or '.') + kept, args.out)


if __name__ == '__main__':
    main()
