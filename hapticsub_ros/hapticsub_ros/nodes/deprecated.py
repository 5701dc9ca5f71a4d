"""Names kept working for one release, each with a deprecation warning.

- The device-side force model's topic was `tissue/contact_model`; it is `tissue/force_model`
  (the node/point choice of what the tip holds is the `contact` parameter). A simulation
  also publishes the old topic once a subscriber of it is in the graph (a driver of the last
  release), and a driver listens on it while only a publisher of it is (a simulation of the
  last release). Both look at the graph once a second, from their diagnostics timers, and
  say so in their log.
"""
from std_msgs.msg import Float64MultiArray

FORCE_MODEL_TOPIC = 'tissue/force_model'
OLD_FORCE_MODEL_TOPIC = 'tissue/contact_model'
WARNING = (f'{OLD_FORCE_MODEL_TOPIC} is deprecated and goes in the next release: '
           f'the force model is on {FORCE_MODEL_TOPIC}')


class OldModelPublisher:
    """The simulation's publisher of the old topic, made once an old driver listens."""

    def __init__(self, node, qos):
        self.node, self.qos, self.pub = node, qos, None

    def poll(self):
        """Look at the graph (once a second)."""
        if self.pub is None and self.node.count_subscribers(OLD_FORCE_MODEL_TOPIC) > 0:
            self.node.get_logger().warning(f'a subscriber of {WARNING}')
            self.pub = self.node.create_publisher(Float64MultiArray, OLD_FORCE_MODEL_TOPIC,
                                                  self.qos)

    def publish(self, data):
        """Publish the model's bytes on the old topic too, once it has a subscriber."""
        if self.pub is not None:
            self.pub.publish(data)


class OldModelSubscription:
    """The driver's subscription of the old topic, made while only an old simulation
    publishes the model."""

    def __init__(self, node, qos, callback, current):
        self.node, self.qos, self.callback, self.current = node, qos, callback, current
        self.sub = None

    def poll(self):
        """Look at the graph (once a second)."""
        if self.sub is None and self.current.get_publisher_count() == 0 and \
                self.node.count_publishers(OLD_FORCE_MODEL_TOPIC) > 0:
            self.node.get_logger().warning(f'a publisher of {WARNING}')
            self.sub = self.node.create_subscription(
                Float64MultiArray, OLD_FORCE_MODEL_TOPIC, self.callback, self.qos, raw=True)

    def matched(self):
        """True when an old simulation's model publisher is matched."""
        return self.sub is not None and self.sub.get_publisher_count() > 0
