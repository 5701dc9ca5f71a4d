"""Child process for the transport tests: exit 0 once N std_msgs/String arrived on TOPIC,
1 if none came within the timeout (argv: TOPIC N TIMEOUT_S)."""
import sys
import time

import rclpy
from std_msgs.msg import String


def main():
    topic, wanted, timeout_s = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    rclpy.init()
    node = rclpy.create_node('sub_child')
    got = []
    node.create_subscription(String, topic, lambda m: got.append(m.data), 10)
    deadline = time.monotonic() + timeout_s
    try:
        while len(got) < wanted and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(f'received {len(got)}', flush=True)
    return 0 if len(got) >= wanted else 1


if __name__ == '__main__':
    sys.exit(main())
