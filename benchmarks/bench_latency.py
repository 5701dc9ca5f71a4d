"""Pose-to-wrench round trip at 1 kHz: bare rclpy ping-pong against the package's nodes.

Run:  .venv/bin/python benchmarks/bench_latency.py [--seconds 30] [--out docs/benchmarks/latency.md]

Every case runs in the same invocation (same machine, same load), one after the other, on a
private ROS_DOMAIN_ID with localhost discovery. Bare: `benchmarks/pingpong.py`, two processes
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



def _start(argv):
    return subprocess.Popen(argv, env=dict(os.environ), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def _stop(proc):
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def bare(executor, qos, seconds, one_process=False):
    out = tempfile.mktemp(suffix='.json')
    script = os.path.join(HERE, 'pingpong.py')
    common = ['--executor', executor, '--qos', qos]
    if one_process:
        subprocess.run([sys.executable, script, 'both', *common, '--seconds', str(seconds),
                        '--out', out], check=True, timeout=seconds + 120)
    else:
        pong = _start([sys.executable, script, 'pong', *common])
        try:
            subprocess.run([sys.executable, script, 'ping', *common, '--seconds', str(seconds),
                            '--out', out], check=True, timeout=seconds + 120)
        finally:
            _stop(pong)
    with open(out) as fh:
        data = json.load(fh)
    os.unlink(out)
    return data


def nodes(executor, seconds):
    out = tempfile.mktemp(suffix='.json')
    sim, _ready_s = start_simulation(executor=executor)
    try:
        subprocess.run([os.path.join(BIN, 'device_driver'), '--ros-args', '-p',
                        f'executor:={executor}', '-p', 'ramp_s:=0.5', '-p',
                        f'hold_s:={seconds}', '-p', f'stats_file:={out}'],
                       env=dict(os.environ), check=True, timeout=seconds + 120,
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
    parser.add_argument('--out', default='')
    args = parser.parse_args()
    os.environ['ROS_DOMAIN_ID'] = os.environ.get('ROS_DOMAIN_ID', str(random.randint(1, 101)))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    s = args.seconds
    lines = ['# Pose-to-wrench round trip (1 kHz)', '',
             f'Command: `.venv/bin/python benchmarks/bench_latency.py --seconds {s:g}`', '',
             f'Machine: {machine()}. Each case {s:g} s at 1 kHz, all in one run, one after the '
             'other. Microseconds; "lost" = poses without an answer; "missed" = round trips '
             'over 1 ms.', '',
             '| case | p50 | p90 | p99 | max | lost | missed 1 ms |', '| --- ' * 7 + '|']
    p99 = {}
    for executor in ('events', 'single'):
        for qos in ('best_effort', 'reliable'):
            text, p99[('bare', executor, qos)] = row(
                f'bare rclpy, two processes, {executor}, {qos}', bare(executor, qos, s))
            lines.append(text)
            print(text, flush=True)
        text, p99[('nodes', executor)] = row(
            f'device_driver + simulation, {executor}, best_effort', nodes(executor, s))
        lines.append(text)
        print(text, flush=True)
        text, _ = row(f'bare rclpy, one process, {executor}, best_effort',
                      bare(executor, 'best_effort', s, one_process=True))
        lines.append(text)
        print(text, flush=True)
    ratio = p99[('nodes', 'events')] / p99[('bare', 'events', 'best_effort')]
    lines += ['', f'Target: the nodes\' p99 at most 1.3x the bare ping-pong\'s with the same '
              f'executor and QoS (EventsExecutor, best effort): measured **{ratio:.2f}x**.']
    emit('\n'.join(lines) + '\n', args.out)


if __name__ == '__main__':
    main()
