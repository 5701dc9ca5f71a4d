"""A network with a one-way delay between the device driver and the simulation, over DDS:
a relay joining two ROS domains (benchmarks/bench_delay.py, test/test_hand_dds.py).

The driver runs in domain A, the simulation in domain B; the relay carries the driver's poses
to B and the simulation's wrenches and force models back to A, each message `delay_s`
after it arrived (raw bytes, released by a 1 kHz timer per domain; the relay's own jitter,
a millisecond or two under load, comes on top).
"""
import os
import subprocess
import threading
import time

import numpy as np

from hapticsub_ros.nodes import transport
from hapticsub_ros.nodes.interface import FORCE_MODEL_TOPIC

BIN = os.path.dirname(__import__('sys').executable)


def wait_for(predicate, *, timeout_s=10.0, period_s=0.01):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())


def node(name, **params):
    argv = [os.path.join(BIN, name), '--ros-args']
    for key, value in params.items():
        argv += ['-p', f'{key}:={value}']
    return argv


LOG = np.dtype([('t', '<i8'), ('v', '<f8', 6)])
GAP_S = 0.05   # a stream that paused this long, or a release this late, did not flow
ANSWER_LATE_S = 0.06   # an answer this much older than the two delays: the relay, or the
# simulation, was behind (idle, the relay's own Python work adds 30-40 ms at the median)
QUEUE = 50             # messages a relay reader holds: a backlog of 50 ms at most
KEPT_UP = 0.75         # a simulation that answered fewer of the poses was starved


def flowing(t, gaps, settle_s):
    """Mask of the times `t` [ns] outside every gap (from, to) [ns] and the `settle_s`
    after it: the part of a run where the streams flowed."""
    ok = np.ones(len(t), dtype=bool)
    for start, end in gaps:
        ok &= ~((t >= start) & (t <= end + settle_s * 1e9))
    return ok


def read_log(path):
    """The force log's whole records so far."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return np.zeros(0, LOG)
    return np.frombuffer(raw[:len(raw) - len(raw) % LOG.itemsize], LOG)


class Relay:
    """Carries the driver's poses (domain A) to the simulation (domain B) and its wrenches
    and force models back, each message `delay_s` later: a network with that one-way
    delay. Raw bytes, released by a 1 kHz timer in each domain.

    `answers` names the answer topics carried back (default both; a driver in `local`
    mode needs only the force model, in `echo` only the wrench: fewer streams keep a
    Python relay up with its messages on a loaded machine). A reader's queue holds
    QUEUE messages: a relay that falls behind drops the oldest (a lossy network), it
    does not let the delay grow."""

    def __init__(self, domain_a, domain_b, delay_s, *, loss=0.0, seed=0,
                 answers=('tissue/wrench', FORCE_MODEL_TOPIC)):
        import rclpy
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from rclpy.experimental import EventsExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from hapticsub_interfaces.msg import LocalForceModel

        self.delay_ns = int(delay_s * 1e9)
        self.loss = float(loss)
        self.rng = np.random.default_rng(seed)
        self.contexts, self.executors, self.nodes = [], [], []
        transport.configure()
        qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                         history=HistoryPolicy.KEEP_LAST, depth=QUEUE)
        for side, domain in (('a', domain_a), ('b', domain_b)):
            ctx = rclpy.Context()
            rclpy.init(context=ctx, domain_id=domain)
            n = rclpy.create_node(f'relay_{side}', context=ctx)
            # EventsExecutor: SingleThreadedExecutor's ~0.2 ms a callback could not keep
            # up with 2-3 streams at 1 kHz, and the backlog added 40-100 ms to the delay.
            ex = EventsExecutor(context=ctx)
            ex.add_node(n)
            self.contexts.append(ctx)
            self.executors.append(ex)
            self.nodes.append(n)
        a, b = self.nodes
        self.queues = {}
        self.last_arrival, self.max_gap_ns, self.max_late_ns = {}, {}, 0
        self.first_arrival = {}
        self.counts = {}       # messages taken, by topic
        # Pauses of a stream, or late releases, over GAP_S: (from, to) on the wall clock
        # [ns, time.time_ns, the force log's clock], to judge a run where it flowed.
        self.gaps = []
        # The age of each answer as the relay releases it to the driver: now minus the
        # stamp of the pose it answers [ns] (the driver stamps poses on the wall clock).
        self.ages = []
        from hapticsub_ros.nodes.convert import LocalModelBytes, read_wrench
        self.stamp_of = {
            FORCE_MODEL_TOPIC:
                lambda data: (LocalModelBytes.parse(data) or ([0, 0], 0))[0][:2],
            'tissue/wrench': lambda data: (read_wrench(data) or (0, 0))[:2]}
        self.routes = [('stylus/pose', PoseStamped, a, b),
                       ('tissue/wrench', WrenchStamped, b, a),
                       (FORCE_MODEL_TOPIC, LocalForceModel, b, a)]
        self.answers = [t for t in (FORCE_MODEL_TOPIC, 'tissue/wrench') if t in answers]
        for topic, kind, src, dst in self.routes:
            # Every publisher exists (the driver waits until it sees them matched); only
            # the carried topics are read.
            pub = dst.create_publisher(kind, topic, qos)
            queue = []
            self.queues[topic] = (queue, pub)
            if topic == 'stylus/pose' or topic in self.answers:
                src.create_subscription(
                    kind, topic, lambda data, q=queue, t=topic: self._take(t, q, data), qos,
                    raw=True)
        for n in self.nodes:
            n.create_timer(0.001, self.release)
        self.running = True
        self.threads = [threading.Thread(target=self._spin, args=(ex,), daemon=True)
                        for ex in self.executors]
        for t in self.threads:
            t.start()

    def _take(self, topic, queue, data):
        now = time.monotonic_ns()
        self.counts[topic] = self.counts.get(topic, 0) + 1
        last = self.last_arrival.get(topic)
        self.first_arrival.setdefault(topic, now)
        if last is not None:
            self.max_gap_ns[topic] = max(self.max_gap_ns.get(topic, 0), now - last)
            if now - last > GAP_S * 1e9:
                wall = time.time_ns()
                self.gaps.append((wall - (now - last), wall))
        self.last_arrival[topic] = now
        if self.loss and self.rng.random() < self.loss:
            return
        queue.append((now, data))

    def disturbed(self, limit_s=0.1):
        """True when a stream paused, or the relay released late, by more than `limit_s`
        during the run: a process was starved or stalled (the measurement is then of the
        machine, not of the force model)."""
        worst = max([self.max_late_ns, *self.max_gap_ns.values()], default=0)
        # The first answer must follow the first pose within the round trip: a simulation
        # that was starved at the start leaves the first part of the press unanswered.
        first, answer = self.first_arrival, self.answers[0]
        if 'stylus/pose' in first and answer in first:
            worst = max(worst, first[answer] - first['stylus/pose'] - self.delay_ns)
        else:
            worst = max(worst, 10 ** 10)
        if self.ages:     # answers that came later than the round trip's two delays
            worst = max(worst, max(self.ages) - 2 * self.delay_ns)
        return worst > limit_s * 1e9 or self.answered() < KEPT_UP

    def answered(self):
        """The share of the relayed poses the simulation answered: below 1 when it could
        not keep up (its pose queue dropped the oldest)."""
        poses = self.counts.get('stylus/pose', 0)
        return self.counts.get(self.answers[0], 0) / poses if poses else 0.0

    def stats(self):
        ages = np.array(self.ages or [0]) * 1e-6
        return {'max_gap_ms': {k: v * 1e-6 for k, v in self.max_gap_ns.items()},
                'max_release_late_ms': self.max_late_ns * 1e-6, 'gaps': list(self.gaps),
                'counts': dict(self.counts), 'answered': self.answered(),
                'model_age_ms': {'p50': float(np.percentile(ages, 50)),
                                 'p99': float(np.percentile(ages, 99)),
                                 'max': float(ages.max())}}

    def simulation_matched(self):
        """The simulation (domain B) takes the relayed poses and answers into the relay."""
        _, pose_pub = self.queues['stylus/pose']
        b = self.nodes[1]
        return pose_pub.get_subscription_count() > 0 and \
            b.count_publishers(FORCE_MODEL_TOPIC) > 0 and \
            b.count_publishers('tissue/wrench') > 0

    def _spin(self, ex):
        while self.running:
            ex.spin_once(timeout_sec=0.01)

    def release(self):
        now = time.monotonic_ns()
        for topic, (queue, pub) in self.queues.items():
            while queue and now - queue[0][0] >= self.delay_ns:
                late = now - queue[0][0] - self.delay_ns
                self.max_late_ns = max(self.max_late_ns, late)
                if late > GAP_S * 1e9:
                    wall = time.time_ns()
                    self.gaps.append((wall - late, wall))
                data = queue.pop(0)[1]
                if topic in self.stamp_of:
                    self._age(topic, data)
                pub.publish(data)

    def _age(self, topic, data):
        """Note the age of an answer released now; one older than the round trip's two
        delays and ANSWER_LATE_S answers a machine that was behind: from its pose's stamp to
        now, the streams did not flow."""
        sec, nanosec = self.stamp_of[topic](data)
        if not sec:
            return
        stamp = int(sec) * 1_000_000_000 + int(nanosec)
        wall = time.time_ns()
        age = wall - stamp
        self.ages.append(age)
        if age > 2 * self.delay_ns + ANSWER_LATE_S * 1e9:
            self.gaps.append((stamp, wall))

    def close(self):
        import rclpy
        self.running = False
        for t in self.threads:
            t.join(5)
        for ex, n, ctx in zip(self.executors, self.nodes, self.contexts):
            ex.shutdown()
            n.destroy_node()
            rclpy.try_shutdown(context=ctx)


def run_pair(folder, mode, delay_s, domain_a, domain_b, *, trajectory='press', loss=0.0,
             passivity=True):
    """A press (or sweep) through the relay; returns the driver's force log (records of
    t [ns], position [m], commanded force [N]) and what disturbed the run (a stream that
    paused or a relay that released late by over 100 ms, a driver that reported a stall)."""
    import pathlib
    log = pathlib.Path(folder) / f'{mode}_{trajectory}_{delay_s * 1e3:g}ms.bin'
    log.unlink(missing_ok=True)   # the driver appends: a repeated run starts afresh
    env_a = dict(os.environ, ROS_DOMAIN_ID=str(domain_a))
    env_b = dict(os.environ, ROS_DOMAIN_ID=str(domain_b))
    relay = Relay(domain_a, domain_b, delay_s, loss=loss,
                  answers=(FORCE_MODEL_TOPIC,) if mode == 'local' else ('tissue/wrench',))
    sim = subprocess.Popen(node('simulation', run_duration_s=60.0), env=env_b,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True)
    # The relay's endpoints in domain A stand for the simulation: the driver would start
    # its script at once. So the simulation must be matched across the relay first.
    assert wait_for(relay.simulation_matched, timeout_s=90.0), 'simulation not matched'
    drv = subprocess.Popen(node('device_driver', force_model=mode, force_log=str(log),
                                trajectory=trajectory, ramp_s=0.5, hold_s=0.3 if trajectory ==
                                'press' else 1.0, wait_timeout_s=60.0, wrench_timeout_s=0.2,
                                passivity=passivity),
                           env=env_a, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _out, err = drv.communicate(timeout=120)
        assert drv.returncode == 0, err[-3000:]
    finally:
        if drv.poll() is None:
            drv.kill()
        sim.send_signal(2)
        sim.wait(30)
        relay.close()
    return read_log(log), {'driver_stalled': 'the ROS loop stalled' in err,
                           'disturbed': relay.disturbed() or 'the ROS loop stalled' in err,
                           **relay.stats(), 'driver_err': err[-2000:]}


def static_reference(positions):
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    from hapticsub_ros.core.sim.force_curve import ForceCurve
    scene = load_scene('flat_patch')
    coarse = scene.build_mesh(load_tissue(scene.tissue))
    node_ = scene.contact_node
    curve = ForceCurve.of_node(coarse, node_)
    n = coarse.vertex_normals()[node_]
    depth = (coarse.node_rest[node_] - positions) @ n
    return np.array([curve.force(d) for d in depth]), depth


