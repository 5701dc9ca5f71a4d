"""calibration: writes the look-up table of a tissue as a ROS 2 parameter file."""
from hapticsub_ros.nodes import interface
from hapticsub_ros.nodes.runner import run

DOC = ("Calibrates K'h(x), K'm(x) of the subdivided area for a tissue on a scene and writes\n"
       'the tissue parameter file; exits 0 when the file is written, 1 with a message if not.')


def make_node():
    from rclpy.node import Node

    from hapticsub_ros.nodes.params import declare

    class Calibration(Node):
        """Runs one calibration (the same job as `hapticsub calibrate`), then finishes."""

        def __init__(self):
            super().__init__('calibration')
            self.interface = interface.table('calibration')
            import sys
            from hapticsub_ros.core.config import load_tissue
            from hapticsub_ros.nodes.params import declare_tissue, resolve_tissue
            name = declare(self, 'tissue')
            self.tissue = resolve_tissue(self, name, sys.argv) or 'paper_default'
            declare_tissue(self, load_tissue(self.tissue))
            self.scene = declare(self, 'scene')
            self.output = declare(self, 'output')
            self.report_dir = declare(self, 'report_dir')
            self.rings = declare(self, 'rings')
            self.points = declare(self, 'points')
            self.ratio = declare(self, 'ratio')
            self.finished = False
            self.exit_code = 0
            self._timer = self.create_timer(0.0, self._run_once)

        def _run_once(self):
            self._timer.cancel()
            from hapticsub_ros.calibration_job import calibrate_tissue
            from hapticsub_ros.core.errors import HapticsubError
            try:
                calibrate_tissue(self.tissue, self.scene, output=self.output,
                                 report_dir=self.report_dir, rings=tuple(self.rings),
                                 points=int(self.points), ratio=self.ratio,
                                 log=self.get_logger().info)
            except HapticsubError as exc:
                self.get_logger().error(str(exc))
                self.exit_code = 1
            self.finished = True

    return Calibration()


def main(args=None):
    raise SystemExit(run(make_node, name='calibration', doc=DOC, args=args))
