"""The recorder (`hapticsub record`, the demo's bag) over DDS: what is published lands in its
bag, in order, readable by the bag tools."""
import os

import pytest

from ros_helpers import wait_for, wait_for_match

pytestmark = pytest.mark.dds

N_POSES = 300


def test_the_recorder_writes_the_published_poses_and_wrenches_in_order(ros_context, tmp_path):
    import rclpy
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data

    from hapticsub_ros.nodes.recorder import Recorder
    from hapticsub_ros.recording.bags import read_topic

    namespace = f'/recorder_test_{os.getpid()}'
    node = rclpy.create_node('recorder_test_pub', context=ros_context, namespace=namespace)
    poses = node.create_publisher(PoseStamped, 'stylus/pose', qos_profile_sensor_data)
    wrenches = node.create_publisher(WrenchStamped, 'tissue/wrench', qos_profile_sensor_data)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    spin = lambda: executor.spin_once(timeout_sec=0.01)  # noqa: E731
    bag = tmp_path / 'session'
    recorder = Recorder(str(bag), namespace=namespace)
    try:
        for pub in (poses, wrenches):
            assert wait_for_match(pub, timeout_s=15.0, spin=spin), 'the recorder never matched'
        assert wait_for(lambda: all(s.get_publisher_count() > 0 for topic, s in
                                    recorder.subscriptions.items()
                                    if topic in ('stylus/pose', 'tissue/wrench')),
                        timeout_s=15.0, spin=spin)
        for k in range(N_POSES):
            pose = PoseStamped()
            pose.header.stamp.sec, pose.header.stamp.nanosec = 1, k
            pose.pose.position.x = 1e-4 * k
            poses.publish(pose)
            wrench = WrenchStamped()
            wrench.header.stamp.sec, wrench.header.stamp.nanosec = 1, k
            wrench.wrench.force.z = 0.01 * k
            wrenches.publish(wrench)
            spin()       # paced by the spin's 10 ms wait: a stream the recorder keeps up with
        # best effort: a loaded machine may drop a few; wait for the stream to settle
        assert wait_for(lambda: recorder.bag.counts.get('tissue/wrench', 0) >= N_POSES * 0.9,
                        timeout_s=10.0, spin=spin)
    finally:
        counts = recorder.close()
        node.destroy_node()
    assert counts['stylus/pose'] >= 0.9 * N_POSES and counts['tissue/wrench'] >= 0.9 * N_POSES
    got = [m.header.stamp.nanosec for _t, m in read_topic(str(bag), 'stylus/pose')]
    assert len(got) == counts['stylus/pose']
    assert got == sorted(got) and set(got) <= set(range(N_POSES))
    forces = {m.header.stamp.nanosec: m.wrench.force.z
              for _t, m in read_topic(str(bag), 'tissue/wrench')}
    assert all(abs(f - 0.01 * k) < 1e-12 for k, f in forces.items())
    times = [t for t, _m in read_topic(str(bag), 'stylus/pose')]
    assert times == sorted(times)
