"""rclpy pub/sub across two processes under the harness's domain isolation."""
import os
import re
import subprocess
import sys
import time

import pytest

from ros_helpers import ROOT, start, stop, wait_for, wait_for_match

pytestmark = pytest.mark.dds


def test_harness_sets_a_session_domain_and_localhost_discovery():
    """LOCALHOST, as the harness sets it, becomes the package's UDP profile of the same
    reach (nodes/transport.py; test_transport.py checks the reach itself)."""
    from hapticsub_ros.nodes import transport
    domain = int(os.environ['ROS_DOMAIN_ID'])
    assert 0 <= domain <= 101
    assert transport.undo(os.environ)['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == transport.profile_path(
        'localhost_udp')


def test_a_session_reports_its_domain():
    """Prints this session's domain id for `test_two_sessions_started_at_once_differ`;
    holds it a moment so that the two sessions there overlap."""
    print(f"DOMAIN={os.environ['ROS_DOMAIN_ID']}")
    if os.environ.get('HAPTICSUB_DOMAIN_PROBE'):
        time.sleep(3.0)


def test_two_sessions_started_at_once_differ():
    """Two pytest sessions started at the same moment (and this one, running) hold three
    different domain blocks: each id within 1-100, all apart."""
    env = {k: v for k, v in os.environ.items() if k != 'HAPTICSUB_TEST_DOMAIN'}
    env['HAPTICSUB_DOMAIN_PROBE'] = '1'
    cmd = [sys.executable, '-m', 'pytest', '-q', '-s', '-p', 'no:cacheprovider',
           os.path.join(ROOT, 'test', 'test_dds_isolation.py'), '-k',
           'test_a_session_reports_its_domain']
    procs = [subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120)[0] for p in procs]
    ids = []
    for proc, out in zip(procs, outs):
        assert proc.returncode == 0, out
        ids += [int(m) for m in re.findall(r'DOMAIN=(\d+)', out)]
    assert len(ids) == 2, outs
    mine = int(os.environ['ROS_DOMAIN_ID'])
    assert len({*ids, mine}) == 3 and all(1 <= i <= 100 for i in ids), (ids, mine)


def test_spare_domains_stay_within_the_safe_range():
    from conftest import DOMAINS_PER_SESSION, fresh_domain
    spares = [fresh_domain(k) for k in range(1, DOMAINS_PER_SESSION)]
    assert all(1 <= d <= 101 for d in spares)
    assert int(os.environ['ROS_DOMAIN_ID']) not in spares and len(set(spares)) == len(spares)


def test_string_crosses_two_processes(ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    topic = f'harness_check_{os.getpid()}'
    node = rclpy.create_node('harness_sub', context=ros_context)
    got = []
    sub = node.create_subscription(String, topic, lambda m: got.append(m.data), 10)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    child = start([sys.executable, os.path.join(ROOT, 'test', 'pub_child.py'), topic])
    try:
        spin = lambda: executor.spin_once(timeout_sec=0.05)  # noqa: E731
        assert wait_for_match(sub, timeout_s=15.0, spin=spin), 'publisher never matched'
        assert wait_for(lambda: len(got) >= 3, timeout_s=10.0, spin=spin)
        assert got[0].startswith('hello ')
    finally:
        code, _out, err = stop(child)
        executor.shutdown()
        node.destroy_node()
    assert code == 0, err


def test_other_domain_sees_nothing(ros_context):
    """A publisher on another domain id never reaches this session's subscriber."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    topic = f'harness_isolation_{os.getpid()}'
    node = rclpy.create_node('harness_iso', context=ros_context)
    got = []
    sub = node.create_subscription(String, topic, lambda m: got.append(m.data), 10)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    env_domain = (int(os.environ['ROS_DOMAIN_ID']) + 49) % 100 + 1   # 1-100, not ours
    child = subprocess.Popen(
        [sys.executable, os.path.join(ROOT, 'test', 'pub_child.py'), topic],
        env={**os.environ, 'ROS_DOMAIN_ID': str(env_domain)},
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # The 3 s window opens once the child publishes (a loaded machine can take seconds
        # to start it; a window that closed before would prove nothing).
        assert child.stdout.readline().strip() == 'up'
        spin = lambda: executor.spin_once(timeout_sec=0.05)  # noqa: E731
        assert not wait_for(lambda: sub.get_publisher_count() > 0 or got, timeout_s=3.0,
                            spin=spin)
    finally:
        code, _out, err = stop(child)
        executor.shutdown()
        node.destroy_node()
    assert code == 0, err
