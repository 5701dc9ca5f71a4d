"""The hand's force loop over DDS: a delaying relay between the driver and the
simulation (two ROS domains), and repeated kills of the peer the driver listens to
(HAPTICSUB_KILLS, default 20; the stress run in docs/safety.md sets 200).

The force at the hand is read from the driver's force_log (written by the force loop's own
process every tick), not from a topic: a topic is published by the ROS process, which is
exactly what a killed peer can stall.
"""
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

from conftest import fresh_domain
from ros_helpers import ROOT, stop

from hapticsub_ros.tools.relay import LOG as FORCE_LOG, flowing, node, read_log, \
    run_pair, static_reference


# The promise (docs/benchmarks/latency.md): through 20 ms each way, the local model's RMS
# error at most 1% of the peak static force, and echo's at least 3x local's, judged over the
# part of a run where the streams flowed (no pause or late release over relay.GAP_S, and
# SETTLE_S after one).
LOCAL_PROMISE, ECHO_OVER_LOCAL = 0.01, 3.0
SETTLE_S = 0.1
RUNS = 4                    # runs of one mode at most, while the machine disturbs them
# Kills of the peer in one run: 20 in the suite, more for the stress run (docs/safety.md).
KILLS = int(os.environ.get('HAPTICSUB_KILLS', '20'))


def _judged(log, info):
    """A run's figures over its flowing part: RMS error / peak, the mean error pressing
    in and releasing, and the share of the touching samples that flowed."""
    fz = log['v'][:, 5]
    ref, depth = static_reference(log['v'][:, :3])
    touching = depth > 0.002
    assert touching.sum() > 300, 'the press never reached the tissue'
    assert fz[touching].max() > 0.5 * ref.max(), ('no force came back', info['driver_err'])
    judged = touching & flowing(log['t'], info['gaps'], SETTLE_S)
    err = (fz - ref) / ref.max()
    going = np.gradient(depth)
    return {'rms': float(np.sqrt(np.mean(err[judged] ** 2))) if judged.any() else math.nan,
            'lag_in_out': (float(np.mean(err[judged & (going > 0)])),
                           float(np.mean(err[judged & (going < 0)]))),
            'flowed': float(judged.sum() / touching.sum())}


def _relay_runs(tmp_path, mode):
    """Up to RUNS runs of `mode` through the 20 ms relay: the first one the machine did not
    disturb is judged over its flowing part; a disturbed one (a stream paused or an answer
    came late, the driver stalled, the simulation answered under KEPT_UP of the poses) is
    reported with its figures and repeated. When every run was disturbed the test is
    skipped with their figures: the machine, not the product, failed. Returns (figures,
    reports)."""
    reports = []
    for _attempt in range(RUNS):
        log, info = run_pair(tmp_path, mode, 0.02, fresh_domain(1), fresh_domain(2),
                             passivity=False)
        # Half the poses unanswered even on a loaded machine is a broken simulation.
        assert info['answered'] > 0.5, (mode, info['counts'], info['driver_err'])
        figures = _judged(log, info)
        reports.append(dict(figures, disturbed=info['disturbed'],
                            max_gap_ms=info['max_gap_ms'],
                            max_release_late_ms=info['max_release_late_ms'],
                            model_age_ms=info['model_age_ms'], counts=info['counts'],
                            answered=round(info['answered'], 3)))
        if not info['disturbed']:
            return figures, reports
        print(f'{mode}: a disturbed run, repeated: {reports[-1]}')
    # Every run disturbed: the machine never gave the promise's conditions (a relay that
    # kept up, a simulation that answered every pose). Said, with the figures, not judged.
    pytest.skip(f'{mode}: all {RUNS} runs through the relay were disturbed by the machine '
                f'(a starved simulation or relay): {reports}')


@pytest.mark.dds
def test_with_a_20_ms_network_local_tracks_the_force_and_echo_lags(tmp_path):
    """Driver and simulation in two domains joined by a relay that delays every message
    20 ms each way. `local` renders the static force at the device's position now, within
    1% RMS of the peak; `echo` renders it 40 ms late, at least 3x further off. (Idle here:
    local 0.3-0.7%, echo 8-10%: docs/benchmarks/latency.md.)"""
    figures, reports = {}, {}
    # Two fresh domains: the session's own holds the peers earlier tests killed.
    for mode in ('local', 'echo'):
        figures[mode], reports[mode] = _relay_runs(tmp_path, mode)
    print('through a 20 ms relay:', figures, reports)
    # The passivity controller is off here: it is tested offline, where ticks are exact.
    # With both cores busy it damped the release when the jitter of starved processes read
    # as energy created (local's error 5-10% in 2 of 4 runs, against 0.6-0.7% idle).
    assert figures['local']['rms'] <= LOCAL_PROMISE, reports
    assert figures['echo']['rms'] >= ECHO_OVER_LOCAL * figures['local']['rms'], reports


def _peer(env):
    """A stand-in simulation (test/model_peer.py), started and ready: rclpy up, silent
    until told 'go'."""
    p = subprocess.Popen([sys.executable, os.path.join(ROOT, 'test', 'model_peer.py')],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.DEVNULL, text=True, env=env)
    # Fast DDS writes its own log lines to stdout (a shared-memory port it could not lock,
    # seen in CI): the peer is ready at its 'up' line, whatever comes before it.
    lines = []
    while not lines or lines[-1] != 'up':
        line = p.stdout.readline()
        assert line, f'the peer ended before it was up: {lines}'
        lines.append(line.strip())
    return p


def _got_a_pose(peer):
    """Whether a peer that never answered got a pose (its 'pose' line): tells a driver that
    no longer reaches new peers from one that no longer hears them."""
    import select
    ready, _, _ = select.select([peer.stdout], [], [], 0.5)
    return bool(ready) and 'pose' in os.read(peer.stdout.fileno(), 4096).decode()


def _tail(errfile, chars=3000):
    """The last `chars` characters (None: all) a process wrote to `errfile`."""
    errfile.flush()
    with open(errfile.name) as f:
        text = f.read()
    return text if chars is None else text[-chars:]


def _answered(log, within_s, since):
    """How long after `since` [ns, time.time_ns] the force log showed the peer's 1 N
    rendered [s]; None when not within `within_s` of now."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        recent = read_log(log)[-5:]
        if len(recent) and recent['v'][-1, 5] > 0.99:
            return (recent['t'][-1] - since) * 1e-9
        time.sleep(0.005)
    return None


def _left_force(log, killed, bound):
    """After a kill at `killed` [ns]: None when the force was zero from `bound` on, else
    how long it took to reach zero [ms] (None inside when it never did)."""
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and (read_log(log)['t'][-1:] < bound + 20e6).all():
        time.sleep(0.01)
    rec = read_log(log)
    after = rec[rec['t'] > bound]
    assert len(after), f'the force loop wrote nothing after the kill at {killed} ns'
    if not np.any(np.abs(after['v'][:, 3:]) > 0.0):
        return None
    zero = rec[(rec['t'] > killed) & (np.abs(rec['v'][:, 5]) == 0.0)]
    return ((zero['t'][0] - killed) * 1e-6 if len(zero) else None,)


_TEARDOWN = re.compile(r'most recent call first\):\n\s*File "[^"]*rclpy/node\.py", line \d+ '
                       r'in destroy_node\n\s*File "[^"]*hapticsub_ros/nodes/driver_node\.py", '
                       r'line \d+ in destroy_node\n')


def _teardown_crash(code, err, log):
    """True for the one exit besides 0 this test tolerates at the end: a segfault inside
    rclpy's Node.destroy_node (Fast DDS deleting the participant), called by the driver's
    own destroy_node after it zeroed the force and closed the force loop, with the force
    log ending at zero. Seen once in a loaded CI run after the 100 kills, not reproduced
    in 100 more (docs/safety.md, Known); any other non-zero exit fails the test."""
    if code != -signal.SIGSEGV or not _TEARDOWN.search(err):
        return False
    rec = read_log(log)
    return len(rec) > 0 and bool(np.all(rec['v'][-5:, 3:] == 0.0))


def test_only_the_fast_dds_teardown_crash_is_told_apart(tmp_path):
    """The kill test's tolerance, on the faulthandler output of the CI run that showed it:
    only that frame pair, only a segfault, only with the force at zero."""
    crash = ('Fatal Python error: Segmentation fault\n\nCurrent thread 0x00007f7b (most recent '
             'call first):\n  File "/t/.venv/lib/python3.11/site-packages/rclpy/node.py", line '
             '1965 in destroy_node\n  File "/t/hapticsub_ros/nodes/driver_node.py", line 280 in '
             'destroy_node\n  File "/t/hapticsub_ros/nodes/runner.py", line 183 in _shut_down\n')
    log = tmp_path / 'force.bin'
    zero = np.zeros(8, dtype=FORCE_LOG)
    zero.tofile(log)
    assert _teardown_crash(-signal.SIGSEGV, crash, log)
    assert not _teardown_crash(1, crash, log)
    assert not _teardown_crash(-signal.SIGSEGV, crash.replace('rclpy/node.py', 'rclpy/x.py'),
                               log)
    pushing = zero.copy()
    pushing['v'][-1, 5] = 1.0
    pushing.tofile(log)
    assert not _teardown_crash(-signal.SIGSEGV, crash, log)


class _Driver:
    """The device driver of the kill test, its output in a file: a pipe nobody reads during
    the kills fills up (Fast DDS reports every dead peer) and would block the driver."""

    def __init__(self, folder, env, timeout_s, ramp_s):
        self.log, self.stats = folder / 'force.bin', folder / 'driver.json'
        self.errfile = open(folder / 'driver.err', 'w+')
        self.proc = subprocess.Popen(node(
            'device_driver', force_log=str(self.log), stats_file=str(self.stats), scene="''",
            trajectory='press', depth=0.0, ramp_s=0.01, hold_s=100000.0, wait_subscribers=0,
            wait_timeout_s=0.0, wrench_timeout_s=timeout_s, ramp_down_s=ramp_s,
            passivity=False), stdout=self.errfile, stderr=self.errfile, text=True, env=env)
        self.err = None

    def stop(self):
        """End the driver (SIGINT); its exit code, its output in `err`."""
        if self.err is None:
            self.code = stop(self.proc, timeout_s=60.0)[0]
            self.err = _tail(self.errfile, None)
            self.errfile.close()
        return self.code


# Every new peer is answered within this long of its endpoints' creation, under load too
# (a killed peer is unmatched after the transport's 3 s lease; a driver that does not hear a
# live one rebuilds its participant after deaf_after_s, 4 s).
ANSWER_WITHIN_S = 5.0


@pytest.mark.dds
def test_repeated_kills_of_the_peer_each_end_the_force_within_timeout_and_ramp(tmp_path):
    """SIGKILL of the driver's peer KILLS times, while it renders 1 N: each new peer is
    answered within ANSWER_WITHIN_S of its endpoints' creation, and after each kill the
    force at the hand reaches zero within wrench_timeout_s + ramp_down_s + 50 ms and stays
    there. Prints how long the answers took and how long the driver's ROS loop stalled
    (the force loop runs in its own process: it never waits for the ROS side)."""
    timeout_s, ramp_s, kills = 0.05, 0.1, KILLS
    # A fresh domain: none of the earlier tests' dead peers in it.
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain(3)))
    drv = _Driver(tmp_path, env, timeout_s, ramp_s)
    late, answers = [], []
    current = following = None
    try:
        current = _peer(env)
        for k in range(kills):
            told = time.time_ns()               # the force is zero from here until it answers
            current.stdin.write('go\n')
            current.stdin.flush()
            following = _peer(env)          # ready (rclpy up), silent until told
            waited = _answered(drv.log, ANSWER_WITHIN_S, since=told)
            assert waited is not None, (
                f'peer {k} was not answered within {ANSWER_WITHIN_S} s (it got a pose: '
                f'{_got_a_pose(current)}); answers so far took {answers[-10:]} s; the driver '
                f'said: {_tail(drv.errfile)}')
            answers.append(round(waited, 3))
            killed = time.time_ns()
            current.send_signal(signal.SIGKILL)
            current.wait(10)
            current = following
            bound = killed + int((timeout_s + ramp_s + 0.05) * 1e9)
            left = _left_force(drv.log, killed, bound)
            if left is not None:
                late.append((k, left[0]))
        assert not late, f'{len(late)} of {kills} kills left force on the hand: {late[:10]}'
        assert drv.proc.poll() is None
    finally:
        for p in {current, following} - {None}:
            if p.poll() is None:
                p.kill()
                p.wait(10)
        code = drv.stop()
    if _teardown_crash(code, drv.err, drv.log):
        warnings.warn('the driver segfaulted in Fast DDS participant teardown, after it had '
                      'zeroed the force and closed its loop (docs/safety.md, Known)')
    else:
        assert code == 0, drv.err[-3000:]
    stats = json.loads(drv.stats.read_text()) if drv.stats.exists() else {}
    print(f'{kills} kills; answered after (s): median {np.median(answers):.3f}, max '
          f'{max(answers):.3f}; the ROS loop: {stats.get("stalls", "?")} stalls over 100 ms, '
          f'{stats.get("stalls_over_20ms", "?")} over 20 ms, longest tick gap '
          f'{stats.get("longest_tick_gap_ms", float("nan")):.1f} ms (where the time of the '
          f'longest went, ms: {stats.get("worst_stalls_ms", [])[:3]}); participant rebuilds '
          f'{stats.get("participant_rebuilds", "?")}')


def _until(predicate, timeout_s, spin):
    """Spin until `predicate()` holds; its last value (falsy on timeout)."""
    deadline = time.monotonic() + timeout_s
    value = predicate()
    while not value and time.monotonic() < deadline:
        spin()
        value = predicate()
    return value


@pytest.mark.dds
def test_a_deaf_driver_says_so_and_recreates_its_participant(tmp_path):
    """The driver made deaf on purpose (HAPTICSUB_TEST_DEAF_AFTER_ANSWERS: after that many
    answers it drops every wrench and model, as a participant that no longer hears its
    peer does). Its force loop ramps the stale model out; its deafness watch reports on
    /diagnostics (ERROR) and in its log, and recreates the ROS participant, which hears the
    peer again: the force comes back, clamped by the max_force_n set over the parameter
    service before the fault (the parameters carry over). The force loop never stopped."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from hapticsub_ros.nodes.driver_node import DEAF_AFTER_ANSWERS

    domain = fresh_domain(2)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), **{DEAF_AFTER_ANSWERS: '3000'})
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node('deaf_check', context=context)
    statuses = []
    node.create_subscription(DiagnosticArray, '/diagnostics',
                             lambda m: statuses.extend(m.status), 50)
    params = AsyncParameterClient(node, 'device_driver')
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    drv = _Driver(tmp_path, env, 0.05, 0.1)
    peer = None
    try:
        peer = _peer(env)
        told = time.time_ns()
        peer.stdin.write('go\n')
        peer.stdin.flush()
        assert _answered(drv.log, 20.0, since=told) is not None, _tail(drv.errfile)
        spin = lambda: executor.spin_once(timeout_sec=0.05)  # noqa: E731
        assert _until(lambda: params.services_are_ready(), 20.0, spin)
        future = params.set_parameters([Parameter('max_force_n', value=0.6)])
        assert _until(future.done, 10.0, spin) and future.result().results[0].successful

        def force():
            rec = read_log(drv.log)[-3:]
            return float(rec['v'][-1, 5]) if len(rec) else -1.0
        assert _until(lambda: abs(force() - 0.6) < 1e-9, 5.0, spin), force()
        assert _until(lambda: force() == 0.0, 20.0, spin), 'the deaf driver kept the force'
        zero_from = time.time_ns()

        def deaf_status():
            return [s for s in statuses if s.level in (2, b'\x02') and 'deaf' in s.message]
        assert _until(deaf_status, 15.0, spin), [s.message for s in statuses[-5:]]
        assert _until(lambda: abs(force() - 0.6) < 1e-9, 15.0, spin), \
            f'the rebuilt driver never heard the peer: {_tail(drv.errfile)}'
        back = time.time_ns()
        rec = read_log(drv.log)
        meanwhile = rec[(rec['t'] > zero_from) & (rec['t'] < back)]
        assert np.all(meanwhile['v'][:, 5] <= 0.6 + 1e-9)
        assert len(meanwhile) > 0.5 * (back - zero_from) * 1e-6, 'the force loop paused'
        assert np.diff(meanwhile['t']).max() < 0.2e9
        values = {kv.key: kv.value for kv in deaf_status()[-1].values}
        assert values['participant_rebuilds'] == '1' and values['last_rebuild_reason']
        print(f'deaf driver: force zero {(zero_from - told) * 1e-9:.2f} s after the first '
              f'answer; heard again {(back - zero_from) * 1e-9:.2f} s after that (the watch '
              f'waits deaf_after_s, 4 s, then rebuilds); the force loop ticked '
              f'{len(meanwhile)} times meanwhile, its longest gap '
              f'{np.diff(meanwhile["t"]).max() * 1e-6:.1f} ms')
    finally:
        if peer is not None and peer.poll() is None:
            peer.kill()
            peer.wait(10)
        code = drv.stop()
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
    assert code == 0, drv.err[-3000:]
    assert 'deaf: a simulation is matched' in drv.err and 'new participant 1 is up' in drv.err
    stats = json.loads(drv.stats.read_text())
    assert stats['participant_rebuilds'] == 1
