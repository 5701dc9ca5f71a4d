"""Two instruments on one tissue: the coupling, the lift against the press, the step time
with two against one, and the round trip with two drivers against bare ping-pongs.

Run:  .venv/bin/python benchmarks/bench_instruments.py [--seconds 10] [--rounds 3]
                                                       [--out docs/benchmarks/instruments.md]

- Coupling (default scene, 2 rings, point contacts): the right hand pressed 10 mm at a
  coarse node 30, 60 or 90 mm from the left hand's, the left pressed 0-15 mm; the right
  hand's force once settled, beside two independent static solves (core/statics/statics.py, both
  nodes held): on the coarse mesh (what the subdivision stands for) and on the merged
  configuration's own fine mesh with its calibrated constants (what the step must reach).
- Lift against press: the centre grasped and lifted x above the rest surface against
  pressed x below it, settled, for 1, 2 and 3 rings (the flat patch's mirror symmetry).
- The step: the default scene's hot step held at x/L = 0.4, one instrument against two 60
  mm apart taking turns (h / 2 each), in one run, the cases taking turns.
- The round trip: two scripted drivers in namespaces on one simulation, each timing its
  pose-to-wrench round trip, against two bare rclpy ping-pong pairs run at the same time
  (benchmarks/pingpong.py), interleaved in rounds.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
from benchmarks.bench_latency import _stop  # noqa: E402
from benchmarks.common import BIN, emit, machine  # noqa: E402
from hapticsub_ros.core.files.config import load_scene, load_tissue  # noqa: E402
from hapticsub_ros.core.sim.simulator import build_simulator  # noqa: E402
from hapticsub_ros.core.statics.statics import solve_static  # noqa: E402
from hapticsub_ros.core.springs import node_force  # noqa: E402

SCENE = load_scene('flat_patch')
TISSUE = load_tissue(SCENE.tissue)


def settle(sim, tips, steps=1500):
    """Every instrument ramps to its tip over 500 periods and holds; their forces [N]."""
    n = len(tips)
    for k in range(steps):
        w = min(1.0, k / 500)
        for i, (start, goal) in enumerate(tips):
            tip = np.asarray(start) + w * (np.asarray(goal) - np.asarray(start))
            sim.step(tip, instrument=i, h=sim.h / n if n > 1 else None)
    return [inst.force.copy() for inst in sim.instruments]


def node_at(coarse, distance):
    """The coarse node nearest to `distance` [m] along x from the centre."""
    return int(np.argmin(np.linalg.norm(coarse.node_rest - [distance, 0.0, 0.0], axis=1)))


def coupling_rows():
    rows = []
    for apart in (0.03, 0.06, 0.09):
        for left in (0.0, 0.005, 0.010, 0.015):
            sim = build_simulator(SCENE, TISSUE, instruments=['left', 'right'])
            coarse = sim.coarse
            a, b = 0, node_at(coarse, apart)
            ra, rb = coarse.node_rest[a], coarse.node_rest[b]
            tips = [(ra + [0, 0, 0.002], ra - [0, 0, left] if left else ra + [0, 0, 0.002]),
                    (rb + [0, 0, 0.002], rb - [0, 0, 0.010])]
            right = settle(sim, tips)[1][2]
            held = [a, b] if left else [b]
            goals = np.array([ra - [0, 0, left], rb - [0, 0, 0.010]])[-len(held):]
            on_coarse = node_force(coarse, solve_static(coarse, held, goals).pos, b)[2]
            cfg = sim.config
            fine = cfg.mesh.copy()
            fine.node_kh[:], fine.edge_km[:] = cfg.model.node_kh, cfg.model.edge_km
            fine.node_pos[:] = fine.node_rest
            on_fine = node_force(fine, solve_static(fine, held, goals).pos, b)[2]
            rows.append(f'| {apart * 1e3:.0f} | {left * 1e3:.0f} | {right:.4f} | '
                        f'{on_fine:.4f} | {on_coarse:.4f} | '
                        f'{(right / on_coarse - 1) * 100:+.2f}% |')
    return rows


def lift_rows():
    rows = []
    for rings in (1, 2, 3):
        for x in (0.005, 0.010, 0.015, 0.020):
            sim = build_simulator(SCENE, TISSUE, rings=rings, instruments=['left'])
            pressed = settle(sim, [((0, 0, 0.002), (0, 0, -x))])[0]
            sim = build_simulator(SCENE, TISSUE, rings=rings, instruments=['left'])
            settle(sim, [((0, 0, 0.002), (0, 0, -0.0005))], steps=600)
            sim.set_grasp(0, True)
            lifted = settle(sim, [((0, 0, -0.0005), (0, 0, x))])[0]
            ratio = np.linalg.norm(lifted) / np.linalg.norm(pressed) - 1
            rows.append(f'| {rings} | {x * 1e3:.0f} | {pressed[2]:.4f} | {lifted[2]:.4f} | '
                        f'{ratio * 100:+.3f}% |')
    return rows


def step_rows(rounds):
    """Median hot step [us] of one and two instruments, the cases taking turns."""
    depth = 0.4 * 0.03
    cases = {'one instrument': [(0.0, 0.0, 0.0)],
             'two instruments, 60 mm apart': [(0.0, 0.0, 0.0), (0.06, 0.0, 0.0)],
             'two instruments, 30 mm apart (one merged area)': [(0.0, 0.0, 0.0),
                                                                 (0.03, 0.0, 0.0)]}
    sims = {}
    for name, places in cases.items():
        sim = build_simulator(SCENE, TISSUE, instruments=[f'h{k}' for k in range(len(places))]
                              if len(places) > 1 else [''])
        sim.warm_up()
        settle(sim, [(np.add(p, [0, 0, 0.002]), np.subtract(p, [0, 0, depth]))
                     for p in places])
        sims[name] = (sim, places)
    times = {name: [] for name in cases}
    for _ in range(rounds):
        for name, (sim, places) in sims.items():
            n = len(places)
            for k in range(2000):
                for i, p in enumerate(places):
                    tip = np.subtract(p, [0, 0, depth + 1e-6 * (k % 2)])
                    t0 = time.perf_counter_ns()
                    sim.step(tip, instrument=i, h=sim.h / n if n > 1 else None)
                    times[name].append(time.perf_counter_ns() - t0)
    one = float(np.median(times['one instrument'])) * 1e-3
    rows = []
    for name in cases:
        med = float(np.median(times[name])) * 1e-3
        p99 = float(np.percentile(times[name], 99)) * 1e-3
        rows.append(f'| {name} | {med:.1f} | {p99:.1f} | {med / one:.2f}x |')
    return rows


def _ping_pair(seconds, env, out):
    script = os.path.join(HERE, 'pingpong.py')
    pong = subprocess.Popen([sys.executable, script, 'pong'], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ping = subprocess.Popen([sys.executable, script, 'ping', '--seconds', str(seconds),
                             '--out', out], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    return pong, ping


def round_trip_rows(seconds, rounds):
    """p50 / p99 round trips [us]: two bare ping-pong pairs at once (a domain each), then
    one simulation with two drivers, `rounds` times, pooled. (All of them at once, nine
    processes on two cores, measured no round trip but the queue for the cores.)"""
    from benchmarks.bench_latency import environment
    env = dict(environment('udp'), ROS_DOMAIN_ID='88',
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    bare, hands = {0: [], 1: []}, {'left': [], 'right': []}
    tmp = tempfile.mkdtemp()
    for r in range(rounds):
        pairs = []
        for k in range(2):
            out = os.path.join(tmp, f'bare{r}{k}.json')
            pairs.append((k, out, *_ping_pair(seconds, dict(env, ROS_DOMAIN_ID=str(89 + k)),
                                              out)))
        for k, out, pong, ping in pairs:
            ping.wait(seconds + 120)
            _stop(pong)
            with open(out) as fh:
                bare[k] += json.load(fh)['round_trip_us']
        sim = subprocess.Popen([os.path.join(BIN, 'simulation'), '--ros-args', '-p',
                                'instruments:=[left, right]'], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        while 'ready:' not in (sim.stderr.readline() or 'ready:'):
            pass
        drivers = []
        for name, at in (('left', '[0.0, 0.0, 0.0]'), ('right', '[0.06, 0.0, 0.0]')):
            out = os.path.join(tmp, f'{name}{r}.json')
            drivers.append((name, out, subprocess.Popen(
                [os.path.join(BIN, 'device_driver'), '--ros-args', '-r', f'__ns:=/{name}',
                 '-p', 'ramp_s:=0.5', '-p', f'hold_s:={seconds}', '-p', f'press_at_m:={at}',
                 '-p', f'stats_file:={out}'], env=env, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL)))
        for name, out, proc in drivers:
            proc.wait(seconds + 120)
        _stop(sim)
        for name, out, _proc in drivers:
            with open(out) as fh:
                hands[name] += json.load(fh)['round_trip_us']
    rows = []
    base = [float(np.percentile(bare[k], 99)) for k in (0, 1)]
    for k in (0, 1):
        rtt = np.array(bare[k])
        rows.append(f'| bare ping-pong {k + 1} | {np.percentile(rtt, 50):.0f} | '
                    f'{base[k]:.0f} | |')
    for name in hands:
        rtt = np.array(hands[name])
        p99 = float(np.percentile(rtt, 99))
        rows.append(f'| driver {name} | {np.percentile(rtt, 50):.0f} | {p99:.0f} | '
                    f'{p99 / max(base):.2f}x the slower bare pair |')
    return rows


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--rounds', type=int, default=3)
    parser.add_argument('--out', default='')
    parser.add_argument('--skip-dds', action='store_true')
    args = parser.parse_args()
    text = ['# Two instruments on one tissue', '', f'Machine: {machine()}.', '',
            'Made by `benchmarks/bench_instruments.py` (its docstring says what each part '
            'does).', '', '## Coupling (default scene, 2 rings)', '',
            'The right hand pressed 10 mm; its force [N] against the left hand\'s depth, '
            'settled, beside the static solves with both nodes held (left 0: the right '
            'alone).', '',
            '| apart [mm] | left depth [mm] | right hand [N] | merged fine statics [N] | '
            'coarse statics [N] | against coarse |', '| --- | --- | --- | --- | --- | --- |',
            *coupling_rows(), '', '## Lift against press (flat patch)', '',
            '| rings | x [mm] | pressed x below [N] | grasped, lifted x above [N] | '
            '|lift| / |press| - 1 |', '| --- | --- | --- | --- | --- |', *lift_rows(), '',
            '## The step (default scene, held at x/L = 0.4)', '',
            '| case | median [us] | p99 [us] | against one |', '| --- | --- | --- | --- |',
            *step_rows(args.rounds), '']
    if not args.skip_dds:
        text += ['## Round trip with two drivers', '',
                 f'{args.rounds} rounds of {args.seconds:g} s: two bare ping-pong pairs at '
                 'once, then the simulation with two drivers (one simulation, two driver '
                 'nodes and their two force-loop processes on the same two cores).', '', '| case | p50 [us] | p99 [us] | p99 against bare |',
                 '| --- | --- | --- | --- |', *round_trip_rows(args.seconds, args.rounds), '']
    emit('\n'.join(text), args.out)


if __name__ == '__main__':
    main()
