"""Pose-to-wrench round trip at 1 kHz: bare rclpy ping-pong against the package's nodes.

Run:  .venv/bin/python benchmarks/bench_latency.py [--seconds 30] [--out docs/benchmarks/latency.md]

Every case runs in the same invocation (same machine, same load), one after the other, on a
private ROS_DOMAIN_ID with localhost discovery. The target's two cases (bare and nodes,
EventsExecutor, best effort) run first, interleaved in `--rounds` rounds of
seconds / rounds each, so that a slow drift of the shared machine's load falls on both alike; their samples
are pooled, and the ratio of each round is printed too. Bare: `benchmarks/pingpong.py`, two processes
(or two nodes in one process). Nodes: `device_driver` (scripted press held for the whole run)
and `simulation` on the default scene; the round trip is timed by the driver from publishing
a pose to receiving the wrench with its stamp, so it includes one haptic step.
"""
import argparse
import json
import os
import random
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
from benchmarks.common import BIN, emit, machine, start_simulation  # noqa: E402



def environment(choice='udp'):
    """The benchmark's environment with the DDS transport `choice` (nodes/transport.py:
    udp, the package's; fastdds, Fast DDS's default with shared memory)."""
    from hapticsub_ros.nodes import transport
    return dict(transport.undo(os.environ), HAPTICSUB_DDS_TRANSPORT=choice)


def _start(argv, env):
    return subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def _stop(proc):
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def bare(executor, qos, seconds, one_process=False, choice='udp'):
    env = environment(choice)
    out = tempfile.mktemp(suffix='.json')
    script = os.path.join(HERE, 'pingpong.py')
    common = ['--executor', executor, '--qos', qos]
    if one_process:
        subprocess.run([sys.executable, script, 'both', *common, '--seconds', str(seconds),
                        '--out', out], check=True, timeout=seconds + 120, env=env)
    else:
        pong = _start([sys.executable, script, 'pong', *common], env)
        try:
            subprocess.run([sys.executable, script, 'ping', *common, '--seconds', str(seconds),
                            '--out', out], check=True, timeout=seconds + 120, env=env)
        finally:
            _stop(pong)
    with open(out) as fh:
        data = json.load(fh)
    os.unlink(out)
    return data


def nodes(executor, seconds, choice='udp'):
    env = environment(choice)
    out = tempfile.mktemp(suffix='.json')
    sim, _ready_s = start_simulation(env, executor=executor)
    try:
        subprocess.run([os.path.join(BIN, 'device_driver'), '--ros-args', '-p',
                        f'executor:={executor}', '-p', 'ramp_s:=0.5', '-p',
                        f'hold_s:={seconds}', '-p', f'stats_file:={out}'],
                       env=env, check=True, timeout=seconds + 120,
                       capture_output=True)
    finally:
        _stop(sim)
    with open(out) as fh:
        data = json.load(fh)
    os.unlink(out)
    return {'round_trip_us': data['round_trip_us'], 'sent': data['poses'],
            'received': data['wrenches']}


def row(name, data):
    rtt = np.array(data['round_trip_us'])
    lost = data['sent'] - len(rtt)
    return (f"| {name} | {np.percentile(rtt, 50):.0f} | {np.percentile(rtt, 90):.0f} | "
            f"{np.percentile(rtt, 99):.0f} | {rtt.max():.0f} | {lost} of {data['sent']} | "
            f"{int(np.sum(rtt > 1000))} |"), float(np.percentile(rtt, 99))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=30.0)
    parser.add_argument('--rounds', type=int, default=3)
    parser.add_argument('--out', default='')
    parser.add_argument('--transports', action='store_true',
                        help="only the transport comparison: the nodes' and the bare "
                        "round trip over UDP (the package's) and Fast DDS's default "
                        '(shared memory), interleaved in --rounds rounds')
    args = parser.parse_args()
    os.environ['ROS_DOMAIN_ID'] = os.environ.get('ROS_DOMAIN_ID', str(random.randint(1, 101)))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    s = args.seconds
    if args.transports:
        return transport_section(s, args.rounds, args.out)
    lines = ['# Pose-to-wrench round trip (1 kHz)', '',
             f'Command: `.venv/bin/python benchmarks/bench_latency.py --seconds {s:g} '
             f'--rounds {args.rounds}`', '',
             f'Machine: {machine()}. Each case {s:g} s at 1 kHz, all in one run, one after the '
             'other. Microseconds; "lost" = poses without an answer; "missed" = round trips '
             'over 1 ms.', '',
             '| case | p50 | p90 | p99 | max | lost | missed 1 ms |', '| --- ' * 7 + '|']
    p99 = {}
    pooled = {key: {'round_trip_us': [], 'sent': 0} for key in ('bare', 'nodes')}
    rounds = []
    for _ in range(max(1, args.rounds)):
        one = {'bare': bare('events', 'best_effort', s / args.rounds),
               'nodes': nodes('events', s / args.rounds)}
        for key, data in one.items():
            pooled[key]['round_trip_us'] += list(data['round_trip_us'])
            pooled[key]['sent'] += data['sent']
        rounds.append(np.percentile(one['nodes']['round_trip_us'], 99) /
                      np.percentile(one['bare']['round_trip_us'], 99))
        print(f'round {len(rounds)}: p99 ratio {rounds[-1]:.2f}', flush=True)
    for key, name in (('bare', 'bare rclpy, two processes, events, best_effort'),
                      ('nodes', 'device_driver + simulation, events, best_effort')):
        text, p99[key] = row(f'{name} ({args.rounds} rounds, pooled)', pooled[key])
        lines.append(text)
    for executor in ('events', 'single'):
        for qos in ('best_effort', 'reliable') if executor == 'single' else ('reliable',):
            text, _ = row(f'bare rclpy, two processes, {executor}, {qos}',
                          bare(executor, qos, s))
            lines.append(text)
            print(text, flush=True)
        if executor == 'single':
            text, _ = row(f'device_driver + simulation, {executor}, best_effort',
                          nodes(executor, s))
            lines.append(text)
            print(text, flush=True)
        text, _ = row(f'bare rclpy, one process, {executor}, best_effort',
                      bare(executor, 'best_effort', s, one_process=True))
        lines.append(text)
        print(text, flush=True)
    ratio = p99['nodes'] / p99['bare']
    lines += ['', f'Target: the nodes\' p99 at most 1.3x the bare ping-pong\'s with the same '
              f'executor and QoS (EventsExecutor, best effort), interleaved: measured '
              f'**{ratio:.2f}x** pooled; by round ' + ', '.join(f'{r:.2f}x' for r in rounds)
              + '.', '', 'The nodes pass their 1 kHz messages as CDR bytes '
              '(`convert.StampedBytes`, `parse_stamped`), the bare ping-pong as rclpy message '
              'objects (about 6 us a publish and 4 us a take more, on each side): so the '
              "nodes' round trip, a haptic step included, can come out shorter."]
    text = '\n'.join(lines) + '\n'
    # The page's other sections (## ...: the transport, the stalls, bench_delay.py's network
    # delay) are other commands': kept as they are.
    if args.out and os.path.exists(args.out):
        with open(args.out) as fh:
            page = fh.read()
        if '\n## ' in page:
            text += page[page.index('\n## '):]
    emit(text, args.out)


TRANSPORT = "## Transport: UDP (the package's) against Fast DDS's shared memory"


def transport_section(seconds, rounds, out):
    """The round trip of the nodes and of the bare ping-pong with each transport, the
    four cases interleaved in `rounds` rounds of seconds / rounds each, pooled."""
    from benchmarks.common import set_section
    cases = [('nodes', 'udp'), ('nodes', 'fastdds'), ('bare', 'udp'), ('bare', 'fastdds')]
    pooled = {c: {'round_trip_us': [], 'sent': 0} for c in cases}
    for r in range(max(1, rounds)):
        for kind, choice in cases:
            data = nodes('events', seconds / rounds, choice) if kind == 'nodes' else \
                bare('events', 'best_effort', seconds / rounds, choice=choice)
            pooled[(kind, choice)]['round_trip_us'] += list(data['round_trip_us'])
            pooled[(kind, choice)]['sent'] += data['sent']
        print(f'round {r + 1} of {rounds} done', flush=True)
    lines = [TRANSPORT, '', f'Command: `.venv/bin/python benchmarks/bench_latency.py '
             f'--transports --seconds {seconds:g} --rounds {rounds}`', '',
             f'Machine: {machine()}. EventsExecutor, best effort; each case {seconds:g} s in '
             f'{rounds} interleaved rounds, pooled. Microseconds.', '',
             '| case | p50 | p90 | p99 | max | lost | missed 1 ms |', '| --- ' * 7 + '|']
    p99 = {}
    for (kind, choice), data in pooled.items():
        name = ('device_driver + simulation' if kind == 'nodes' else 'bare rclpy, two '
                'processes') + (', UDPv4 (package)' if choice == 'udp' else
                                ', Fast DDS default (shared memory)')
        text, p99[(kind, choice)] = row(name, data)
        lines.append(text)
    ratio = p99[('nodes', 'udp')] / p99[('nodes', 'fastdds')]
    lines += ['', f"Target: the nodes' p99 over UDP at most 1.2x their p99 over shared memory: "
              f"**{ratio:.2f}x** (bare ping-pong: "
              f"{p99[('bare', 'udp')] / p99[('bare', 'fastdds')]:.2f}x). The nodes' p99 over "
              f"UDP against the bare ping-pong's over UDP: "
              f"{p99[('nodes', 'udp')] / p99[('bare', 'udp')]:.2f}x."]
    text = '\n'.join(lines) + '\n'
    print(text)
    if out:
        set_section(out, TRANSPORT, text)


if __name__ == '__main__':
    main()
