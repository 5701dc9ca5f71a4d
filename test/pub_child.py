"""Child process for the two-process DDS test: publish std_msgs/String until told to stop."""
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import String


def main():
    node = None
    try:
        rclpy.init()
        node = rclpy.create_node('pub_child')
        pub = node.create_publisher(String, sys.argv[1], 10)
        count = [0]

        def tick():
            count[0] += 1
            pub.publish(String(data=f'hello {count[0]}'))

        node.create_timer(0.01, tick)
        print('up', flush=True)   # the parent opens its window from here, not from exec
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
