"""device_driver: publishes stylus poses (and buttons) and commands the device force.

The node class is `nodes/driver_node.py`, imported only once `--help` is ruled out.
"""
from hapticsub_ros.devices.backends import KINDS
from hapticsub_ros.nodes.runner import run

DOC = (f"Publishes stylus/pose at rate_hz from the chosen backend ({', '.join(KINDS)})\n"
       'and commands the device force: by default each tick renders the last\n'
       'local force model (tissue/local_force_model) at the device position now (force_model local;\n'
       'echo renders '
       'tissue/wrench as it came), clamped to max_force_n, rate-limited, passivity-controlled,\n'
       'and ramped to zero when nothing new arrives within wrench_timeout_s. The force loop\n'
       'runs in a process of its own, which no DDS call can stall.')


def make_node(carry=None):
    """The node; `carry` when the runner rebuilds a deaf one (driver_health.Carry)."""
    from hapticsub_ros.nodes.driver_node import DeviceDriver
    return DeviceDriver(carry)


def main(args=None):
    raise SystemExit(run(make_node, name='device_driver', doc=DOC, args=args))
