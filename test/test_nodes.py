"""The real nodes as processes over DDS (domain-isolated by conftest.py)."""
import os
import signal
import subprocess
import time

import numpy as np
import pytest
import yaml

from ros_helpers import PACKAGE_DIR, executable, start, stop, wait_for

pytestmark = [pytest.mark.dds, pytest.mark.slow]


def node(name, **params):
    argv = [executable(name), '--ros-args']
    for key, value in params.items():
        argv += ['-p', f'{key}:={value}']
    return argv


class Listener:
    """A test node recording the package's topics (best effort where the publishers are)."""

    def __init__(self, context, namespace=None):
        import rclpy
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        self.node = rclpy.create_node('listener', context=context, namespace=namespace)
        self.poses, self.wrenches, self.commands = [], [], []
        # Best effort (to match the publishers) with a deep queue, so that the listener loses
        # nothing while the test does other work.
        qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                         history=HistoryPolicy.KEEP_LAST, depth=5000)
        self.subs = {
            'stylus/pose': self.node.create_subscription(
                PoseStamped, 'stylus/pose', self._pose, qos),
            'tissue/wrench': self.node.create_subscription(
                WrenchStamped, 'tissue/wrench', self._wrench, qos),
            'stylus/force_command': self.node.create_subscription(
                WrenchStamped, 'stylus/force_command', self._command, qos)}
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def _pose(self, m):
        p = m.pose.position
        self.poses.append((m.header.stamp.sec, m.header.stamp.nanosec,
                           np.array([p.x, p.y, p.z])))

    def _wrench(self, m):
        f = m.wrench.force
        self.wrenches.append((m.header.stamp.sec, m.header.stamp.nanosec,
                              np.array([f.x, f.y, f.z])))

    def _command(self, m):
        f = m.wrench.force
        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        self.commands.append((stamp * 1e-9, np.linalg.norm([f.x, f.y, f.z])))

    def spin(self, seconds=0.0):
        deadline = time.monotonic() + seconds
        while True:
            self.executor.spin_once(timeout_sec=0.005)
            for _ in range(500):  # drain what is queued
                self.executor.spin_once(timeout_sec=0.0)
            if time.monotonic() >= deadline:
                return

    def wait_matched(self, topic, timeout_s=60.0):
        """Wait until this listener's own subscription has matched a publisher: a driver's
        wait_subscribers counts matches from the publisher's side only, and the two sides of
        one match can be seconds apart on a loaded host."""
        assert self.spin_until(lambda: self.subs[topic].get_publisher_count() > 0, timeout_s), \
            f'no publisher matched {topic}'

    def spin_until(self, predicate, timeout_s):
        return wait_for(predicate, timeout_s=timeout_s, spin=lambda: self.spin())

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


def wait_ready(proc, timeout_s=90.0):
    """Wait until the simulation logged 'ready' (its stdout is a pipe we read line by line)."""
    deadline = time.monotonic() + timeout_s
    lines = []
    while time.monotonic() < deadline:
        line = proc.stderr.readline() if proc.poll() is None else ''
        if not line and proc.poll() is not None:
            break
        lines.append(line)
        if 'ready:' in line:
            return lines
    raise AssertionError(f'simulation not ready: {"".join(lines)}')


@pytest.fixture(scope='module')
def press_session(tmp_path_factory):
    """One scripted press on the default scene, sim and driver as processes; the
    simulation records its session bag."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    listener = Listener(context)
    folder = tmp_path_factory.mktemp('rec')
    bag = folder / 'session'
    # A deep pose queue: a loaded machine delays steps but loses no pose to the queue.
    sim = start(node('simulation', record_bag=str(bag), pose_queue_depth=5000))
    drv = None
    graph = {}

    def running():
        if listener.poses:  # the graph while both nodes are up
            graph.update(dict(listener.node.get_topic_names_and_types()))
        return drv.poll() is not None
    try:
        wait_ready(sim)
        listener.wait_matched('tissue/wrench')
        drv = start(node('device_driver', wait_subscribers=2, ramp_s=0.6, hold_s=0.4,
                         stats_file=str(folder / 'driver.json')))
        assert listener.spin_until(running, 60.0), 'driver did not end'
        listener.spin(0.3)
    finally:
        codes = {'device_driver': stop(drv) if drv else None, 'simulation': stop(sim)}
        listener.close()
        rclpy.try_shutdown(context=context)
    import json
    listener.driver = json.loads((folder / 'driver.json').read_text())
    return listener, graph, codes, bag


def test_topics_appear_with_the_contract_types(press_session):
    _listener, graph, _codes, _bag = press_session
    expected = {'/stylus/pose': 'geometry_msgs/msg/PoseStamped',
                '/stylus/buttons': 'sensor_msgs/msg/Joy',
                '/tissue/wrench': 'geometry_msgs/msg/WrenchStamped',
                '/tissue/mesh': 'visualization_msgs/msg/Marker',
                '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
    for topic, msgtype in expected.items():
        assert graph.get(topic) == [msgtype], (topic, graph.get(topic))


def test_every_node_exits_zero(press_session):
    _listener, _graph, codes, _bag = press_session
    for name, (code, _out, err) in codes.items():
        assert code == 0, f'{name}: {err[-2000:]}'


def test_each_wrench_carries_the_stamp_of_a_pose(press_session):
    """Every wrench answers a pose the simulation stepped on (its bag), and the whole press
    was played: counts are relative to what the driver sent (a loaded machine runs the
    1 kHz timer slower; that is no failure of the stamps)."""
    from hapticsub_ros.recording.bags import read_frames
    listener, _graph, _codes, bag = press_session
    frames = read_frames(str(bag))
    stepped = {int(t) for t in frames['stamp_ns']}
    assert all(s * 1_000_000_000 + n in stepped for s, n, _ in listener.wrenches)
    assert len(listener.wrenches) >= 0.9 * listener.driver['poses']
    assert frames['depth'].max() == pytest.approx(0.015, rel=0.01)  # the full press ...
    assert frames['contact'][-1] == -1                              # ... and its release


def test_press_wrenches_are_what_the_offline_core_computes(press_session):
    """Every wrench on the wire equals the offline core's force for the pose it answers,
    the core stepped on exactly the poses the simulation stepped on (its bag, in order): a
    pose or wrench lost on the way changes nothing here."""
    from hapticsub_ros.recording.bags import read_frames
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    from hapticsub_ros.core.sim.simulator import build_simulator

    listener, _graph, _codes, bag = press_session
    frames = read_frames(str(bag))
    sim = build_simulator(load_scene('flat_patch'), load_tissue('paper_default'))
    offline = {int(t): sim.step(p) for t, p in zip(frames['stamp_ns'], frames['stylus'])}
    peak = max(np.linalg.norm(f) for f in offline.values())
    errors = [np.linalg.norm(force - offline[s * 1_000_000_000 + n])
              for s, n, force in listener.wrenches]
    assert peak > 1.0 and len(errors) > 0.9 * len(offline)
    assert max(errors) < 1e-9 * peak
    assert sim.counters.subdivisions == 1 and sim.counters.coarsenings == 1
    # The press itself: the end of its hold at x/L = 0.5 (settled; the peak may overshoot
    # when a loaded driver sends fewer, larger steps) felt the coarse mesh's 1.279 N.
    held = np.flatnonzero(frames['depth'] >= frames['depth'].max() * (1 - 1e-9))
    assert np.linalg.norm(offline[int(frames['stamp_ns'][held[-1]])]) == \
        pytest.approx(1.279, rel=0.01)


def test_simulation_records_every_step_and_its_bag_replays(press_session):
    from hapticsub_ros.recording.bags import read_frames
    from hapticsub_ros.recording.session import replay
    listener, _graph, _codes, bag = press_session
    frames = read_frames(str(bag))
    assert len(frames['stamp_ns']) >= len(listener.wrenches)
    assert len(frames['stamp_ns']) >= 0.9 * listener.driver['poses']
    result = replay(str(bag))
    assert result['first_bad'] is None, result


FORCE_LOG = np.dtype([('t', '<i8'), ('v', '<f8', 6)])   # the driver's force_log records


def _force_records(log):
    """The force loop's log so far: time [ns, system clock], position [m], force [N]."""
    raw = log.read_bytes() if log.exists() else b''
    return np.frombuffer(raw[:len(raw) - len(raw) % FORCE_LOG.itemsize], FORCE_LOG)


def test_killing_the_simulation_ramps_the_commanded_force_to_zero(ros_context, tmp_path):
    """SIGKILL of the real simulation while it presses: the force at the hand (the force
    loop's own log, every tick) is zero from timeout + ramp + 50 ms on, also when the
    driver's ROS process stalls inside Fast DDS after the kill (docs/safety.md; the loop
    runs in a process of its own). test_hand_dds.py repeats this 100 times."""
    timeout_s, ramp_s = 0.05, 0.1
    log = tmp_path / 'force.bin'

    def records():
        return _force_records(log)

    listener = Listener(ros_context)
    sim = start(node('simulation'))
    wait_ready(sim)
    drv = start(node('device_driver', wait_subscribers=2, ramp_s=0.3, hold_s=30.0,
                     wrench_timeout_s=timeout_s, ramp_down_s=ramp_s, force_log=str(log)))
    try:
        assert wait_for(lambda: len(records()) and records()['v'][-1, 5] > 0.5,
                        timeout_s=60.0)
        killed = time.time_ns()  # the force loop stamps its log with the same clock
        sim.send_signal(signal.SIGKILL)
        sim.wait(10)
        bound = killed + int((timeout_s + ramp_s + 0.05) * 1e9)
        assert wait_for(lambda: records()['t'][-1] > bound + 100_000_000, timeout_s=30.0)
        rec = records()
        after = rec[rec['t'] > bound]
        assert np.all(after['v'][:, 3:] == 0.0), after['v'][:5]
        # From the last wrench's staleness on, the force only falls.
        falling = rec[rec['t'] > killed + int((timeout_s + 0.01) * 1e9)]['v'][:, 5]
        assert np.all(np.diff(falling) <= 1e-12)
        assert drv.poll() is None  # the driver itself keeps running, force zero
    finally:
        code, _out, err = stop(drv, timeout_s=60.0)
        stop(sim)
        listener.close()
    assert code == 0, err


def test_bad_tissue_file_ends_the_simulation_before_any_topic(tmp_path, ros_context):
    import rclpy
    bad = tmp_path / 'bad_tissue.yaml'
    bad.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'tissue': {
        'name': 'bad', 'home_stiffness': -1.0, 'mesh_stiffness': 1.0, 'node_mass': 1e-3,
        'damping': 0.1}}}}))
    watcher = rclpy.create_node('watcher', context=ros_context)
    proc = start(node('simulation', tissue=str(bad)))
    seen = []
    deadline = time.monotonic() + 60
    while proc.poll() is None and time.monotonic() < deadline:
        seen += [t for t, _ in watcher.get_topic_names_and_types() if t.startswith('/tissue')]
        time.sleep(0.02)
    code, _out, err = stop(proc)
    watcher.destroy_node()
    assert code != 0
    assert str(bad) in err and "'tissue.home_stiffness'" in err
    assert not seen


def test_bad_scene_file_names_file_and_key(tmp_path):
    bad = tmp_path / 'bad_scene.yaml'
    bad.write_text('scene:\n  geometry: {type: flat_patch}\n  tissue: paper_default\n'
                   '  rings: 12\n')
    result = subprocess.run(node('simulation', scene=str(bad)), capture_output=True,
                            text=True, timeout=120)
    assert result.returncode != 0
    assert str(bad) in result.stderr and "'scene.rings'" in result.stderr


def test_a_ring_count_without_node_factors_is_warned_about():
    sim = start(node('simulation', rings=1))
    try:
        lines = wait_ready(sim)
    finally:
        stop(sim)
    assert any('has no node factors for 1 rings (it has them for [2])' in line
               for line in lines), ''.join(lines)


def test_bad_pose_queue_depth_is_named():
    result = subprocess.run(node('simulation', pose_queue_depth=0), capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 1
    assert "parameter 'pose_queue_depth' must be in [1, 100000], got 0" in result.stderr


def test_bad_bag_pace_is_named():
    bag = os.path.join(PACKAGE_DIR, 'bags', 'press_flat_patch')
    result = subprocess.run(node('device_driver', backend='bag', bag_path=bag,
                                 bag_pace='fast'), capture_output=True, text=True, timeout=120)
    assert result.returncode == 1
    assert "parameter 'bag_pace' must be one of sequence, clock, got 'fast'" in result.stderr


def test_two_pairs_in_different_namespaces_do_not_see_each_other(ros_context):
    """Two device/tissue pairs on one domain, namespaced /left and /right."""
    left = Listener(ros_context, namespace='left')
    right = Listener(ros_context, namespace='right')
    procs = []
    for ns, tissue in (('left', 'paper_default'), ('right', 'stiff_muscle')):
        sim = start(node('simulation', tissue=tissue) + ['-r', f'__ns:=/{ns}'])
        procs.append(sim)
    drivers = []

    # stiff_muscle is far stiffer: a cross-talk would mix the two stiffnesses. Force over
    # depth of the pose each wrench answers (the press is at the origin, along -z), so
    # that a starved driver skipping part of its script changes nothing.
    def pressed(listener):
        depth = {(s, n): -p[2] for s, n, p in listener.poses}
        return [np.linalg.norm(f) / depth[(s, n)] for s, n, f in listener.wrenches
                if depth.get((s, n), 0.0) > 0.003]

    def both_pressed():
        left.spin()
        right.spin()
        return min(len(pressed(left)), len(pressed(right))) >= 50 or any(
            d.poll() is not None for d in drivers)
    try:
        for sim in procs:
            wait_ready(sim)
        left.wait_matched('tissue/wrench')
        right.wait_matched('tissue/wrench')
        # The drivers hold the press until both listeners have what they need: a driver
        # counts the simulation's and the listener's pose subscriptions before it starts,
        # but the listener's own match of the simulation's wrench publisher (or of the
        # driver's pose publisher) can lag by seconds on a loaded host.
        drivers += [start(node('device_driver', wait_subscribers=2, ramp_s=0.4, hold_s=120.0)
                          + ['-r', f'__ns:=/{ns}']) for ns in ('left', 'right')]
        wait_for(both_pressed, timeout_s=90)
        assert all(d.poll() is None for d in drivers)
    finally:
        codes = [stop(p)[0] for p in drivers + procs]
        left.close()
        right.close()
    assert codes == [0, 0, 0, 0]
    counts = {name: (len(lr.poses), len(lr.wrenches), len(pressed(lr)))
              for name, lr in (('left', left), ('right', right))}
    assert min(c[2] for c in counts.values()) >= 50, counts
    assert np.median(pressed(right)) > 4 * np.median(pressed(left)) > 0, counts
    left_stamps = {(s, n) for s, n, _ in left.poses}
    right_stamps = {(s, n) for s, n, _ in right.poses}
    # The listeners may drop samples (best effort: a starved listener lost 38% of the poses
    # in a loaded run, and kept the wrenches), but never see the other pair's stamps; at
    # least 50 wrenches each answer a pose the listener saw (`pressed` above).
    for wrenches, other in ((left.wrenches, right_stamps), (right.wrenches, left_stamps)):
        assert not any((s, n) in other for s, n, _ in wrenches)


def _netns_available():
    if os.geteuid() != 0:
        return 'network namespaces need root'
    probe = f'hs_probe_{os.getpid()}'
    try:
        subprocess.run(['ip', 'netns', 'add', probe], check=True, capture_output=True)
        subprocess.run(['ip', 'netns', 'del', probe], check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError) as exc:
        return f'cannot make network namespaces here: {exc}'
    return ''


@pytest.fixture
def lab_network():
    """Two namespaces joined by a veth pair: 10.203.x.1 (simulation) and .2 (driver)."""
    reason = _netns_available()
    if reason:
        pytest.skip(reason)
    tag = f'{os.getpid() % 10000}'
    a, b = f'hs_sim_{tag}', f'hs_dev_{tag}'
    net = f'10.203.{os.getpid() % 250}'
    cmds = [['ip', 'netns', 'add', a], ['ip', 'netns', 'add', b],
            ['ip', 'link', 'add', f'hsa{tag}', 'type', 'veth', 'peer', 'name', f'hsb{tag}'],
            ['ip', 'link', 'set', f'hsa{tag}', 'netns', a],
            ['ip', 'link', 'set', f'hsb{tag}', 'netns', b]]
    for ns, dev, ip in ((a, f'hsa{tag}', f'{net}.1'), (b, f'hsb{tag}', f'{net}.2')):
        cmds += [['ip', '-n', ns, 'addr', 'add', f'{ip}/24', 'dev', dev],
                 ['ip', '-n', ns, 'link', 'set', dev, 'up', 'multicast', 'on'],
                 ['ip', '-n', ns, 'link', 'set', 'lo', 'up'],
                 ['ip', '-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', dev]]
    try:
        for cmd in cmds:
            subprocess.run(cmd, check=True, capture_output=True)
        yield (a, f'{net}.1'), (b, f'{net}.2')
    finally:
        for ns in (a, b):
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True)


def test_press_across_a_lab_network_of_two_hosts(lab_network, tmp_path):
    (ns_sim, ip_sim), (ns_dev, ip_dev) = lab_network
    from hapticsub_ros.nodes import transport
    # The range a lab sets, not the harness's localhost profile; the nodes' own transport
    # (UDPv4, no shared memory) makes the traffic use the veth.
    env = dict(transport.undo(os.environ), ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET')
    stats = tmp_path / 'driver.json'

    def in_ns(ns, peer, argv):
        return subprocess.Popen(['ip', 'netns', 'exec', ns] + argv,
                                env=dict(env, ROS_STATIC_PEERS=peer), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)

    sim = in_ns(ns_sim, ip_dev, node('simulation', stats_file=str(tmp_path / 'sim.json'),
                                     pose_queue_depth=5000))
    wait_ready(sim)
    drv = in_ns(ns_dev, ip_sim, node('device_driver', ramp_s=0.5, hold_s=0.3,
                                     wait_timeout_s=30.0, stats_file=str(stats)))
    try:
        drv.wait(90)
    finally:
        code_drv = stop(drv)[0]
        code_sim, _out, err_sim = stop(sim)
    assert code_drv == 0 and code_sim == 0, err_sim[-2000:]
    import json
    data = json.loads(stats.read_text())
    steps = json.loads((tmp_path / 'sim.json').read_text())['steps']
    # What was sent, stepped and answered, relative to each other (a loaded machine sends
    # fewer poses in the script's time; none of them may be lost on the way).
    assert data['wrenches'] <= steps <= data['poses']
    assert data['answered'] == data['wrenches'] == len(data['round_trip_us'])
    assert data['wrenches'] >= 0.9 * data['poses'] > 0
    # The default press holds x/L = 0.5: the coarse static force there is 1.279 N.
    assert data['peak_wrench_n'] == pytest.approx(1.279, rel=0.02)


def test_bringup_stops_every_node_on_ctrl_c(ros_context):
    from test_executables import wait_in_graph
    proc = subprocess.Popen([executable('hapticsub'), 'bringup'], env=dict(os.environ),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # Both nodes in the graph, not a fixed sleep: under load the driver may still be
        # importing half a second after the simulation is ready.
        assert wait_in_graph(ros_context, ['simulation', 'device_driver'])
    finally:
        proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    text = out
    assert "[bringup] stopped: {'device_driver': 0, 'simulation': 0}" in text, text[-3000:]
    assert proc.returncode == 0  # Ctrl-C is the normal way to end a bring-up
    assert_clean_output(text)


def assert_clean_output(text):
    """A clean stop: no node printed a traceback or a FATAL line (an exception inside an
    executor's callback)."""
    bad = [line for line in text.splitlines() if 'Traceback' in line or 'FATAL' in line]
    assert not bad, text[-4000:]


@pytest.mark.slow
def test_the_demo_runs_and_stops_every_node_cleanly(demo_run):
    """The README's main job end to end: exit 0, its summary written, and no node printed a
    traceback or a FATAL line while it stopped them (Ctrl-C to the simulation at the end)."""
    result, out = demo_run
    text = result.stdout + result.stderr
    assert result.returncode == 0, text[-4000:]
    assert (out / 'summary.md').exists()
    assert_clean_output(text)


def test_bringup_stops_all_when_one_node_fails(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('scene:\n  geometry: {type: flat_patch}\n  tissue: paper_default\n'
                   '  integrator: euler\n')
    result = subprocess.run([executable('hapticsub'), 'bringup', '--scene', str(bad)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert "'scene.integrator'" in result.stdout + result.stderr


class PoseRig:
    """A test node that sends stylus poses to a simulation it started and collects its
    wrenches, with both directions matched before use."""

    def __init__(self, context, name, stats_file, *, args=(), **sim_params):
        import rclpy
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, \
            qos_profile_sensor_data
        self.node = rclpy.create_node(name, context=context)
        self.pub = self.node.create_publisher(PoseStamped, 'stylus/pose',
                                              qos_profile_sensor_data)
        self.wrenches = []
        # Best effort like the publisher, with a deep queue: a loaded test process that
        # spins late still gets what arrived (depth 5 lost a quarter of them under load).
        deep = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                          history=HistoryPolicy.KEEP_LAST, depth=5000)
        self.node.create_subscription(WrenchStamped, 'tissue/wrench', self.wrenches.append,
                                      deep)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.sim = start(node('simulation', stats_file=str(stats_file), **sim_params) +
                         list(args))
        wait_ready(self.sim)

    def spin(self):
        self.executor.spin_once(timeout_sec=0.01)

    def wait_matched(self):
        assert wait_for(lambda: self.pub.get_subscription_count() > 0, timeout_s=30,
                        spin=self.spin)
        assert wait_for(lambda: self.node.count_publishers('tissue/wrench') > 0,
                        timeout_s=30, spin=self.spin)

    def close(self):
        """Stop the simulation; (exit code, stderr)."""
        code, _out, err = stop(self.sim)
        self.executor.shutdown()
        self.node.destroy_node()
        return code, err


def test_bad_poses_over_dds_are_dropped_and_nothing_non_finite_is_published(ros_context,
                                                                          tmp_path):
    """NaN, infinite, jumping, reordered and malformed poses sent to a running simulation."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped

    stats = tmp_path / 'sim.json'
    rig = PoseRig(ros_context, 'bad_pose_sender', stats, pose_queue_depth=1000)
    pub, wrenches, spin = rig.pub, rig.wrenches, rig.spin
    try:
        rig.wait_matched()
        # Until one is answered, good poses (sec = 99): under load the first poses can be
        # lost, and the first pose the simulation gets is its anchor. Those answers are
        # set aside; the checks below are on the poses of sec = 100.
        warm = PoseStamped()
        warm.header.stamp = Time(sec=99, nanosec=0)
        warm.pose.position.z = 0.001
        for n in range(3000):
            if wrenches:
                break
            warm.header.stamp = Time(sec=99, nanosec=n)
            pub.publish(warm)
            time.sleep(0.002)
            spin()
        assert wrenches, 'the simulation answered no pose'
        good = [(0.0, 0.0, 0.001 - 0.0001 * k) for k in range(60)]
        bad = [(float('nan'), 0.0, 0.0), (0.0, float('inf'), 0.0), (0.0, 0.0, -5.0),
               (1e308, -1e308, 0.0)]
        stamp = 1
        sent_good = set()
        for k, p in enumerate(good):
            for q in ([p] + ([bad[k % len(bad)]] if k % 3 == 0 else [])):
                msg = PoseStamped()
                msg.header.stamp = Time(sec=100, nanosec=stamp)
                msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = q
                pub.publish(msg)
                if q is p:
                    sent_good.add(stamp)
                stamp += 1
                time.sleep(0.002)
                spin()
            if k == 30:  # a reordered (older) stamp
                msg.header.stamp = Time(sec=100, nanosec=1)
                pub.publish(msg)
            if k in (10, 40):  # bytes that are no PoseStamped at all (a broken peer)
                pub.publish(b'\x00\x07' + bytes(range(40)))
                pub.publish(b'\x00\x01\x00\x00\xff\xff')
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            spin()
    finally:
        code, err = rig.close()
    assert code == 0, err
    import json
    data = json.loads(stats.read_text())
    # 60 good poses were sent; best effort may lose some on either way under load (a
    # quarter of the answers were lost once with a shallow queue): what matters here is
    # that what arrives is finite and answers good poses only.
    wrenches = [w for w in wrenches if w.header.stamp.sec == 100]
    assert data['steps'] > 30 and len(wrenches) > 30
    for w in wrenches:
        f = w.wrench.force
        assert all(np.isfinite([f.x, f.y, f.z]))
        assert w.header.stamp.nanosec in sent_good  # no answer to a bad pose
    assert 1 <= data['malformed_poses'] <= 4  # best effort: may lose one


def test_live_bag_replay_through_the_nodes_reproduces_the_recorded_forces(ros_context,
                                                                        tmp_path):
    """device_driver's bag backend replays a regression session into a live simulation.

    The driver plays every recorded pose in order (bag_pace sequence); the simulation records
    the poses it stepped on. Two checks that do not depend on timing: the live forces are
    what the core computes offline on exactly the poses the simulation received, and that
    sequence is the recorded one, at most missing what the best-effort link dropped (then
    the forces equal the recorded ones exactly until the first drop and stay close after)."""
    from hapticsub_ros.recording.bags import read_frames
    from hapticsub_ros.recording.session import replay
    bag = os.path.join(PACKAGE_DIR, 'bags', 'press_flat_patch')
    original = read_frames(bag)
    live_bag = tmp_path / 'live'
    listener = Listener(ros_context)
    sim = start(node('simulation', record_bag=str(live_bag), pose_queue_depth=2000))
    wait_ready(sim)
    drv = start(node('device_driver', backend='bag', bag_path=bag, bag_rate=1.0,
                     wait_subscribers=2))
    try:
        assert listener.spin_until(lambda: drv.poll() is not None, 60.0)
        listener.spin(0.3)
    finally:
        codes = [stop(drv)[0], stop(sim)[0]]
    listener.close()
    assert codes == [0, 0]
    # 1. The node is the core: its bag replays through this build exactly.
    result = replay(str(live_bag))
    assert result['first_bad'] is None, result
    # 2. It stepped on the recorded sequence, in order (a subsequence when a pose was lost).
    live = read_frames(str(live_bag))
    n_live, n_rec = len(live['stylus']), len(original['stylus'])
    # Most poses arrive: best effort lost up to 13% with both cores busy (a loaded CI run);
    # the checks below hold on whatever arrived.
    assert n_live > 0.5 * n_rec
    k, matched = 0, []
    for p in live['stylus']:
        while k < n_rec and not np.array_equal(original['stylus'][k], p):
            k += 1
        assert k < n_rec, 'a live pose that is not next in the recording'
        matched.append(k)
        k += 1
    matched = np.array(matched)
    # A step is 'settled' 100 steps (0.1 s, some 20 damping times m/D) after the last
    # pose the simulation did not get (its queue keeps the newest 5 when it falls behind).
    jump = np.r_[matched[0] > 0, np.diff(matched) > 1]  # a pose was lost before step i
    last_jump = np.maximum.accumulate(np.where(jump, np.arange(n_live), -n_live))
    settled = np.arange(n_live) - last_jump >= 100
    unbroken = int(np.argmax(jump)) if jump.any() else n_live
    peak = np.linalg.norm(original['force'], axis=1).max()
    np.testing.assert_allclose(live['force'][:unbroken], original['force'][:unbroken],
                               rtol=0, atol=1e-9 * peak)
    errors = np.linalg.norm(live['force'] - original['force'][matched], axis=1) / peak
    assert settled.mean() > 0.5
    assert np.median(errors) < 1e-3 and errors[settled].max() < 1e-4


def _send_poses(pub, spin, tips, stamps_ns, *, period_s=0.001):
    """Publish PoseStamped tips with the given stamps (the test's own clock: what the
    simulation sees does not depend on how fast this machine runs the loop)."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped
    for tip, stamp in zip(tips, stamps_ns):
        msg = PoseStamped()
        msg.header.stamp = Time(sec=int(stamp // 1_000_000_000),
                                nanosec=int(stamp % 1_000_000_000))
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, tip)
        msg.pose.orientation.w = 1.0
        pub.publish(msg)
        time.sleep(period_s)
        spin()


def _stamped_tester(context, name):
    """A test node with a best-effort stylus/pose publisher and a tissue/wrench subscription
    filling {stamp ns: force (3,)}: (node, publisher, that dict, executor, spin)."""
    import rclpy
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    tester = rclpy.create_node(name, context=context)
    qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                     history=HistoryPolicy.KEEP_LAST, depth=5000)
    pub = tester.create_publisher(PoseStamped, 'stylus/pose', qos)
    wrenches = {}
    tester.create_subscription(
        WrenchStamped, 'tissue/wrench',
        lambda m: wrenches.__setitem__(m.header.stamp.sec * 1_000_000_000
                                       + m.header.stamp.nanosec,
                                       np.array([m.wrench.force.x, m.wrench.force.y,
                                                 m.wrench.force.z])), qos)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(tester)
    return tester, pub, wrenches, executor, lambda: executor.spin_once(timeout_sec=0.0)


def test_a_stylus_jump_over_dds_reanchors_and_the_tissue_answers_again(ros_context,
                                                                       tmp_path):
    """Pressed at (0, 0, -5 mm) for 1 s, then the stylus shows up 8 cm away: the jump is
    confirmed by the poses that follow and the simulation re-anchors: it answers again at
    once, with no force until the tip has been outside the tissue, then the press at the
    new place is felt.
    Then a stroke at 1 m/s with 60 ms of poses lost: every pose after the gap is answered.
    Counted in the stats file and logged once."""
    import json

    tester, pub, wrenches, executor, spin = _stamped_tester(ros_context, 'jump_sender')
    stats = tmp_path / 'sim.json'
    sim = start(node('simulation', stats_file=str(stats), pose_queue_depth=5000))
    wait_ready(sim)
    phases = {}
    t0 = 100 * 1_000_000_000

    def phase(name, tips):
        start_ns = t0 + 1_000_000 * sum(len(p) for p in phases.values())
        stamps = [start_ns + 1_000_000 * k for k in range(len(tips))]
        phases[name] = stamps
        _send_poses(pub, spin, tips, stamps)
    try:
        assert wait_for(lambda: pub.get_subscription_count() > 0, timeout_s=30, spin=spin)
        assert wait_for(lambda: tester.count_publishers('tissue/wrench') > 0, timeout_s=30,
                        spin=spin)
        press = [(0.0, 0.0, 1e-3 - 6e-3 * min(1.0, k / 300)) for k in range(1000)]
        phase('press', press)
        far = np.array([0.08, 0.0, -0.005])
        phase('jumped', [far] * 300)
        phase('lift', [far + [0.0, 0.0, 0.005 + 0.005 * min(1.0, k / 20)] for k in range(50)])
        phase('press_again', [far + [0.0, 0.0, 0.01 - 0.015 * min(1.0, k / 300)]
                              for k in range(600)])
        # The stroke: 1 m/s along y from the pressed point, 60 ms of it lost on the way.
        stroke = [far + [0.0, 1e-3 * k, 0.0] for k in range(100)]
        phase('stroke', stroke[:20])
        phases['lost'] = [phases['stroke'][-1] + 1_000_000 * (k + 1) for k in range(60)]
        start_ns = phases['lost'][-1] + 1_000_000
        phases['after_gap'] = [start_ns + 1_000_000 * k for k in range(20)]
        _send_poses(pub, spin, stroke[80:], phases['after_gap'])
        last = phases['after_gap'][-1]
        listen = lambda: executor.spin_once(timeout_sec=0.01)  # noqa: E731
        wait_for(lambda: last in wrenches, timeout_s=10, spin=listen)
    finally:
        code, _out, err = stop(sim)
        executor.shutdown()
        tester.destroy_node()
    assert code == 0, err
    _check_the_jump_session(json.loads(stats.read_text()), err, wrenches, phases)


def _check_the_jump_session(data, err, wrenches, phases):
    """The verdicts of the jump test, from its stats file, log and answered wrenches."""
    assert data['reanchors'] == 1 and data['jumps'] == 2, data
    assert err.count('re-anchored at') == 1, err[-3000:]
    force = lambda stamps: [np.linalg.norm(wrenches[s]) for s in stamps if s in wrenches]  # noqa
    pressed = force(phases['press'])[-1]
    assert pressed > 0.2
    jumped = force(phases['jumped'])
    # Two poses dropped as a jump, then answers again, with no force (released, inside).
    assert len(jumped) >= 0.9 * 298 and phases['jumped'][0] not in wrenches
    assert max(jumped) == 0.0
    again = force(phases['press_again'])
    assert max(np.abs(np.diff(again))) < 0.05 * pressed   # no impulse at the new contact
    assert again[-1] > 0.5 * pressed
    # Every pose after the 60 ms gap at 1 m/s that reached the simulation was answered.
    assert data['dropped_inputs'] == 2, data
    assert len(force(phases['after_gap'])) >= 18


def _slide_over_dds(context, contact):
    """Forces [N] answered by a simulation (`contact` := node or point) to a slide across
    the flat patch: a press to 5 mm at x = -60 mm, a hold, then 100 mm/s to +60 mm, one
    pose a ms on the test's own clock. Returns {stamp: |force|} of the slide's poses."""
    tester, pub, wrenches, executor, spin = _stamped_tester(context, f'slide_{contact}')
    sim = start(node('simulation', contact=contact, pose_queue_depth=5000))
    wait_ready(sim)
    t0 = 100 * 1_000_000_000
    press = [(-0.06, 0.0, 1e-3 - 6e-3 * min(1.0, k / 300)) for k in range(400)]
    slide = [(-0.06 + 1e-4 * k, 0.0, -5e-3) for k in range(1201)]
    stamps = [t0 + 1_000_000 * k for k in range(len(press) + len(slide))]
    try:
        assert wait_for(lambda: pub.get_subscription_count() > 0, timeout_s=30, spin=spin)
        assert wait_for(lambda: tester.count_publishers('tissue/wrench') > 0, timeout_s=30,
                        spin=spin)
        _send_poses(pub, spin, press + slide, stamps)
        listen = lambda: executor.spin_once(timeout_sec=0.01)  # noqa: E731
        wait_for(lambda: stamps[-1] in wrenches, timeout_s=5, spin=listen)
    finally:
        code, _out, err = stop(sim)
        executor.shutdown()
        tester.destroy_node()
    assert code == 0, err
    return {s: float(np.linalg.norm(wrenches[s])) for s in stamps[len(press):]
            if s in wrenches}


def test_a_slide_over_dds_has_no_bumps_with_the_point_contact(ros_context):
    """The point contact through the simulation node: its largest 1 ms force step along a slide at
    constant depth is under 1% of the force with `contact:=point` (the shipped scenes'),
    and 5% or more with the paper's nodal contact, where the nearest node changes. Only
    steps between two poses a ms apart that were both answered are counted (best effort
    may lose some either way)."""
    for contact, bumps in (('node', True), ('point', False)):
        got = _slide_over_dds(ros_context, contact)
        assert len(got) > 600, f'{contact}: {len(got)} of 1201 slide poses answered'
        stamps = sorted(got)
        steps = [abs(got[b] - got[a]) for a, b in zip(stamps, stamps[1:])
                 if b - a == 1_000_000]
        mean = float(np.mean(list(got.values())))
        assert mean > 0.25, (contact, mean)
        if bumps:
            assert max(steps) >= 0.05 * mean, (contact, max(steps) / mean)
        else:
            assert max(steps) < 0.01 * mean, (contact, max(steps) / mean)
            assert (max(got.values()) - min(got.values())) / 2 <= 0.02 * mean


def _set_parameters(node, spin, target, **values):
    """Call `target`/set_parameters (rcl_interfaces/srv/SetParameters), as `ros2 param
    set` does; returns the SetParametersResult list."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    client = node.create_client(SetParameters, f'{target}/set_parameters')
    assert wait_for(client.service_is_ready, timeout_s=30, spin=spin)
    future = client.call_async(SetParameters.Request(parameters=[
        Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]))
    assert wait_for(future.done, timeout_s=30, spin=spin)
    node.destroy_client(client)
    return future.result().results


def test_a_new_force_clamp_set_over_the_parameter_service_holds_at_once(ros_context,
                                                                       tmp_path):
    """`max_force_n := 0.5` through device_driver/set_parameters while 1.28 N is commanded:
    every echo of the commanded force computed after the change (stamped by the driver)
    respects it; an integer is accepted for the
    float parameter; a string and a read-only parameter are refused with the reason."""
    listener = Listener(ros_context)
    spin = lambda: listener.spin()  # noqa: E731
    sim = start(node('simulation'))
    wait_ready(sim)
    log = tmp_path / 'force.bin'
    # Started with a 5 s timeout: a run-time change may only lower it (its ceiling).
    drv = start(node('device_driver', wait_subscribers=2, ramp_s=0.3, hold_s=60.0,
                     wrench_timeout_s=5.0, force_log=str(log)))
    try:
        assert listener.spin_until(
            lambda: listener.commands and listener.commands[-1][1] > 1.0, 60.0)
        results = _set_parameters(listener.node, spin, '/device_driver', max_force_n=0.5)
        assert results[0].successful, results[0].reason
        changed = time.time()   # the driver stamps its echo with the same (system) clock
        listener.spin(0.5)
        after = [f for t, f in listener.commands if t > changed]
        assert len(after) >= 5 and max(after) <= 0.5 + 1e-9, after[:10]
        results = _set_parameters(listener.node, spin, '/device_driver', max_force_n=1)
        assert results[0].successful, results[0].reason
        changed = time.time()
        listener.spin(0.5)
        after = [f for t, f in listener.commands if t > changed]
        assert max(after) == pytest.approx(1.0, abs=1e-9)   # pressing at 1.28 N, clamped
        bad = _set_parameters(listener.node, spin, '/device_driver', max_force_n='lots')
        assert not bad[0].successful and 'max_force_n' in bad[0].reason
        read_only = _set_parameters(listener.node, spin, '/device_driver', rate_hz=500.0)
        assert not read_only[0].successful
        # A new timeout changes when the ramp starts: 3 s instead of 5 s after the
        # simulation's last wrench, here when it is killed. Read from the force loop's own
        # log: the ROS side's echo can stall for seconds inside Fast DDS after a killed
        # peer under load (docs/safety.md), the force at the hand does not.
        results = _set_parameters(listener.node, spin, '/device_driver',
                                  wrench_timeout_s=3.0)
        assert results[0].successful, results[0].reason
        listener.spin(0.2)   # the loop takes the new timeout at its next tick
        killed = time.time_ns()   # the force loop stamps its log with the same clock
        sim.send_signal(signal.SIGKILL)
        sim.wait(10)
        assert wait_for(lambda: _force_records(log)['t'][-1] > killed + 4.5e9,
                        timeout_s=30.0)
        rec = _force_records(log)
        force = np.linalg.norm(rec['v'][:, 3:], axis=1)
        held = force[(rec['t'] > killed + 3e8) & (rec['t'] < killed + 25e8)]
        assert len(held) > 1000 and held.min() == pytest.approx(1.0), held[:5]
        assert np.all(force[rec['t'] > killed + 4.2e9] == 0.0)   # ramped out after 3 s
    finally:
        code, _out, err = stop(drv)
        stop(sim)
        listener.close()
    assert code == 0, err


def test_integer_literals_start_the_nodes_and_bad_values_are_one_line():
    """Integer literals for float parameters (`-p run_duration_s:=600`, `-p max_force_n:=5`)
    start the nodes; a value out of range (`-p rings:=-3`) is refused in one line."""
    ok = subprocess.run(node('device_driver', max_force_n=5, run_duration_s=1),
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr[-2000:]
    bad = subprocess.run(node('simulation', rings=-3), capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 1 and 'Traceback' not in bad.stderr
    assert "'rings'" in bad.stderr or 'rings' in bad.stderr.splitlines()[-1], bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr


def test_diagnostics_reach_the_absolute_topic_named_by_node_with_real_levels(ros_context):
    """Under a namespace the diagnostics still go to /diagnostics, where aggregators
    listen, the status named by the node's fully qualified name, and WARN once the wrench
    it had is stale."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    tester = rclpy.create_node('diag_listener', context=ros_context)
    statuses = []
    tester.create_subscription(DiagnosticArray, '/diagnostics',
                               lambda m: statuses.extend(m.status), 10)
    wrench = tester.create_publisher(WrenchStamped, '/left/tissue/wrench',
                                     qos_profile_sensor_data)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(tester)
    spin = lambda: executor.spin_once(timeout_sec=0.01)  # noqa: E731
    drv = start(node('device_driver', backend='scripted', hold_s=60.0, wait_subscribers=0)
                + ['-r', '__ns:=/left'])
    try:
        mine = lambda: [s for s in statuses if s.name == 'hapticsub: /left/device_driver']  # noqa
        assert wait_for(lambda: mine(), timeout_s=60, spin=spin), [s.name for s in statuses]
        assert mine()[0].hardware_id == '/left/device_driver'
        assert wait_for(lambda: wrench.get_subscription_count() > 0, timeout_s=30, spin=spin)
        msg = WrenchStamped()
        msg.wrench.force.z = 0.3
        for _ in range(20):   # one wrench (sent a few times: best effort), then silence
            wrench.publish(msg)
            spin()
        statuses.clear()
        assert wait_for(lambda: any(s.level == b'\x01' and 'stale' in s.message
                                    for s in mine()), timeout_s=10, spin=spin), \
            [(s.level, s.message) for s in mine()]
    finally:
        code, _out, err = stop(drv)
        executor.shutdown()
        tester.destroy_node()
    assert code == 0, err


def _call(node, spin, srv_type, name, request):
    client = node.create_client(srv_type, name)
    assert wait_for(client.service_is_ready, timeout_s=30, spin=spin), name
    future = client.call_async(request)
    assert wait_for(future.done, timeout_s=30, spin=spin)
    node.destroy_client(client)
    return future.result()


def test_enable_force_and_reset_services_over_dds(ros_context):
    """device_driver/enable_force (std_srvs/SetBool) false ramps the commanded
    force to zero within ramp_down_s and holds it while the tissue still pushes; true
    brings it back. simulation/reset (std_srvs/Trigger) puts the tissue at rest: zero
    force while the stylus stays inside. Frames carry the namespace."""
    from std_srvs.srv import SetBool, Trigger
    listener = Listener(ros_context, namespace='/left')
    frames = set()
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import qos_profile_sensor_data
    listener.node.create_subscription(WrenchStamped, 'tissue/wrench',
                                      lambda m: frames.add(m.header.frame_id),
                                      qos_profile_sensor_data)
    spin = lambda: listener.spin()  # noqa: E731
    ns = ['-r', '__ns:=/left']
    ramp_s = 0.2
    sim = start(node('simulation') + ns)
    wait_ready(sim)
    drv = start(node('device_driver', wait_subscribers=2, ramp_s=0.3, hold_s=60.0,
                     ramp_down_s=ramp_s) + ns)
    try:
        assert listener.spin_until(
            lambda: listener.commands and listener.commands[-1][1] > 1.0, 60.0)
        result = _call(listener.node, spin, SetBool, '/left/device_driver/enable_force',
                       SetBool.Request(data=False))
        assert result.success
        off = time.time()
        listener.spin(ramp_s + 0.5)
        late = [f for t, f in listener.commands if t > off + ramp_s + 0.05]
        assert late and max(late) == 0.0, late[:5]
        assert len(listener.wrenches) and np.linalg.norm(listener.wrenches[-1][2]) > 1.0
        result = _call(listener.node, spin, SetBool, '/left/device_driver/enable_force',
                       SetBool.Request(data=True))
        assert result.success
        on = time.time()
        listener.spin(0.3)
        assert max(f for t, f in listener.commands if t > on) > 1.0
        result = _call(listener.node, spin, Trigger, '/left/simulation/reset',
                       Trigger.Request())
        assert result.success
        n = len(listener.wrenches)
        # Wrenches sent before the reset can still be queued on a loaded machine: from the
        # first zero one on, every one is zero.
        assert listener.spin_until(lambda: any(
            np.linalg.norm(w[2]) < 1e-9 for w in listener.wrenches[n:]), 30.0)
        first = next(i for i in range(n, len(listener.wrenches))
                     if np.linalg.norm(listener.wrenches[i][2]) < 1e-9)
        listener.spin(0.3)
        after = [np.linalg.norm(w[2]) for w in listener.wrenches[first:]]
        assert len(after) > 5 and max(after) < 1e-9, after[:5]
    finally:
        code, _out, err = stop(drv)
        stop(sim)
        listener.close()
    assert code == 0, err
    assert frames == {'left/stylus_base'}


def test_a_tissue_params_file_loads_that_tissue_and_its_constants_are_parameters(
        ros_context):
    """With `--params-file config/tissues/stiff_muscle.yaml` the file's tissue is the one
    simulated (not the scene's paper_default), its constants are read-only parameters,
    and a conflicting tissue:= name is one line naming both."""
    import rclpy
    from rcl_interfaces.srv import GetParameters
    from hapticsub_ros.core.files.config import load_tissue
    path = os.path.join(PACKAGE_DIR, 'config', 'tissues',
                        'stiff_muscle.yaml')
    expected = load_tissue(path)
    sim = start([executable('simulation'), '--ros-args', '--params-file', path])
    tester = rclpy.create_node('param_getter', context=ros_context)
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(tester)
    spin = lambda: executor.spin_once(timeout_sec=0.01)  # noqa: E731
    try:
        assert 'tissue stiff_muscle' in ''.join(wait_ready(sim))
        got = _call(tester, spin, GetParameters, '/simulation/get_parameters',
                    GetParameters.Request(names=['tissue.name', 'tissue.home_stiffness',
                                                 'tissue.mesh_stiffness']))
        assert got.values[0].string_value == 'stiff_muscle'
        assert got.values[1].double_value == expected.home_stiffness
        assert got.values[2].double_value == expected.mesh_stiffness
        results = _set_parameters(tester, spin, '/simulation', **{'tissue.home_stiffness': 1.0})
        assert not results[0].successful   # read-only: change the file instead
    finally:
        code, _out, err = stop(sim)
        executor.shutdown()
        tester.destroy_node()
    assert code == 0, err
    both = subprocess.run([executable('simulation'), '--ros-args', '--params-file', path,
                           '-p', 'tissue:=soft_fat'], capture_output=True, text=True,
                          timeout=120)
    assert both.returncode == 1 and 'soft_fat' in both.stderr and path in both.stderr
    assert 'Traceback' not in both.stderr


def test_the_simulations_run_time_parameters_take_effect_over_the_parameter_service(
        ros_context, tmp_path):
    """Every writable parameter works at run time. stale_s := 0.5 drops the poses
    whose stamps are older (these carry sec = 100); max_jump_m := 1e-4 drops a 1 mm move
    between poses 1 us apart (the 5 m/s allowance is 5 um there). Counted in the stats."""
    import json
    stats = tmp_path / 'sim.json'
    rig = PoseRig(ros_context, 'runtime_setter', stats, pose_queue_depth=1000)
    tester, pub, answered, spin = rig.node, rig.pub, rig.wrenches, rig.spin
    ns = 100 * 1_000_000_000
    try:
        rig.wait_matched()
        far = [(0.1, 0.1, 0.05)] * 20   # above the tissue: answered with zero force
        _send_poses(pub, spin, far, [ns + 1000 * k for k in range(20)])
        assert wait_for(lambda: len(answered) >= 10, timeout_s=10, spin=spin)
        results = _set_parameters(tester, spin, '/simulation', max_jump_m=1e-4)
        assert results[0].successful, results[0].reason
        moving = [(0.1 + 1e-3 * k, 0.1, 0.05) for k in range(1, 21)]
        _send_poses(pub, spin, moving, [ns + 100_000 + 1000 * k for k in range(20)])
        results = _set_parameters(tester, spin, '/simulation', stale_s=0.5)
        assert results[0].successful, results[0].reason
        n = len(answered)
        _send_poses(pub, spin, far, [ns + 200_000 + 1000 * k for k in range(20)])
        wait_for(lambda: False, timeout_s=1.0, spin=spin)
        assert len(answered) == n   # every pose older than 0.5 s: dropped
    finally:
        code, err = rig.close()
    assert code == 0, err
    data = json.loads(stats.read_text())
    assert data['jumps'] >= 1 and data['stale_or_reordered_poses'] >= 15, data
