"""device_driver: publishes stylus poses (and buttons) and commands the device force."""
from hapticsub_ros.nodes.runner import run

DOC = ('Publishes stylus/pose at rate_hz from the chosen backend and commands the device force\n'
       'from tissue/wrench (ramped to zero when the simulation stalls).')
PARAMS = """  backend          scripted | bag | openhaptics (default scripted)
  rate_hz          pose rate [Hz] (default 1000)
  run_duration_s   stop after this long [s]; 0 = until shut down"""


def make_node():
    from rclpy.node import Node

    from hapticsub_ros.nodes.params import add_run_duration, declare

    class DeviceDriver(Node):
        """The stylus driver node (full behaviour: issue 5)."""

        def __init__(self):
            super().__init__('device_driver')
            self.backend = declare(self, 'backend', 'scripted', 'stylus backend',
                                   read_only=True)
            self.rate_hz = declare(self, 'rate_hz', 1000.0, 'pose rate [Hz]',
                                   low=1.0, high=10000.0, read_only=True)
            add_run_duration(self)

    return DeviceDriver()


def main(args=None):
    raise SystemExit(run(make_node, name='device_driver', doc=DOC, params=PARAMS, args=args))
