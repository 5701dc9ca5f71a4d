"""The hand's force loop over DDS (issue 14): a delaying relay between the driver and the
simulation (two ROS domains), and 100 kills of the peer the driver listens to.

The force at the hand is read from the driver's force_log (written by the force loop's own
process every tick), not from a topic: a topic is published by the ROS process, which is
exactly what a killed peer can stall.
"""
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from ros_helpers import ROOT, executable, start, stop, wait_for

LOG = np.dtype([('t', '<i8'), ('v', '<f8', 6)])


def node(name, **params):
    argv = [executable(name), '--ros-args']
    for key, value in params.items():
        argv += ['-p', f'{key}:={value}']
    return argv


def read_log(path):
    """The force log's whole records so far."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return np.zeros(0, LOG)
    return np.frombuffer(raw[:len(raw) - len(raw) % LOG.itemsize], LOG)


class Relay:
    """Carries the driver's poses (domain A) to the simulation (domain B) and its wrenches
    and contact models back, each message `delay_s` later: a network with that one-way
    delay. Raw bytes, released by a 1 kHz timer in each domain."""

    def __init__(self, domain_a, domain_b, delay_s):
        import rclpy
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64MultiArray

        self.delay_ns = int(delay_s * 1e9)
        self.contexts, self.executors, self.nodes = [], [], []
        qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                         history=HistoryPolicy.KEEP_LAST, depth=1000)
        for side, domain in (('a', domain_a), ('b', domain_b)):
            ctx = rclpy.Context()
            rclpy.init(context=ctx, domain_id=domain)
            n = rclpy.create_node(f'relay_{side}', context=ctx)
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(n)
            self.contexts.append(ctx)
            self.executors.append(ex)
            self.nodes.append(n)
        a, b = self.nodes
        self.queues = {}
        self.routes = [('stylus/pose', PoseStamped, a, b),
                       ('tissue/wrench', WrenchStamped, b, a),
                       ('tissue/contact_model', Float64MultiArray, b, a)]
        for topic, kind, src, dst in self.routes:
            pub = dst.create_publisher(kind, topic, qos)
            queue = []
            self.queues[topic] = (queue, pub)
            src.create_subscription(
                kind, topic, lambda data, q=queue: q.append((time.monotonic_ns(), data)), qos,
                raw=True)
        for n in self.nodes:
            n.create_timer(0.001, self.release)
        self.running = True
        self.threads = [threading.Thread(target=self._spin, args=(ex,), daemon=True)
                        for ex in self.executors]
        for t in self.threads:
            t.start()

    def simulation_matched(self):
        """The simulation (domain B) takes the relayed poses and answers into the relay."""
        _, pose_pub = self.queues['stylus/pose']
        b = self.nodes[1]
        return pose_pub.get_subscription_count() > 0 and \
            b.count_publishers('tissue/contact_model') > 0 and \
            b.count_publishers('tissue/wrench') > 0

    def _spin(self, ex):
        while self.running:
            ex.spin_once(timeout_sec=0.01)

    def release(self):
        now = time.monotonic_ns()
        for queue, pub in self.queues.values():
            while queue and now - queue[0][0] >= self.delay_ns:
                pub.publish(queue.pop(0)[1])

    def close(self):
        import rclpy
        self.running = False
        for t in self.threads:
            t.join(5)
        for ex, n, ctx in zip(self.executors, self.nodes, self.contexts):
            ex.shutdown()
            n.destroy_node()
            rclpy.try_shutdown(context=ctx)


def run_pair(tmp_path, mode, delay_s, domain_a, domain_b):
    """A press through the relay; returns the force log and the simulation's stats."""
    log = tmp_path / f'{mode}.bin'
    env_a = dict(os.environ, ROS_DOMAIN_ID=str(domain_a))
    env_b = dict(os.environ, ROS_DOMAIN_ID=str(domain_b))
    relay = Relay(domain_a, domain_b, delay_s)
    sim = subprocess.Popen(node('simulation', run_duration_s=60.0), env=env_b,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True)
    # The relay's endpoints in domain A stand for the simulation: the driver would start
    # its script at once. So the simulation must be matched across the relay first.
    assert wait_for(relay.simulation_matched, timeout_s=90.0), 'simulation not matched'
    drv = subprocess.Popen(node('device_driver', force_model=mode, force_log=str(log),
                                ramp_s=0.5, hold_s=0.3, wait_timeout_s=60.0,
                                wrench_timeout_s=0.2),
                           env=env_a, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _out, err = drv.communicate(timeout=120)
        assert drv.returncode == 0, err[-3000:]
    finally:
        if drv.poll() is None:
            drv.kill()
        stop(sim)
        relay.close()
    return read_log(log)


def static_reference(positions):
    from hapticsub_ros.core.config import load_scene, load_tissue
    from hapticsub_ros.core.local_model import ForceCurve
    scene = load_scene('flat_patch')
    coarse = scene.build_mesh(load_tissue(scene.tissue))
    node_ = scene.contact_node
    curve = ForceCurve.of_node(coarse, node_)
    n = coarse.vertex_normals()[node_]
    depth = (coarse.node_rest[node_] - positions) @ n
    return np.array([curve.force(d) for d in depth]), depth


@pytest.mark.dds
def test_with_a_20_ms_network_local_tracks_the_force_and_echo_lags(tmp_path):
    """Driver and simulation in two domains joined by a relay that delays every message
    20 ms each way. `local` renders the static force at the device's position now (within
    2% of the peak here, the relay's own jitter included); `echo` renders it 40 ms late,
    several times further off, and higher on the way in than on the way out of the press."""
    base = int(os.environ['ROS_DOMAIN_ID'])
    errors = {}
    for mode in ('local', 'echo'):
        log = run_pair(tmp_path, mode, 0.02, base, base + 110)
        fz = log['v'][:, 5]
        ref, depth = static_reference(log['v'][:, :3])
        touching = depth > 0.002
        assert touching.sum() > 300, f'{mode}: the press never reached the tissue'
        assert fz[touching].max() > 0.5 * ref.max(), f'{mode}: no force came back'
        errors[mode] = float(np.sqrt(np.mean((fz - ref)[touching] ** 2))) / ref.max()
    print('RMS error / peak through a 20 ms relay:', errors)
    assert errors['local'] < 0.02, errors
    assert errors['echo'] > 3 * errors['local'], errors


@pytest.mark.dds
def test_a_hundred_kills_of_the_peer_each_end_the_force_within_timeout_and_ramp(tmp_path):
    """SIGKILL of the driver's peer 100 times, while it renders 1 N: each time the force at
    the hand reaches zero within wrench_timeout_s + ramp_down_s + 50 ms and stays there,
    although the driver's ROS process can stall inside Fast DDS after a kill (it reports
    that; the force loop runs in its own process)."""
    timeout_s, ramp_s, kills = 0.05, 0.1, 100
    log = tmp_path / 'force.bin'
    # The driver's output goes to a file: a pipe nobody reads during the kills fills up
    # (Fast DDS reports every dead peer) and would block the driver on a write.
    errfile = open(tmp_path / 'driver.err', 'w+')
    drv = subprocess.Popen(
        node('device_driver', scene="''", trajectory='press', depth=0.0, ramp_s=0.01,
             hold_s=100000.0, wait_subscribers=0, wait_timeout_s=0.0,
             wrench_timeout_s=timeout_s, ramp_down_s=ramp_s, force_log=str(log),
             passivity=False), stdout=errfile, stderr=errfile, text=True, env=dict(os.environ))
    peer_cmd = [sys.executable, os.path.join(ROOT, 'test', 'model_peer.py')]

    def peer():
        p = subprocess.Popen(peer_cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, text=True, env=dict(os.environ))
        assert p.stdout.readline().strip() == 'up'
        return p

    late = []
    current = following = None
    try:
        current = peer()
        for k in range(kills):
            current.stdin.write('go\n')
            current.stdin.flush()
            following = peer()          # ready (rclpy up), silent until told
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                recent = read_log(log)[-5:]
                if len(recent) and recent['v'][-1, 5] > 0.99:
                    break
                time.sleep(0.005)
            else:
                raise AssertionError(f'kill {k}: the peer\'s force never reached the hand '
                                     f'(driver running: {drv.poll() is None})')
            killed = time.time_ns()
            current.send_signal(signal.SIGKILL)
            current.wait(10)
            current = following
            bound = killed + int((timeout_s + ramp_s + 0.05) * 1e9)
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline and (read_log(log)['t'][-1:] < bound + 20e6).all():
                time.sleep(0.01)
            rec = read_log(log)
            after = rec[rec['t'] > bound]
            assert len(after), f'kill {k}: the force loop wrote nothing after the kill'
            if np.any(np.abs(after['v'][:, 3:]) > 0.0):
                zero = rec[(rec['t'] > killed) & (np.abs(rec['v'][:, 5]) == 0.0)]
                late.append((k, (zero['t'][0] - killed) * 1e-6 if len(zero) else None))
        assert not late, f'{len(late)} of {kills} kills left force on the hand: {late[:10]}'
        assert drv.poll() is None
    finally:
        for p in {current, following} - {None}:
            if p.poll() is None:
                p.kill()
                p.wait(10)
        code, _out, _err = stop(drv, timeout_s=60.0)
        errfile.seek(0)
        err = errfile.read()
        errfile.close()
    assert code == 0, err[-3000:]
    stalls = err.count('the ROS loop stalled for')
    print(f'{kills} kills, the ROS process stalled {stalls} times (the force never waited)')
