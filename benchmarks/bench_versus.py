"""The default scene's haptic step of this build against another build, interleaved.

Run:  .venv/bin/python benchmarks/bench_versus.py --against DIR [--blocks 12] [--steps 2000]

DIR is a checkout of the other build (for instance `git worktree add /tmp/base a349559`).
Each build runs in a worker process of its own (PYTHONPATH set to its checkout) that builds
the default scene's simulator as `hapticsub demo` does (flat patch, its tissue, 2 rings, the
scene's contact), warms it up, and presses it to x/L = 0.5. The workers then step in blocks
taken in turn (this build, the other, this, ...), so that the host's noise falls on both
alike; each block reports its median step time. Printed: per build the median and the
spread of its block medians, and the ratio this / other.
"""
import argparse
import os
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

WORKER = r'''
import sys, time
import numpy as np
from hapticsub_ros.core.files.config import load_scene, load_tissue
from hapticsub_ros.core.sim.simulator import build_simulator
scene = load_scene('flat_patch')
sim = build_simulator(scene, load_tissue(scene.tissue))
sim.warm_up()
L = sim.element_size
rest = sim.coarse.node_rest[scene.contact_node]
for k in range(600):      # press to x/L = 0.5, then hold there for the timed blocks
    sim.step(rest + np.array([0.0, 0.0, 1e-4 - (0.5 * L + 1e-4) * min(1.0, k / 300)]))
tip = rest + np.array([0.0, 0.0, -0.5 * L])
steps = int(sys.argv[1])
times = np.empty(steps)
print('ready', flush=True)
for line in sys.stdin:
    for k in range(steps):
        t0 = time.perf_counter_ns()
        sim.step(tip)
        times[k] = time.perf_counter_ns() - t0
    print(f'{np.median(times) / 1e3:.3f}', flush=True)
'''


def worker(checkout, steps):
    env = dict(os.environ, PYTHONPATH=checkout)
    proc = subprocess.Popen([sys.executable, '-c', WORKER, str(steps)], cwd=checkout, env=env,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    if proc.stdout.readline().strip() != 'ready':
        raise RuntimeError(f'the worker of {checkout} did not start')
    return proc


def block(proc):
    proc.stdin.write('go\n')
    proc.stdin.flush()
    return float(proc.stdout.readline())


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--against', required=True, help='checkout of the other build')
    parser.add_argument('--blocks', type=int, default=12)
    parser.add_argument('--steps', type=int, default=2000)
    args = parser.parse_args()
    builds = {'this build': HERE, 'other build': os.path.abspath(args.against)}
    procs = {name: worker(path, args.steps) for name, path in builds.items()}
    medians = {name: [] for name in builds}
    try:
        for _ in range(args.blocks):
            for name, proc in procs.items():
                medians[name].append(block(proc))
    finally:
        for proc in procs.values():
            proc.stdin.close()
            proc.wait(30)
    print(f'Default scene (flat patch, 2 rings, its contact), pressed to x/L = 0.5; '
          f'{args.blocks} blocks of {args.steps} steps each, taken in turn.\n')
    print('| build | checkout | median of block medians us | block medians min-max us |')
    print('| --- | --- | --- | --- |')
    for name, path in builds.items():
        m = np.array(medians[name])
        print(f'| {name} | {path} | {np.median(m):.1f} | {m.min():.1f}-{m.max():.1f} |')
    ratio = np.median(medians['this build']) / np.median(medians['other build'])
    paired = np.median(np.array(medians['this build']) / np.array(medians['other build']))
    print(f'\nthis / other: {ratio:.3f} (median of the paired block ratios {paired:.3f})')


if __name__ == '__main__':
    main()
