"""rclpy pub/sub across two processes under the harness's domain isolation."""
import os
import sys

import pytest

from ros_helpers import ROOT, start, stop, wait_for, wait_for_match

pytestmark = pytest.mark.dds


def test_harness_sets_a_session_domain_and_localhost_discovery():
    domain = int(os.environ['ROS_DOMAIN_ID'])
    assert 0 <= domain <= 101
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


def test_domain_ids_of_parallel_sessions_differ():
    from conftest import session_domain_id
    ids = {session_domain_id(pid, 1_700_000_000_000_000_000) for pid in range(4000, 4010)}
    assert len(ids) == 10 and all(1 <= i <= 101 for i in ids)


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
    env_domain = (int(os.environ['ROS_DOMAIN_ID']) + 50) % 101 + 1
    import subprocess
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
