"""A stand-in simulation for the kill test: answers every stylus pose with a local force
model of a 1 N contact at that pose. It starts rclpy at once but creates its endpoints only
when a line arrives on stdin, so the test can have the next peer ready while it kills this
one. It publishes hapticsub_interfaces/msg/LocalForceModel on tissue/local_force_model."""
import sys

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.qos import qos_profile_sensor_data

from hapticsub_interfaces.msg import LocalForceModel as LocalForceModelMsg
from hapticsub_ros.core.local_model import LocalForceModel
from hapticsub_ros.nodes import convert


def main():
    rclpy.init()
    node = rclpy.create_node('model_peer')
    print('up', flush=True)
    sys.stdin.readline()
    pub = node.create_publisher(LocalForceModelMsg, 'tissue/local_force_model',
                                qos_profile_sensor_data)
    render = convert.LocalModelBytes().render

    first = [True]

    def on_pose(data):
        parsed = convert.read_pose(data)
        if parsed is None:
            return
        if first[0]:  # for the test's diagnosis of a peer that never answered
            first[0] = False
            print('pose', flush=True)
        sec, nanosec, (x, y, z) = parsed
        model = LocalForceModel(sec * 1_000_000_000 + nanosec, (x, y, z), (0.0, 0.0, 1.0),
                                (x, y, z + 0.01), (0.0, 0.0, 1.0), 0.0)
        pub.publish(render(model.to_list()))

    node.create_subscription(PoseStamped, 'stylus/pose', on_pose, qos_profile_sensor_data,
                             raw=True)
    print('answering', flush=True)
    rclpy.spin(node)


if __name__ == '__main__':
    main()
