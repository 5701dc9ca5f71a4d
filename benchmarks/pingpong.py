"""Bare rclpy ping-pong, the latency baseline: `ping` publishes PoseStamped at a rate and
times the WrenchStamped echo carrying the same stamp; `pong` echoes.

    python benchmarks/pingpong.py pong --executor events --qos best_effort
    python benchmarks/pingpong.py ping --executor events --qos best_effort --seconds 30 --out f.json
"""
import argparse
import json
import time

import rclpy
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data


def qos(kind):
    if kind == 'best_effort':
        return qos_profile_sensor_data
    return QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument('role', choices=['ping', 'pong', 'both'],
                        help='both: ping and pong as two nodes in one process')
    parser.add_argument('--executor', choices=['events', 'single'], default='events')
    parser.add_argument('--qos', choices=['best_effort', 'reliable'], default='best_effort')
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--out', default='')
    args = parser.parse_args()
    from hapticsub_ros.nodes import transport
    transport.configure()      # the transport the nodes use (HAPTICSUB_DDS_TRANSPORT picks)
    rclpy.init()
    executor = EventsExecutor() if args.executor == 'events' else SingleThreadedExecutor()
    q = qos(args.qos)
    if args.role in ('pong', 'both'):
        ponger = rclpy.create_node('bare_pong')
        executor.add_node(ponger)
        echo_pub = ponger.create_publisher(WrenchStamped, 'bench/wrench', q)

        def echo(msg):
            out = WrenchStamped()
            out.header.stamp = msg.header.stamp
            echo_pub.publish(out)
        ponger.create_subscription(PoseStamped, 'bench/pose', echo, q)
        if args.role == 'pong':
            try:
                while rclpy.ok():
                    executor.spin_once(timeout_sec=0.1)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
            return
    node = rclpy.create_node('bare_ping')
    executor.add_node(node)
    pub = node.create_publisher(PoseStamped, 'bench/pose', q)
    sent, rtt = {}, []
    state = {'sent': 0, 'received': 0, 'start': None}

    def on_echo(msg):
        key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        t = sent.pop(key, None)
        if t is not None:
            rtt.append((time.monotonic_ns() - t) / 1e3)
        state['received'] += 1

    def tick():
        if state['start'] is None:
            return
        msg = PoseStamped()
        msg.header.stamp = node.get_clock().now().to_msg()
        sent[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = time.monotonic_ns()
        pub.publish(msg)
        state['sent'] += 1
    node.create_subscription(WrenchStamped, 'bench/wrench', on_echo, q)
    node.create_timer(1.0 / args.rate, tick)
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    time.sleep(0.5)
    state['start'] = time.monotonic()
    while time.monotonic() - state['start'] < args.seconds:
        executor.spin_once(timeout_sec=0.05)
    result = {'round_trip_us': rtt, 'sent': state['sent'], 'received': state['received']}
    if args.out:
        with open(args.out, 'w') as fh:
            json.dump(result, fh)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()
