"""Start-up time of the simulation node: a haptics-only scene against the full scene.

Run:  .venv/bin/python benchmarks/bench_startup.py [--repeats 5] [--out docs/benchmarks/startup.md]

Wall time from starting the process to its 'ready' log line (kernels compiled or loaded from
numba's cache, configurations built), median of the repeats, plus the time to the first
wrench once a pose arrives is not included (see latency.md).
"""
import argparse
import os
import random
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.common import emit, machine, start_simulation  # noqa: E402

SCENES = {'haptics_only': 'no subdivision (rings 0), no mesh output',
          'flat_patch': 'full: 2-ring subdivision, mesh output',
          'hemisphere': 'full: 2-ring subdivision on 341 nodes, mesh output'}


def startup(scene):
    proc, seconds = start_simulation(scene=scene)
    proc.send_signal(2)
    proc.wait(30)
    return seconds


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--out', default='docs/benchmarks/startup.md')
    args = parser.parse_args()
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 101)))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    startup('flat_patch')  # fill numba's cache once, as any installed system has it
    lines = ['# Start-up time of the simulation node', '',
             f'Command: `.venv/bin/python benchmarks/bench_startup.py --repeats {args.repeats}`',
             f'Machine: {machine()}. Process start to the `ready` log line, numba cache warm; '
             f'median (min, max) of {args.repeats} starts.', '',
             '| scene | what it runs | seconds |', '| --- | --- | --- |']
    for scene, what in SCENES.items():
        t = [startup(scene) for _ in range(args.repeats)]
        lines.append(f'| {scene} | {what} | {np.median(t):.2f} ({min(t):.2f}, {max(t):.2f}) |')
        print(lines[-1], flush=True)
    emit('\n'.join(lines) + '\n', args.out)


if __name__ == '__main__':
    main()
