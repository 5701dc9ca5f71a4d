"""Two hands on one tissue over DDS: two scripted drivers in namespaces and one simulation
(their own wrenches, no cross-talk of stamps, the coupling, a driver stopped while the
other presses), and a grasp through the button topic (press, grasp, lift, a slip,
release)."""
import json
import time

import numpy as np
import pytest

from ros_helpers import start, stop, wait_for
from test_nodes import node, wait_ready

pytestmark = [pytest.mark.dds, pytest.mark.slow]

NEIGHBOUR = [0.03, 0.0, 0.0]   # a coarse node next to the flat patch's centre [m]


class Hand:
    """The test's view of one instrument's namespace: its poses and wrenches."""

    def __init__(self, node_, name):
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        deep = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                          history=HistoryPolicy.KEEP_LAST, depth=10000)
        self.poses, self.wrenches = [], []
        node_.create_subscription(PoseStamped, f'{name}/stylus/pose', self.poses.append, deep)
        node_.create_subscription(WrenchStamped, f'{name}/tissue/wrench',
                                  self.wrenches.append, deep)

    def pose_stamps(self):
        return {(p.header.stamp.sec, p.header.stamp.nanosec) for p in self.poses}

    def wrench_stamps(self):
        return [(w.header.stamp.sec, w.header.stamp.nanosec) for w in self.wrenches]

    def forces_z(self, since=0, until=None):
        """The wrenches' z forces [N] of poses stamped in [since, until) [ns]."""
        return np.array([w.wrench.force.z for w in self.wrenches
                         if since <= _ns(w) and (until is None or _ns(w) < until)])

    def stamped_after(self, t_ns):
        return sum(_ns(w) >= t_ns for w in self.wrenches[-2000:])


def _ns(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


@pytest.fixture
def ros_node():
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    context = Context()
    rclpy.init(context=context)
    n = rclpy.create_node('hands', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(n)
    yield n, lambda: executor.spin_once(timeout_sec=0.01)
    executor.shutdown()
    n.destroy_node()
    rclpy.try_shutdown(context=context)


def driver(namespace, **params):
    argv = node('device_driver', wait_subscribers=2, ramp_s=0.5, depth=0.01, **params)
    return argv + ['-r', f'__ns:=/{namespace}']


def test_two_scripted_drivers_on_one_tissue(ros_node, tmp_path):
    n, spin = ros_node
    hands = {name: Hand(n, name) for name in ('left', 'right')}
    stats = tmp_path / 'sim.json'
    # The default pose queue: a loaded simulation drops old poses rather than working
    # through a backlog (which would keep a stopped driver's poses coming for a while).
    sim = start(node('simulation', instruments='[left, right]', stats_file=str(stats)))
    drivers = {}
    try:
        wait_ready(sim)
        # The right hand presses the neighbour; the left hand presses the centre and is
        # stopped in the middle of its hold. The forces are told apart by their stamps
        # (the drivers' clocks, this host's): a loaded test reads its queue late.
        drivers['right'] = start(driver('right', hold_s=60.0, press_at_m=str(NEIGHBOUR),
                                        stats_file=str(tmp_path / 'right.json')))
        drivers['left'] = start(driver('left', hold_s=60.0,
                                       stats_file=str(tmp_path / 'left.json')))
        assert wait_for(lambda: len(hands['left'].wrenches) > 2000 and
                        len(hands['right'].wrenches) > 2000, timeout_s=60, spin=spin)
        before = time.time_ns()
        code, _out, err = stop(drivers.pop('left'))
        assert code == 0, err[-2000:]
        after = time.time_ns() + 500_000_000     # the watchdog's 0.1 s, then relaxed
        assert wait_for(lambda: hands['right'].stamped_after(after) > 1500, timeout_s=90,
                        spin=spin)
        both = hands['right'].forces_z(until=before)[-200:].mean()   # both pressing
        alone = hands['right'].forces_z(since=after)[-200:].mean()   # left released
    finally:
        for proc in drivers.values():
            stop(proc)
        code, _out, err = stop(sim)
    assert code == 0, err[-3000:]
    for name, other in (('left', 'right'), ('right', 'left')):
        # Each driver's wrenches all answer poses it sent (its own count, exact), and none
        # answers one of the other hand's (the poses this process saw of it).
        sent = json.loads((tmp_path / f'{name}.json').read_text())
        assert sent['wrenches'] > 1000 and sent['answered'] == sent['wrenches'], sent
        assert not set(hands[name].wrench_stamps()) & hands[other].pose_stamps()
    # The coupling: with the left hand pressing beside it, the right hand needs less
    # force (the subdivided pair's 0.9%, test_instruments.py); alone again, the single
    # press's force.
    assert alone > 0.5 and both < alone * (1 - 3e-3), (both, alone, err[-3000:])
    data = json.loads(stats.read_text())
    left, right = data['instruments']['left'], data['instruments']['right']
    assert left['released_when_quiet'] == 1 and not left['in_contact']
    assert right['steps'] > 2000 and left['steps'] > 1000
    assert 'no pose for' in err and "instrument 'left'" in err


def _send(n, spin, pub, tips, stamp0):
    from geometry_msgs.msg import PoseStamped
    msg = PoseStamped()
    msg.pose.orientation.w = 1.0
    for k, tip in enumerate(tips):
        stamp = stamp0 + k * 1_000_000
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, tip)
        pub.publish(msg)
        time.sleep(0.001)
        spin()
    return stamp0 + len(tips) * 1_000_000


def test_a_grasp_through_the_button_topic_lifts_slips_and_releases(ros_node, tmp_path):
    """Press 3 mm, close the grasper (stylus/buttons), lift 15 mm above the surface: the
    wrench pulls the hand down until the grasp slips at the tissue file's
    grasp_max_force_n; then a second grasp lifted 3 mm and opened releases. A buttons
    message without buttons is said and counted, and changes nothing."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Joy
    from hapticsub_ros.core.files.config import resolve
    n, spin = ros_node
    tissue = tmp_path / 'slippery.yaml'
    text = open(resolve('tissue', 'paper_default'), encoding='utf-8').read()
    tissue.write_text(text.replace('      damping: 0.2\n',
                                   '      damping: 0.2\n      grasp_max_force_n: 0.5\n'))
    hand = Hand(n, 'left')
    pub = n.create_publisher(PoseStamped, 'left/stylus/pose', qos_profile_sensor_data)
    buttons = n.create_publisher(Joy, 'left/stylus/buttons',
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    stats = tmp_path / 'sim.json'
    sim = start(node('simulation', instruments='[left]', tissue=str(tissue),
                     stats_file=str(stats), pose_queue_depth=5000))
    try:
        wait_ready(sim)
        assert wait_for(lambda: pub.get_subscription_count() > 0 and
                        buttons.get_subscription_count() > 0, timeout_s=30, spin=spin)
        down = [np.array([0.0, 0.0, -0.003])] * 300

        def button(state):
            """Once the poses sent so far are answered (a loaded simulation lags)."""
            assert wait_for(lambda: hand.wrenches and _ns(hand.wrenches[-1]) >=
                            stamp - 20_000_000, timeout_s=60, spin=spin)
            buttons.publish(Joy(buttons=state))
            wait_for(lambda: False, timeout_s=0.5, spin=spin)
        stamp = _send(n, spin, pub, down, 100 * 10 ** 9)
        button([])                  # a broken message, then the grasper closes
        button([1, 0])
        lift = [np.array([0.0, 0.0, -0.003 + 0.018 * min(1.0, k / 600)]) for k in range(900)]
        stamp = _send(n, spin, pub, lift, stamp)
        button([0, 0])              # open after the slip: nothing to release
        stamp = _send(n, spin, pub, [np.array([0.0, 0.0, 0.005])] * 200 + down, stamp)
        button([1, 0])
        small = [np.array([0.0, 0.0, -0.003 + 0.006 * min(1.0, k / 300)]) for k in range(500)]
        held = (stamp + 400_000_000, stamp + 500_000_000)   # its last 100 poses, 3 mm up
        stamp = _send(n, spin, pub, small, stamp)
        button([0, 0])
        _send(n, spin, pub, [np.array([0.0, 0.0, 0.003])] * 300, stamp)
        assert wait_for(lambda: _ns(hand.wrenches[-1]) >= stamp + 250_000_000,
                        timeout_s=60, spin=spin)
        pulled = hand.forces_z(*held).mean()
    finally:
        code, _out, err = stop(sim)
    assert code == 0, err[-3000:]
    z = hand.forces_z()
    assert z.min() < -0.3                   # the lift pulled the hand back down ...
    assert z.min() > -0.5 - 0.1             # ... until the grasp slipped at 0.5 N
    assert -0.45 < pulled < -0.05           # the second grasp, held 3 mm up
    assert np.allclose(z[-100:], 0.0)       # released: nothing holds the hand above
    events = [e for _s, e, _n in json.loads(stats.read_text())['events']]
    assert [e for e in events if e in ('grasp', 'slip', 'ungrasp')] == \
        ['grasp', 'slip', 'grasp', 'ungrasp']
    left = json.loads(stats.read_text())['instruments']['left']
    assert left['bad_button_messages'] == 1 and left['slips'] == 1 and left['grasps'] == 2
    assert "instrument 'left': a stylus/buttons message with 0 buttons" in err
    assert 'the grasp slipped' in err


def test_bringup_starts_one_simulation_and_a_driver_per_instrument(tmp_path):
    """`hapticsub bringup --instruments left right`: one simulation serving both, a
    scripted driver in each namespace pressing its own place; it ends when both scripts
    have played, everything exiting 0."""
    import subprocess
    import sys
    from hapticsub_ros.tools.plan import press_place
    assert press_place('flat_patch', 0) == [0.0, 0.0, 0.0]
    assert press_place('flat_patch', 1)[0] == pytest.approx(0.06)
    out = subprocess.run([sys.executable, '-m', 'hapticsub_ros.tools.cli', 'bringup',
                          '--instruments', 'left', 'right'], capture_output=True, text=True,
                         timeout=240)
    log = out.stdout + out.stderr
    assert out.returncode == 0, log[-3000:]
    assert 'instruments left, right' in log
    for name in ('left', 'right'):
        assert f"instrument '{name}': poses coming" in log
        assert f"'device_driver/{name}': 0" in log
    bad = subprocess.run([sys.executable, '-m', 'hapticsub_ros.tools.cli', 'bringup',
                          '--instruments', 'left', 'left'], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode != 0 and "instrument 'left': named twice" in bad.stderr
