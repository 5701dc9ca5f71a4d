"""Stalls of the device driver's ROS loop with the cores busy, and where their time went.

Run:  .venv/bin/python benchmarks/bench_stalls.py [--seconds 30] [--load 2] [--rounds 2]
          [--out docs/benchmarks/latency.md]

A simulation (flat patch) and a device driver press and hold for `--seconds`, while `--load`
busy processes (`while True: pass`, as the CI check has them) take the cores; for each
transport in turn (nodes/transport.py), `--rounds` times interleaved. From the driver's
stats file: the ticks of its 1 kHz ROS loop that came over 20 ms and over 100 ms after the
one before, the longest such gap, and where the stalls' time went by the kernel's schedstat
of the loop's thread (running: its own work; runqueue: runnable, the CPUs taken; blocked:
neither, a lock such as the GIL or a system call). The force loop's own longest gap (its
process is apart) is the last column.
"""
import argparse
import json
import os
import random
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.common import emit, machine  # noqa: E402


TITLE = "## Stalls of the driver's ROS loop with the cores busy"


def one_run(choice, seconds):
    """The driver's stats of one press of `seconds` with transport `choice`."""
    from hapticsub_ros.nodes import transport
    from hapticsub_ros.tools.relay import node
    env = dict(transport.undo(os.environ), HAPTICSUB_DDS_TRANSPORT=choice)
    folder = tempfile.mkdtemp(prefix='stalls-')
    stats = os.path.join(folder, 'driver.json')
    sim = subprocess.Popen(node('simulation', scene='flat_patch'), env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    for line in sim.stderr:
        if 'ready:' in line:
            break
    drv = subprocess.run(node('device_driver', stats_file=stats, trajectory='press',
                              depth=0.005, ramp_s=1.0, hold_s=seconds, wait_timeout_s=60.0),
                         env=env, capture_output=True, text=True, timeout=seconds + 120)
    sim.send_signal(2)
    sim.wait(30)
    if drv.returncode != 0:
        raise RuntimeError(f'driver exit {drv.returncode}: {drv.stderr[-2000:]}')
    with open(stats) as fh:
        return json.load(fh)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=30.0)
    parser.add_argument('--load', type=int, default=2)
    parser.add_argument('--rounds', type=int, default=2)
    parser.add_argument('--transports', nargs='+', default=['udp', 'fastdds'])
    parser.add_argument('--out', default='')
    args = parser.parse_args()
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 101)))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
            for _ in range(args.load)]
    runs = {t: [] for t in args.transports}
    try:
        for _ in range(args.rounds):
            for choice in args.transports:
                runs[choice].append(one_run(choice, args.seconds))
                print(choice, {k: runs[choice][-1].get(k) for k in (
                    'stalls_over_20ms', 'stalls', 'longest_tick_gap_ms', 'stall_causes_ms',
                    'force_loop_longest_gap_ms')}, flush=True)
    finally:
        for p in busy:
            p.kill()
            p.wait()
    lines = [TITLE, '',
             f'Command: `.venv/bin/python benchmarks/bench_stalls.py --seconds {args.seconds:g} '
             f'--load {args.load} --rounds {args.rounds}`', '',
             f'Machine: {machine()}. {args.load} busy processes; a {args.seconds:g} s press '
             f'per run, {args.rounds} runs per transport, interleaved; summed over the runs. '
             'Stall time by schedstat (ms): running / runqueue / blocked.', '',
             '| transport | ticks | gaps over 20 ms | over 100 ms | longest gap (ms) | '
             'stall time running / runqueue / blocked (ms) | force loop longest gap (ms) |',
             '| --- | --- | --- | --- | --- | --- | --- |']
    for choice, stats in runs.items():
        causes = {k: sum(s['stall_causes_ms'][k] for s in stats)
                  for k in ('running', 'runqueue', 'blocked')}
        lines.append(
            f"| {choice} | {sum(s['poses'] for s in stats)} | "
            f"{sum(s['stalls_over_20ms'] for s in stats)} | {sum(s['stalls'] for s in stats)} "
            f"| {max(s['longest_tick_gap_ms'] for s in stats):.1f} | "
            f"{causes['running']:.0f} / {causes['runqueue']:.0f} / {causes['blocked']:.0f} | "
            f"{max(s['force_loop_longest_gap_ms'] for s in stats):.1f} |")
    worst = sorted((w for s in runs[args.transports[0]] for w in s['worst_stalls_ms']),
                   key=lambda w: -w['gap'])[:5]
    lines += ['', f'The longest stalls with {args.transports[0]} (ms): ' + '; '.join(
        f"{w['gap']:.0f} = running {w['running']:.0f} + runqueue {w['runqueue']:.0f} + "
        f"blocked {w['blocked']:.0f}" for w in worst)]
    text = '\n'.join(lines) + '\n'
    if args.out:
        from benchmarks.common import set_section
        set_section(args.out, TITLE, text)
    print(text)


if __name__ == '__main__':
    main()
