"""calibration: writes the look-up table of a tissue as a ROS 2 parameter file."""
from hapticsub_ros.nodes.runner import run

DOC = ('Calibrates K\'h(x), K\'m(x) of the subdivided area for a tissue on a scene and writes\n'
       'the tissue parameter file; exits 0 when the file is written.')
PARAMS = """  scene            scene name or path (default flat_patch)
  tissue           tissue name or path (default paper_default)
  output           path of the parameter file to write
  run_duration_s   stop after this long [s]; 0 = until shut down"""


def make_node():
    from rclpy.node import Node

    from hapticsub_ros.nodes.params import add_run_duration, declare

    class Calibration(Node):
        """The calibration node (full behaviour: issue 4)."""

        def __init__(self):
            super().__init__('calibration')
            self.scene = declare(self, 'scene', 'flat_patch', 'scene name or file',
                                 read_only=True)
            self.tissue = declare(self, 'tissue', 'paper_default', 'tissue name or file',
                                  read_only=True)
            self.output = declare(self, 'output', '', 'parameter file to write',
                                  read_only=True)
            add_run_duration(self)

    return Calibration()


def main(args=None):
    raise SystemExit(run(make_node, name='calibration', doc=DOC, params=PARAMS, args=args))
