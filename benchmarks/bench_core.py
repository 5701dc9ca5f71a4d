"""Core timings: haptic step per integrator and mesh size, numpy baseline, subdivision events,
the whole-mesh step and what limits it.

Run:  .venv/bin/python benchmarks/bench_core.py [--quick] [--out docs/benchmarks/core.md]
Prints core.md's tables and writes them to --out, and scaling.md beside it. Timings are
medians over repeated steps: of a press held at 2% of the radius on an icosphere (Kh = Km =
60 N/m, total mass 0.1 kg, D = 0.5 N s/m in total, the constants of the plain versions in
numpy_baseline.py), single thread; of the default scene's step, hot, paced and in the
simulation node over DDS; of the whole-mesh step on 2 and 1 threads, poked.
"""
import argparse
import os
import sys
import time

import numba as nb
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import emit, machine  # noqa: E402
from numpy_baseline import implicit_step as np_implicit, symplectic_step as np_symplectic  # noqa

from hapticsub_ros.core.step.integrators import FULL_MIN_NODES, Stepper, choose_method, stable_substeps  # noqa: E402,E501
from hapticsub_ros.core.surface.mesh import flat_patch, icosphere, make_mesh  # noqa: E402
from hapticsub_ros.core.sim.simulator import Simulator  # noqa: E402
from hapticsub_ros.core.surface.subdivision import Topology, refine  # noqa: E402


def timed(fn, repeats):
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    s = np.array(samples) / 1e3
    return float(np.median(s)), float(np.percentile(s, 99))


def sphere(sub):
    v, f = icosphere(sub, 0.1)
    n = len(v)
    return make_mesh(v, f, kh=60.0, km=60.0, mass=0.1 / n, damping=0.5 / n, source='icosphere')


def bench_integrators(quick):
    rows = []
    for sub in ((3, 4, 5) if quick else (3, 4, 5, 6)):
        base = sphere(sub)
        n = base.n_nodes
        target = base.node_rest[0] * 0.98
        reps = max(20, int(20000 / n)) if not quick else max(10, int(4000 / n))
        auto, n_sub = choose_method(base, 1e-3)
        n_sub = stable_substeps(base, 1e-3)
        results = {}
        tol = 1e-7 * base.element_size()
        for method, sleep in (('symplectic', None), ('implicit', None), ('auto', None),
                              ('symplectic', tol), ('implicit', tol)):
            key = method + ('_sleep' if sleep else '')
            m = base.copy()
            st = Stepper(m, 1e-3, method=method, active_tol=sleep)
            start = m.node_rest[0].copy()
            for k in range(300):  # a 0.3 s press ramp, then hold
                st.step(0, start + (target - start) * min(1.0, k / 150))
            results[key] = timed(lambda: st.step(0, target), reps)
            results[key + '_sub'] = st.substeps
            results[key + '_cg'] = st.last_cg_iterations
            results[key + '_force'] = st.reaction(0)
            results[key + '_active'] = st.n_active
        m = base.copy()
        for _ in range(5):
            np_symplectic(m, 1e-3, n_sub, 0, target)
        np_sym = timed(lambda: np_symplectic(m, 1e-3, n_sub, 0, target), max(5, reps // 4))
        m = base.copy()
        dv = np.zeros_like(m.node_pos)
        for _ in range(5):
            np_implicit(m, 1e-3, 0, target, dv)
        np_imp = timed(lambda: np_implicit(m, 1e-3, 0, target, dv), max(5, reps // 4))
        rows.append((n, base.n_edges, results, np_sym, np_imp, auto, n_sub))
    return rows


def bench_haptic_step(quick):
    v, f = flat_patch(6, 0.03)
    coarse = make_mesh(v, f, kh=60.0, km=60.0, mass=1e-3, damping=0.2, source='flat_patch')
    out = {}
    for rings in (0, 1, 2, 3):
        sim = Simulator(coarse, rings=rings)
        sim.precompute([0])
        tip = np.array([0.0, 0.0, -0.015])
        for _ in range(200):
            sim.step(tip)
        out[rings] = timed(lambda: sim.step(tip), 2000 if quick else 20000), sim.mesh.n_nodes
    return out


class _KernelClock:
    """Times the integrator kernel (`Stepper._kernel`: `implicit.implicit_step` or
    `symplectic.symplectic_steps`) of every configuration a Simulator has built, so that a
    paced step splits into the compiled kernel and the Python around it: `taken()` returns
    and clears the microseconds since last asked."""

    def __init__(self, sim):
        self.steppers = [cfg.stepper for cfg in sim.configs.values()]
        self.saved = [st._kernel for st in self.steppers]
        self.spent = 0

    def _timed(self, fn):
        def call(*args):
            t0 = time.perf_counter_ns()
            out = fn(*args)
            self.spent += time.perf_counter_ns() - t0
            return out
        return call

    def __enter__(self):
        for st, fn in zip(self.steppers, self.saved):
            st._kernel = self._timed(fn)
        return self

    def __exit__(self, *_exc):
        for st, fn in zip(self.steppers, self.saved):
            st._kernel = fn

    def taken(self):
        spent, self.spent = self.spent, 0
        return spent / 1e3


def _paced_loop(sim, tips, pace, writer):
    """Step `sim` along `tips`: back to back (pace None), sleeping ('sleep') or spinning
    ('spin') to the next 1 ms deadline; returns (step us, kernel us) per step."""
    from hapticsub_ros.recording.session import record_step
    n = len(tips)
    samples, kernel = np.empty(n), np.empty(n)
    deadline = time.perf_counter()
    with _KernelClock(sim) as clock:
        for k in range(n):
            if pace:
                deadline += 1e-3
                pause = deadline - time.perf_counter()
                if pace == 'sleep' and pause > 0:
                    time.sleep(pause)
                while pace == 'spin' and time.perf_counter() < deadline:
                    pass
            clock.taken()
            t0 = time.perf_counter_ns()
            force = sim.step(tips[k])
            if writer is not None:
                record_step(writer, sim, time.monotonic_ns(), k, tips[k], force, 0.0,
                            live=False)
            samples[k] = (time.perf_counter_ns() - t0) / 1e3
            kernel[k] = clock.taken()
    return samples, kernel


def bench_paced(quick):
    """The default scene's step (+ recording it) run hot, and paced at 1 kHz as in the node.

    Paced: the loop sleeps to the next 1 ms deadline between steps, as the simulation node
    does between poses; the interpreter's and the mesh's data then go cold between steps
    (a row spins to the deadline instead, keeping the core busy). Recording: what the
    simulation node does with record_bag (SessionWriter, live=False), written in the
    caller's thread or from the writer thread. Each row also gives the median time of the
    integrator kernel inside the step."""
    import tempfile
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    from hapticsub_ros.core.sim.simulator import build_simulator
    from hapticsub_ros.recording.session import SessionWriter
    scene = load_scene('flat_patch')
    tissue = load_tissue(scene.tissue)
    n = 1500 if quick else 6000
    tips = np.zeros((n, 3))
    tips[:, 2] = 0.001 - 0.016 * np.minimum(np.arange(n) / (n / 2), 1.0)  # press and hold
    rows = []
    for label, pace, record in (('hot', None, None), ('paced 1 kHz', 'sleep', None),
                                ('paced 1 kHz, spinning to the deadline', 'spin', None),
                                ('paced 1 kHz, recording in the caller', 'sleep', 'caller'),
                                ('paced 1 kHz, recording from a thread', 'sleep', 'thread')):
        sim = build_simulator(scene, tissue)
        sim.precompute()
        sim.energy()
        prev = sys.getswitchinterval()
        with tempfile.TemporaryDirectory() as tmp:
            writer = None
            if record:
                writer = SessionWriter(os.path.join(tmp, 'b'), scene, tissue,
                                       background=record == 'thread')
                if record == 'thread':
                    sys.setswitchinterval(2e-4)  # as the simulation node sets it
            samples, kernel = _paced_loop(sim, tips, pace, writer)
            if writer is not None:
                writer.close()
        sys.setswitchinterval(prev)
        rows.append((label, *np.percentile(samples, [50, 99, 99.9]), samples.max(),
                     float(np.median(kernel))))
    return rows


def bench_node_paced():
    """The simulation node's own step over DDS, as `hapticsub demo` runs it without its
    recorder: simulation and device_driver as processes, the driver's scripted press of the
    default scene at 1 kHz; the step is the node's pose callback (parse the pose, step,
    publish the wrench and the contact model), from the node's stats file. Returns
    (median, p99, p99.9, max) us over the steps after the first 100."""
    import json
    import tempfile
    from hapticsub_ros.tools.bringup import Bringup
    from hapticsub_ros.tools.demo import environment
    environment()
    with tempfile.TemporaryDirectory() as tmp:
        stats = {name: os.path.join(tmp, f'{name}.json') for name in ('sim', 'driver')}
        bringup = Bringup()
        try:
            sim = bringup.start('simulation', {'scene': 'flat_patch', 'stats_file':
                                               stats['sim']}, watch={'ready': 'ready:'})
            if not sim.wait_for('ready', 120.0):
                raise RuntimeError('the simulation node did not become ready')
            driver = bringup.start('device_driver', {'scene': 'flat_patch',
                                                     'wait_subscribers': 1,
                                                     'stats_file': stats['driver']})
            bringup.wait(until=driver, timeout_s=120.0)
        finally:
            bringup.stop_all()
        with open(stats['sim']) as fh:
            steps = np.array(json.load(fh)['step_us'][100:])
    return (*np.percentile(steps, [50, 99, 99.9]), steps.max())


def bench_events(quick):
    v, f = flat_patch(6, 0.03)
    coarse = make_mesh(v, f, kh=60.0, km=60.0, mass=1e-3, damping=0.2, source='flat_patch')
    topo = Topology(coarse.node_rest, coarse.tri_nodes)
    rows = {}
    for rings in (1, 2, 3):
        build = timed(lambda: refine(coarse, topo, topo.ring_triangles(0, rings)),
                      20 if quick else 100)
        sim = Simulator(coarse, rings=rings)
        sim.precompute([-1, 0])
        down, up = np.array([0.0, 0.0, -0.01]), np.array([0.0, 0.0, 0.01])
        sub, coarsen = [], []
        for _ in range(50 if quick else 300):
            t0 = time.perf_counter_ns()
            sim.step(down)
            sub.append(time.perf_counter_ns() - t0)
            t0 = time.perf_counter_ns()
            sim.step(up)
            coarsen.append(time.perf_counter_ns() - t0)
        rows[rings] = (build, float(np.median(sub)) / 1e3, float(np.percentile(sub, 99)) / 1e3,
                       float(np.median(coarsen)) / 1e3, float(np.percentile(coarsen, 99)) / 1e3)
    return rows


def _poke_goal(mesh):
    """A poke of node 0 at 5 Hz between rest and 2% of the radius: the state moves every
    step, so the solves have work to do (a held press converges in no iteration at all)."""
    start = mesh.node_rest[0].copy()
    target = start * 0.98

    def goal(k):
        return start + (target - start) * 0.5 * (1.0 - np.cos(2 * np.pi * 5e-3 * k))
    return goal


def _serial_steppers(base):
    """The whole-mesh step's contenders on copies of one mesh, each a (label, stepper):
    the whole-mesh path on 2 threads and on 1, the active-set kernel, the plain serial CG,
    and last a tight solve (the kernel, CG to 1e-13)."""
    from serial_cg import SerialCG
    full2 = Stepper(base.copy(), 1e-3, method='implicit',
                    threads=min(2, nb.config.NUMBA_NUM_THREADS))
    full1 = Stepper(base.copy(), 1e-3, method='implicit', threads=1)
    for st in (full2, full1):
        st.full_min_nodes = 0
    kernel = Stepper(base.copy(), 1e-3, method='implicit')
    tight = Stepper(base.copy(), 1e-3, method='implicit', cg_tol=1e-13, cg_force_tol=1e-13,
                    cg_max_iter=5000)
    return [('full2', full2), ('full1', full1), ('kernel', kernel),
            ('plain', SerialCG(base.copy(), 1e-3)), ('tight', tight)]


BLOCK = 100   # steps a contender of bench_serial_cg takes in a row


def bench_serial_cg(quick):
    """The full-mesh implicit step (nothing asleep) on its whole-mesh path with 2
    and 1 numba threads, the active-set kernel, and a plain serial numba CG of the same step
    (serial_cg.py), against a tight solve of the same steps, all on the same poke.

    Each contender steps its own copy along the same goals, in blocks of BLOCK steps taken in
    turn, so that host noise falls on all alike (a thread count changed before every step,
    as interleaving single steps would, costs the 2-thread path its worker's wake-up).

    Returns rows (nodes, edges, {label: (median us, mean CG its)}, {label: largest reaction
    difference to the tight solve, relative to the peak}, gather floor us, threads)."""
    rows = []
    for sub in ((3, 4, 5) if quick else (3, 4, 5, 6)):
        base = sphere(sub)
        goal = _poke_goal(base)
        steppers = _serial_steppers(base)
        # Timed steps: 2e6 / nodes (at least two blocks), a quarter of that with --quick.
        blocks = max(2, int((5e5 if quick else 2e6) / base.n_nodes) // BLOCK)
        times = {label: [] for label, _ in steppers}
        its = {label: [] for label, _ in steppers}
        forces = {label: [] for label, _ in steppers}
        for block in range(1 + blocks):            # the first block untimed
            for label, st in steppers:
                for k in range(BLOCK * block, BLOCK * block + BLOCK):
                    t0 = time.perf_counter_ns()
                    forces[label].append(st.step(0, goal(k)))
                    times[label].append((time.perf_counter_ns() - t0) / 1e3)
                    its[label].append(st.last_cg_iterations)
        ref = np.array(forces['tight'][BLOCK:])
        peak = float(np.linalg.norm(ref, axis=1).max())
        stats = {label: (float(np.median(times[label][BLOCK:])),
                         float(np.mean(its[label][BLOCK:]))) for label in times}
        diff = {label: float(np.linalg.norm(np.array(f[BLOCK:]) - ref, axis=1).max()) / peak
                for label, f in forces.items()}
        rows.append((base.n_nodes, base.n_edges, stats, diff, gather_floor_us(base),
                     steppers[0][1].threads))
    return rows


def bandwidth_gbs():
    """Measured copy bandwidth [GB/s] (bytes read + written) of 256 MB arrays."""
    src = np.ones(32_000_000)
    dst = np.empty_like(src)
    np.copyto(dst, src)
    best = min(timed(lambda: np.copyto(dst, src), 5))
    return 2 * src.nbytes / (best * 1e-6) / 1e9


def bytes_per_step(method, n, e, substeps, cg_its):
    """Compulsory memory traffic of one step [bytes] (each array touched once a pass).

    Symplectic sub-step: nodes read pos, vel, rest, mass, kh, damping, write pos, vel (72 +
    48 B); edges read ends, rest length, Km (24 B). Implicit: assembly touches 11 node
    vectors of 24 B and 64 B an edge (ends, rest, Km, a, g, d); each CG iteration 48 B an
    edge and 7 node vectors; two more node passes (rhs, update).
    """
    if method == 'symplectic':
        return substeps * (n * 120 + e * 24)
    return n * 11 * 24 + e * 64 + cg_its * (e * 48 + n * 7 * 24) + n * 2 * 5 * 24


def serial_section(rows):
    """scaling.md's section of `bench_serial_cg`'s rows."""
    from bounds import bounds, rates
    threads = rows[0][5] if rows else 2
    peak, roots = rates()
    out = ['', '## Full-mesh implicit step: threads, paths, and a plain serial numba CG', '',
           'Every node stepped, an icosphere poked at 5 Hz between rest and 2% of the radius '
           '(timed while it moves), each contender on its own copy along the same goals, in '
           f'blocks of {BLOCK} steps taken in turn (the first untimed). "Whole-mesh" = '
           '`core/step/fullstep.py`: the nodes renumbered into one slab a thread, edges scattered '
           'within a part, which `Stepper(threads=k)` opts into from '
           f'{FULL_MIN_NODES} nodes on (off by default); "kernel" = the active-set kernel '
           '`integrators.implicit_step`, the default, one thread; "plain" = '
           '`benchmarks/serial_cg.py`: CG from zero each step, no preconditioner, the edge '
           'geometry recomputed in every product, one thread. "Best vs plain" = plain / the '
           'fastest of our three rows, whatever its threads. Error: the largest reaction '
           'difference over the timed steps to a tight solve of the same steps (CG to '
           '1e-13), relative to the peak. "Gather floor": one thread reading both ends of '
           'every edge. Bounds (`benchmarks/bounds.py`) of the whole-mesh step on '
           f'{threads} threads, at its CG iterations: "bandwidth" = the bytes it moves '
           '(each array once a pass) at the copy bandwidth one core measures for its '
           'working set, "arithmetic" = its flops at the peak of a vectorised multiply-add '
           f'loop ({peak:.0f} GFLOP/s a core) and its square roots and divisions at a '
           f'vectorised loop\'s rate ({1e9 / roots:.2f} ns each). Target: 10242 '
           'nodes <= 300 us, 40962 <= 1.5 ms, 2562 <= 80 us, both cores allowed, error '
           '<= 1e-6.', '',
           f'| nodes | edges | whole-mesh, {threads} threads us (CG its) | whole-mesh, 1 '
           'thread us | kernel, 1 thread us | plain us (CG its) | best vs plain | error, '
           f'{threads} threads | error, kernel | error, plain | gather floor us | MB a step '
           '| bandwidth bound us (x) | arithmetic bound us (x) |',
           '| --- ' * 14 + '|']
    for n, e, st, err, floor, _threads in rows:
        best = min(st['full2'][0], st['full1'][0], st['kernel'][0])
        mb, bw_us, ar_us = bounds(n, e, st['full2'][1], threads, peak, roots)
        out.append(f"| {n} | {e} | {st['full2'][0]:.0f} ({st['full2'][1]:.1f}) | "
                   f"{st['full1'][0]:.0f} | {st['kernel'][0]:.0f} | {st['plain'][0]:.0f} "
                   f"({st['plain'][1]:.1f}) | {st['plain'][0] / best:.1f}x | "
                   f"{err['full2']:.1e} | {err['kernel']:.1e} | {err['plain']:.1e} | "
                   f"{floor:.0f} | {mb:.1f} | {bw_us:.0f} ({st['full2'][0] / bw_us:.1f}x) | "
                   f"{ar_us:.0f} ({st['full2'][0] / ar_us:.1f}x) |")
    out += EDGE_LOOPS
    out += ['', 'Notes from the work on it (one-off measurements, not made by this script, '
            'at 10242 nodes on one thread unless said): node-major products as CSR, padded '
            'ELL and 3x3 blocks outside a parallel loop (scalar loads) took 127-184 us '
            'against 87-100 us for the edge scatter; the product written as 4-lane vector '
            'code in LLVM IR (p padded to 4 a node, one vector load an end) took the same '
            'time as the scalar loop, and 1.45x less only without the p . K p sum, whose '
            'chain of two fused adds an edge then sets the pace (not adopted: hand-written '
            'IR for a step still 2x off the target); loops over slices of flat vectors '
            'vectorise where numba\'s wrap-around of a signed start stops it (2.2x on a '
            'node pass); float32 edge terms gained nothing at 10242 or 40962 nodes; a linear '
            'extrapolation of the warm start cut the CG iterations from 3.8 to 3.3 but would '
            'break the agreement with the kernel to round-off; the assembly spends its time '
            'in scalar loads and stores (about 60 an edge) and the arithmetic around them, '
            'not in the square root (an ablation: the terms alone 111 us, with the force '
            '180, with K v 237, with the residual 373, with diag(A) 429). Each parallel '
            'region costs 2-6 us (numba, OpenMP); a step opens 2 + 2 x its CG iterations '
            'of them. Timings on this host vary '
            'by up to 2x from hour to hour; only rows of one run compare.']
    return out


@nb.njit(cache=True)
def _gather(ends, p):
    """sum over edges of p at both ends: one thread reading what an edge pass must read."""
    total = 0.0
    for k in range(ends.shape[0]):
        i, j = ends[k, 0], ends[k, 1]
        total += p[i, 0] + p[i, 1] + p[i, 2] + p[j, 0] + p[j, 1] + p[j, 2]
    return total


def gather_floor_us(mesh):
    """Median time [us] of `_gather` over every edge of `mesh` (the edge passes' floor)."""
    p = np.random.default_rng(0).random((mesh.n_nodes, 3))
    ends = np.ascontiguousarray(mesh.edge_nodes)
    _gather(ends, p)
    return float(np.median(timed(lambda: _gather(ends, p), 200)))


EDGE_LOOPS = ['', '### What limits the edge passes', '',
              'Measured once with a script racing the edge product against other layouts of '
              'the same loop (one thread, 10242 nodes; not kept): the scalar edge loop issues '
              '46 instructions an edge in 3.2-3.8 ns, at the machine\'s instruction rate, and '
              'no edge order (sorted, random, interleaved) changes that, so neither locality '
              'nor a chain through memory sets the pace; dropping the p . K p sum saves 7-9%; '
              'a node-major layout in a parallel loop, where LLVM emits real vector gathers, '
              'takes about 2x longer (5.8-7.9 ns an edge); within-edge SIMD (hand-written '
              'LLVM IR) gains 1.45x at most, and only without the p . K p sum.']


def report(quick):
    lines = ['# Core benchmarks', '',
             f'Command: `.venv/bin/python benchmarks/bench_core.py{" --quick" if quick else ""}`',
             f'Machine: {machine()}. Single thread; median (p99) microseconds.', '']
    lines += ['## Haptic step on the default scene (flat patch, 6 rings, 127 nodes; press at '
              'x/L = 0.5, 1 ms step, whole `Simulator.step`)', '',
              '| rings | fine nodes | median us | p99 us |', '| --- | --- | --- | --- |']
    for rings, ((med, p99), n) in bench_haptic_step(quick).items():
        lines.append(f'| {rings} | {n} | {med:.1f} | {p99:.1f} |')
    lines += ['', '## The same step paced at 1 kHz, and with recording (default scene, 2 rings)',
              '', 'Step plus (where said) `record_step` into a session bag, microseconds. '
              'Paced = sleeping to the next 1 ms deadline between steps, as the node does '
              'between poses. A bag segment closes every second (metadata YAML, file moves: '
              'the "max" of the caller row); from the writer thread it no longer lands in a '
              'step, what is left is the thread holding the GIL (switch interval 0.2 ms). '
              'The machine is shared: p99.9 and max vary by 2-4x between runs. "Kernel": '
              'the median time of the integrator kernel inside the step (the rest is the '
              'Python around it and the other compiled calls). The last row is the node '
              'itself (`bench_node_paced`): on this 2-core machine it shares the cores with '
              'the driver process and DDS, so its step also holds their preemptions. Issue '
              '16\'s target: paced <= 2x hot.', '',
              '| loop | median | p99 | p99.9 | max | kernel median |',
              '| --- | --- | --- | --- | --- | --- |']
    for label, med, p99, p999, worst, kernel in bench_paced(quick):
        lines.append(f'| {label} | {med:.0f} | {p99:.0f} | {p999:.0f} | {worst:.0f} | '
                     f'{kernel:.1f} |')
    med, p99, p999, worst = bench_node_paced()
    lines.append(f'| in the simulation node over DDS (device_driver\'s press as its peer '
                 f'process; the pose callback, parse to publish) | {med:.0f} | {p99:.0f} | '
                 f'{p999:.0f} | {worst:.0f} | |')
    lines += ['', '## Integrators against plain numpy (icosphere press, one 1 ms step)', '',
              'Every node stepped (the reference), then with sleeping (`active_tol` = 1e-7 L: '
              'nodes at rest with their rings left out); force difference relative to the '
              'reference after the same press.', '',
              '| nodes | edges | numpy sympl. us | symplectic us (sub-steps) | numpy impl. us | '
              'implicit us (CG its) | auto picks | auto us | sympl. sleeping us (awake) | '
              'impl. sleeping us (awake) | force diff. sleeping |',
              '| --- ' * 11 + '|']
    rows = bench_integrators(quick)
    bw = bandwidth_gbs()
    scaling = ['# Scaling: time per step against node count', '',
               f'Command: `.venv/bin/python benchmarks/bench_core.py{" --quick" if quick else ""}`'
               f' (writes this and core.md). Machine: {machine()}; measured copy bandwidth '
               f'{bw:.1f} GB/s (read + write, 256 MB arrays). Every node stepped (no '
               'sleeping); the plain numpy version of the same step ran in the same process '
               'as the ratio baseline. "Bound" = compulsory bytes a step moves / bandwidth: '
               'the fastest a memory-bound step could be; "x bound" = measured / bound.', '',
               '| nodes | edges | integrator | us a step | numpy us | speed-up | MB a step | '
               'bound us | x bound |', '| --- ' * 9 + '|']
    for n, e, r, nps, npi, auto, n_sub in rows:
        for method, base in (('symplectic', nps), ('implicit', npi)):
            mb = bytes_per_step(method, n, e, r[method + '_sub'], r[method + '_cg']) / 1e6
            bound = mb * 1e6 / (bw * 1e9) * 1e6
            scaling.append(f"| {n} | {e} | {method} ({r[method + '_sub']} sub-steps, "
                           f"{r[method + '_cg']} CG its) | {r[method][0]:.0f} | {base[0]:.0f} | "
                           f"{base[0] / r[method][0]:.1f}x | {mb:.2f} | {bound:.0f} | "
                           f"{r[method][0] / bound:.1f}x |")
    scaling += ['', 'The steps run far above the bandwidth bound: the working set (24-240 B a '
                'node) sits in L2 (2 MB a core here) up to a few thousand nodes and in L3 '
                'beyond, and the cost is per-edge arithmetic and '
                'scattered loads, as for the plain versions (numpy_baseline.py). What '
                'beats that here is doing less: sleeping nodes at rest (core.md).']
    scaling += serial_section(bench_serial_cg(quick))
    for n, e, r, nps, npi, auto, n_sub in rows:
        diff = np.linalg.norm(r['implicit_sleep_force'] - r['implicit_force']) / \
            np.linalg.norm(r['implicit_force'])
        lines.append(
            f"| {n} | {e} | {nps[0]:.0f} | {r['symplectic'][0]:.0f} ({r['symplectic_sub']}, "
            f"{nps[0] / r['symplectic'][0]:.1f}x) | {npi[0]:.0f} | "
            f"{r['implicit'][0]:.0f} ({r['implicit_cg']}, {npi[0] / r['implicit'][0]:.1f}x) | "
            f"{auto} | {r['auto'][0]:.0f} | "
            f"{r['symplectic_sleep'][0]:.0f} ({r['symplectic_sleep_active']}) | "
            f"{r['implicit_sleep'][0]:.0f} ({r['implicit_sleep_active']}) | {diff:.1e} |")
    lines += ['', '## Subdivision events (flat patch; build = constructing a configuration, '
              'event = the haptic step that switches to a cached one)', '',
              '| rings | build median us | subdivide step median (p99) us | '
              'coarsen step median (p99) us |', '| --- | --- | --- | --- |']
    for rings, (build, sm, sp, cm, cp) in bench_events(quick).items():
        lines.append(f'| {rings} | {build[0]:.0f} | {sm:.0f} ({sp:.0f}) | {cm:.0f} ({cp:.0f}) |')
    return '\n'.join(lines) + '\n', '\n'.join(scaling) + '\n'


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='fewer sizes and repetitions')
    parser.add_argument('--out', default=None, help='markdown file to write')
    args = parser.parse_args()
    text, scaling = report(args.quick)
    emit(text, args.out)
    emit(scaling, os.path.join(os.path.dirname(args.out) or '.', 'scaling.md')
         if args.out else None)


if __name__ == '__main__':
    main()
