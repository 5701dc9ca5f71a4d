"""Names kept working for one release, each with a deprecation warning.

- The device-side force model was a std_msgs/Float64MultiArray on `tissue/force_model`
  (core/local_model.FIELDS, labelled core/local_model.LABEL); it is a
  hapticsub_interfaces/msg/LocalForceModel on `tissue/local_force_model`. A simulation also
  publishes the old topic once a subscriber of it is in the graph (a driver of the last
  release), and a driver listens on it while only a publisher of it is (a simulation of the
  last release). Both look at the graph once a second, from their diagnostics timers, and
  say so in their log.
"""
from std_msgs.msg import Float64MultiArray

FORCE_MODEL_TOPIC = 'tissue/local_force_model'
OLD_FORCE_MODEL_TOPIC = 'tissue/force_model'
WARNING = (f'{OLD_FORCE_MODEL_TOPIC} (std_msgs/Float64MultiArray) is deprecated and goes in '
           'the next release: the force model is on '
           f'{FORCE_MODEL_TOPIC} (hapticsub_interfaces/msg/LocalForceModel)')


class OldModelPublisher:
    """The simulation's publisher of the old topic, made once an old driver listens."""

    def __init__(self, node, qos):
        self.node, self.qos, self.pub, self.out = node, qos, None, None

    def poll(self):
        """Look at the graph (once a second)."""
        if self.pub is None and self.node.count_subscribers(OLD_FORCE_MODEL_TOPIC) > 0:
            from hapticsub_ros.nodes.convert import ModelBytes
            self.node.get_logger().warning(f'a subscriber of {WARNING}')
            self.out = ModelBytes()
            self.pub = self.node.create_publisher(Float64MultiArray, OLD_FORCE_MODEL_TOPIC,
                                                  self.qos)

    def publish(self, model):
        """Publish the model (a core/local_model.LocalForceModel) on the old topic too, once
        it has a subscriber."""
        if self.pub is not None:
            self.pub.publish(self.out.render(model.to_list()))


class OldModelSubscription:
    """The driver's subscription of the old topic, made while only an old simulation
    publishes the model. `callback(values, valid_for_s)` gets what it carried."""

    def __init__(self, node, qos, callback, current):
        self.node, self.qos, self.callback, self.current = node, qos, callback, current
        self.sub = None

    def poll(self):
        """Look at the graph (once a second)."""
        if self.sub is None and self.current.get_publisher_count() == 0 and \
                self.node.count_publishers(OLD_FORCE_MODEL_TOPIC) > 0:
            from hapticsub_ros.nodes.convert import ModelBytes
            self.node.get_logger().warning(f'a publisher of {WARNING}')
            self.model_in = ModelBytes()
            self.sub = self.node.create_subscription(
                Float64MultiArray, OLD_FORCE_MODEL_TOPIC, self.on_model, self.qos, raw=True)

    def on_model(self, data):
        from hapticsub_ros.core.local_model import FIELDS, LABEL
        parsed = self.model_in.parse(data)
        label, values = parsed if parsed is not None else ('', ())
        if label != LABEL or len(values) != len(FIELDS):
            values = None   # the callback drops and counts it
        self.callback(values, 0.0)

    def matched(self):
        """True when an old simulation's model publisher is matched."""
        return self.sub is not None and self.sub.get_publisher_count() > 0
