"""The other process of the interfaces' DDS test: for each message of hapticsub_interfaces it
subscribes `peer_in/<Name>` and republishes what it receives on `peer_out/<Name>`, with the
stamp's seconds plus one and `frame_id` / `event` marked, through rclpy and the generated
type support (typed messages both ways, no raw bytes). It prints `ready` once its endpoints
exist and runs until stdin closes."""
import sys
import threading

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

from hapticsub_interfaces.msg import HapticFrame, LocalForceModel, SubdivisionEvent


def stamp_of(msg):
    return msg.header.stamp if isinstance(msg, LocalForceModel) else msg.stamp


def main():
    rclpy.init()
    node = rclpy.create_node('interfaces_peer')
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    for kind in (HapticFrame, LocalForceModel, SubdivisionEvent):
        pub = node.create_publisher(kind, f'peer_out/{kind.__name__}', qos)

        def echo(msg, pub=pub):
            stamp_of(msg).sec += 1
            if isinstance(msg, LocalForceModel):
                msg.header.frame_id += '/echoed'
            if isinstance(msg, SubdivisionEvent):
                msg.event += '/echoed'
            pub.publish(msg)
        node.create_subscription(kind, f'peer_in/{kind.__name__}', echo, qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    print('ready', flush=True)
    while not done.is_set():
        executor.spin_once(timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()
