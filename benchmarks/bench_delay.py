"""Force at the hand under network delay: `echo` against `local`.

Run:  .venv/bin/python benchmarks/bench_delay.py [--dds] [--out docs/benchmarks/latency.md]

Two measurements, both against the static force at the device's current position (the
coarse mesh's force curve at the hand's depth now, core/sim/force_curve.ForceCurve):

- offline (hapticsub_ros/tools/teleop.py): the whole chain in exact 1 ms ticks, one-way delays of
  0, 2, 5, 10, 20 and 50 ms, and 1% loss both ways at 20 ms; a press (15 mm in 0.5 s,
  0.5 s hold, out in 0.5 s) and a sweep (4 cm along the surface at 15 mm) on flat_patch.
  "energy" is the energy the device gave the hand over the cycle (<= 0: passive).
- `--dds`: the nodes themselves, the driver in one ROS domain and the simulation in another,
  joined by a relay that holds every message for the delay (hapticsub_ros/tools/relay.py); the force
  is the driver's force_log (the force loop's own record of every tick).

The section replaces the one of the same title in `--out` (the rest of the page, written by
bench_latency.py, stays), and the plot goes next to it.
"""
import argparse
import os
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
from benchmarks.common import machine  # noqa: E402
from hapticsub_ros.tools.teleop import run_chain  # noqa: E402

TITLE = '## Force at the hand under network delay'
DELAYS = (0, 2, 5, 10, 20, 50)


def offline_rows():
    rows, series = [], {}
    for trajectory in ('press', 'sweep'):
        for delay in DELAYS:
            for mode in ('echo', 'local'):
                r = run_chain(trajectory=trajectory, delay_ms=delay, mode=mode,
                              passivity=mode == 'local')
                rows.append((trajectory, f'{delay} ms', mode, r))
                if trajectory == 'press' and delay in (0, 20):
                    series[(mode, delay)] = r
        for mode in ('echo', 'local'):
            r = run_chain(trajectory=trajectory, delay_ms=20, loss=0.01, mode=mode,
                          passivity=mode == 'local', seed=1)
            rows.append((trajectory, '20 ms, 1% loss', mode, r))
    return rows, series


def dds_rows(delays=(0, 20)):
    from hapticsub_ros.tools.relay import run_pair, static_reference
    base = 150 + os.getpid() % 40
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for delay in delays:
            for mode in ('echo', 'local'):
                for _attempt in range(3):     # a run a starved process disturbed: again
                    log, info = run_pair(tmp, mode, delay * 1e-3, base, base + 41)
                    if not info['disturbed']:
                        break
                fz = log['v'][:, 5]
                ref, depth = static_reference(log['v'][:, :3])
                err = fz - ref
                x = log['v'][:, :3]
                energy = float(np.einsum('ij,ij->', log['v'][:-1, 3:], np.diff(x, axis=0)))
                rows.append((f'{delay} ms', mode, 100 * np.sqrt(np.mean(err ** 2)) / ref.max(),
                             100 * np.abs(err).max() / ref.max(), 1e3 * energy))
    return rows


def plot(series, path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ref = series[('local', 0)]
    top.plot(ref.t, ref.reference[:, 2], 'k-', lw=2, label='static force at the hand now')
    for (mode, delay), style in ((('echo', 20), 'C3--'), (('local', 20), 'C0-'),
                                 (('local', 0), 'C2:')):
        r = series[(mode, delay)]
        top.plot(r.t, r.force[:, 2], style, label=f'{mode}, {delay} ms one way')
        bottom.plot(r.t, 1e3 * (r.force[:, 2] - r.reference[:, 2]), style,
                    label=f'{mode}, {delay} ms')
    top.set_ylabel('normal force [N]')
    top.legend(fontsize=8)
    bottom.set_ylabel('error [mN]')
    bottom.set_xlabel('time [s]')
    bottom.legend(fontsize=8)
    top.set_title('Press on flat_patch through a delayed network (offline chain)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def section(rows, dds, plot_name, command):
    out = [TITLE, '',
           f'Command: `{command}`', '',
           f'Machine: {machine()}. Against the static force at the device\'s current '
           'position; % of the peak static force; "energy" is what the device gave the hand '
           'over the cycle (mJ, <= 0 is passive). `echo` renders the last wrench as it came '
           '(passivity controller off); `local` renders the last contact '
           'model at the position now, with the passivity controller on.', '',
           'Offline chain (hapticsub_ros/tools/teleop.py: exact 1 ms ticks, the same simulator, '
           'model and force loop as the nodes):', '',
           '| trajectory | one-way delay | model | RMS error | max error | energy |',
           '| --- | --- | --- | --- | --- | --- |']
    for trajectory, delay, mode, r in rows:
        v = r.row()
        out.append(f'| {trajectory} | {delay} | {mode} | {v["rms_pct"]:.3f}% | '
                   f'{v["max_pct"]:.2f}% | {v["energy_mj"]:+.4f} |')
    press = {(d, m): r for t, d, m, r in rows if t == 'press'}
    l0, l20 = press[('0 ms', 'local')], press[('20 ms', 'local')]
    e20 = press[('20 ms', 'echo')]
    out += ['', f'Target (press): `local` at 20 ms within 2x its own 0 ms error and 1% of the '
            f'peak: RMS {100 * l20.rms_error / l20.peak:.3f}% against '
            f'{100 * l0.rms_error / l0.peak:.3f}% at 0 ms '
            f'(**{l20.rms_error / l0.rms_error:.2f}x**); `echo` at 20 ms '
            f'{100 * e20.rms_error / e20.peak:.2f}%.', '',
            'The sweep\'s max error (about 30% at every delay, in both models) is the force '
            'step when the contact moves to the next node and the area is subdivided anew; '
            'the local model reproduces the simulation\'s force, step included, and adds no '
            'error of its own to it.', '',
            f'![force under delay]({plot_name})', '']
    if dds:
        out += ['Over DDS (hapticsub_ros/tools/relay.py: driver and simulation in two ROS domains, '
                'every message held for the delay by a relay; one press):', '',
                '| one-way delay | model | RMS error | max error | energy |',
                '| --- | --- | --- | --- | --- |']
        for delay, mode, rms, mx, energy in dds:
            out.append(f'| {delay} | {mode} | {rms:.3f}% | {mx:.2f}% | {energy:+.4f} |')
        out += ['', 'Over DDS the relay adds its own jitter (a timer in a Python process), '
                'and the driver\'s ROS side hands samples and models to the force loop '
                'through shared memory (up to a tick each way).', '']
    return '\n'.join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='')
    ap.add_argument('--dds', action='store_true', help='also measure over DDS with the relay')
    args = ap.parse_args(argv)
    rows, series = offline_rows()
    dds = dds_rows() if args.dds else None
    command = '.venv/bin/python benchmarks/bench_delay.py' + (' --dds' if args.dds else '') \
        + (f' --out {args.out}' if args.out else '')
    plot_name = 'force_under_delay.png'
    text = section(rows, dds, plot_name, command)
    print(text)
    if args.out:
        plot(series, os.path.join(os.path.dirname(args.out), plot_name))
        page = open(args.out).read() if os.path.exists(args.out) else ''
        if TITLE in page:
            head, rest = page.split(TITLE, 1)
            tail = rest[rest.find('\n## '):] if '\n## ' in rest else ''
            page = head.rstrip('\n') + '\n\n' + text + tail
        else:
            page = page.rstrip('\n') + '\n\n' + text
        with open(args.out, 'w') as fh:
            fh.write(page)


if __name__ == '__main__':
    main()
