"""A recorder node: the package's topics from the network into a rosbag2 (via rosbags)."""
import threading

from hapticsub_ros.recording.bags import BagRecorder

TOPICS = {
    'stylus/pose': 'geometry_msgs/msg/PoseStamped',
    'stylus/buttons': 'sensor_msgs/msg/Joy',
    'stylus/force_command': 'geometry_msgs/msg/WrenchStamped',
    'tissue/wrench': 'geometry_msgs/msg/WrenchStamped',
    'tissue/local_force_model': 'hapticsub_interfaces/msg/LocalForceModel',
    'tissue/mesh': 'visualization_msgs/msg/Marker',
}


def _msg_class(msgtype):
    import importlib
    pkg, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


class Recorder:
    """Subscribes (raw CDR) to `topics` in its own context and thread, writes a bag.

    The QoS of each subscription matches its publishers' (docs/nodes.md, Topics): best
    effort for the 1 kHz streams, reliable otherwise.
    """

    def __init__(self, path, *, topics=None, storage='mcap', namespace=''):
        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

        self.topics = dict(TOPICS if topics is None else topics)
        self.bag = BagRecorder(path, storage=storage, background=True)
        from hapticsub_ros.nodes import transport
        transport.configure()
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('hapticsub_recorder', context=self.context,
                                      namespace=namespace or None)
        self._lock = threading.Lock()
        self.subscriptions = {}
        for topic, msgtype in self.topics.items():
            self.bag.add_topic(topic, msgtype)
            best_effort = topic in ('stylus/pose', 'tissue/wrench', 'tissue/local_force_model',
                                    'stylus/force_command')
            qos = qos_profile_sensor_data if best_effort else QoSProfile(
                depth=10, reliability=ReliabilityPolicy.RELIABLE)
            self.subscriptions[topic] = self.node.create_subscription(
                _msg_class(msgtype), topic, lambda data, t=topic: self._write(t, data), qos,
                raw=True)
        # EventsExecutor, as the nodes: SingleThreadedExecutor's cost per callback, at
        # thousands a second, takes a core's time from the simulation (docs/nodes.md).
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _write(self, topic, data):
        now = self.node.get_clock().now().nanoseconds
        with self._lock:
            if self.bag is not None:
                self.bag.write(topic, now, data)

    def _spin(self):
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        """Stop recording and finish the bag; returns message counts per topic."""
        import rclpy
        self._stop.set()
        self._thread.join(2.0)
        with self._lock:
            self.bag.close()
            counts = dict(self.bag.counts)
            self.bag = None
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        return counts
