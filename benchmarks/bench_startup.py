"""Start-up time of the simulation node: a haptics-only scene against the full scene, and a
restarted simulation's first answer to a driver that is already pressing.

Run:  .venv/bin/python benchmarks/bench_startup.py [--repeats 5] [--out docs/benchmarks/startup.md]

1. Wall time from starting the process to its 'ready' log line (kernels compiled or loaded
   from numba's cache, configurations built), median of the repeats.
2. A device driver presses 5 mm into the flat patch and holds; a simulation process is
   started (and later ended) `--repeats` times, for each transport in turn (nodes/
   transport.py: udp, the package's; fastdds, Fast DDS's default with shared memory): the
   time from the process start to the first non-zero force at the hand (the driver's force
   log), split into start to 'ready' (the node's log line stamps) and 'ready' to the force.
"""
import argparse
import os
import pathlib
import random
import re
import subprocess
import sys
import tempfile
import time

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


def _ready_stamp(proc):
    """The wall time [s] stamped on the simulation's 'ready' line (rclpy's log stamp)."""
    for line in proc.stderr:
        if 'ready:' in line:
            return float(re.search(r'\[(\d+\.\d+)\]', line).group(1))
    raise RuntimeError(f'the simulation ended before ready (exit {proc.wait(30)})')


def _first_force(log, since_ns, timeout_s=60.0):
    """Wall time [ns] of the first force-log record after `since_ns` with a force."""
    from hapticsub_ros.tools.relay import read_log
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        rec = read_log(log)
        hit = rec[(rec['t'] > since_ns) & (np.abs(rec['v'][:, 5]) > 0.0)]
        if len(hit):
            return int(hit['t'][0])
        time.sleep(0.002)
    raise RuntimeError('no force came back within 60 s')


def restarts(choice, repeats, code=None):
    """[(start to ready, ready to first force)] [s] of `repeats` restarted simulations,
    answering one pressing driver, all with the transport `choice`; with `code` (a source
    tree, a worktree of an earlier commit), both nodes run that tree's package."""
    from hapticsub_ros.nodes import transport
    from hapticsub_ros.tools.relay import node
    env = dict(transport.undo(os.environ), HAPTICSUB_DDS_TRANSPORT=choice)
    if code:
        env['PYTHONPATH'] = code
    folder = tempfile.mkdtemp(prefix='restarts-')
    log = pathlib.Path(folder) / 'force.bin'
    driver = subprocess.Popen(node('device_driver', force_log=str(log), trajectory='press',
                                   depth=0.005, ramp_s=0.2, hold_s=100000.0,
                                   wait_subscribers=0, wait_timeout_s=0.0, passivity=False),
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out = []
    try:
        time.sleep(3.0)      # the driver presses before the first simulation starts
        for _ in range(repeats):
            started = time.time_ns()
            sim = subprocess.Popen(node('simulation', scene='flat_patch'), env=env,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                   text=True)
            ready = _ready_stamp(sim)
            force = _first_force(log, started)
            out.append((ready - started * 1e-9, force * 1e-9 - ready))
            sim.kill()            # a crash: the kill the labs meet
            sim.wait(30)
            time.sleep(1.0)       # the force ramps out; the driver sees the peer gone
    finally:
        driver.send_signal(2)
        driver.wait(30)
    return out


def restart_table(repeats, against=None):
    lines = ['', '## A restarted simulation answers a pressing driver', '',
             'A device driver presses 5 mm into the flat patch and holds; a simulation is '
             'started, answers, and is killed (SIGKILL), '
             f'{repeats} times for each transport, interleaved by round. Seconds from the '
             "process start to the first force at the hand (the driver's force log), split at "
             "the node's `ready` line; median (min, max).", '',
             '| transport | start to ready | ready to first force | start to first force |',
             '| --- | --- | --- | --- |']
    results = {'udp': [], 'fastdds': []}
    if against:
        results[f'{against} (its code)'] = []
        restarts('fastdds', 1, against)     # its numba cache and spread file filled first
    rounds = max(1, repeats // 3)
    for r in range(rounds):
        for choice in results:
            code = against if choice not in ('udp', 'fastdds') else None
            results[choice] += restarts('fastdds' if code else choice,
                                        repeats // rounds if r < rounds - 1 else
                                        repeats - (rounds - 1) * (repeats // rounds), code)
    for choice, rows in results.items():
        a = np.array(rows)
        cells = [f'{np.median(c):.2f} ({c.min():.2f}, {c.max():.2f})'
                 for c in (a[:, 0], a[:, 1], a.sum(axis=1))]
        lines.append(f'| {choice} | ' + ' | '.join(cells) + ' |')
        print(lines[-1], flush=True)
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--out', default='docs/benchmarks/startup.md')
    parser.add_argument('--restarts', type=int, default=6,
                        help='restarted simulations per transport (0: none)')
    parser.add_argument('--only-restarts', action='store_true')
    parser.add_argument('--against', default='',
                        help="a source tree (a worktree of an earlier commit) whose nodes' "
                        'restarts are timed in the same run, interleaved')
    args = parser.parse_args()
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 101)))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    startup('flat_patch')  # fill numba's cache once, as any installed system has it
    if args.only_restarts:
        print('\n'.join(restart_table(args.restarts, args.against)))
        return
    lines = ['# Start-up time of the simulation node', '',
             f'Command: `.venv/bin/python benchmarks/bench_startup.py --repeats {args.repeats}`',
             f'Machine: {machine()}. Process start to the `ready` log line, numba cache warm; '
             f'median (min, max) of {args.repeats} starts.', '',
             '| scene | what it runs | seconds |', '| --- | --- | --- |']
    for scene, what in SCENES.items():
        t = [startup(scene) for _ in range(args.repeats)]
        lines.append(f'| {scene} | {what} | {np.median(t):.2f} ({min(t):.2f}, {max(t):.2f}) |')
        print(lines[-1], flush=True)
    if args.restarts:
        lines += restart_table(args.restarts, args.against)
    emit('\n'.join(lines) + '\n', args.out)


if __name__ == '__main__':
    main()
