"""The calibration node class: one run of the calibration job, then it finishes.

Imported by `nodes/calibration.py`'s main() only after `--help` (this module imports rclpy).
"""
import sys

from rclpy.node import Node

from hapticsub_ros.calibration.job import calibrate_tissue
from hapticsub_ros.calibration.progress import Progress
from hapticsub_ros.core.files.config import load_tissue
from hapticsub_ros.core.errors import HapticsubError
from hapticsub_ros.nodes import interface
from hapticsub_ros.nodes.params import declare, declare_tissue, resolve_tissue
from hapticsub_ros.nodes.runner import interrupted


class Calibration(Node):
    """Runs one calibration (the same job as `hapticsub calibrate`), then finishes."""

    def __init__(self):
        super().__init__('calibration')
        self.interface = interface.table('calibration')
        name = declare(self, 'tissue')
        self.tissue = resolve_tissue(self, name, sys.argv) or 'paper_default'
        declare_tissue(self, load_tissue(self.tissue))
        self.scene = declare(self, 'scene')
        self.output = declare(self, 'output')
        self.report_dir = declare(self, 'report_dir')
        self.rings = declare(self, 'rings')
        self.points = declare(self, 'points')
        self.ratio = declare(self, 'ratio')
        self.tool_radii = declare(self, 'tool_radius')
        self.finished = False
        self.exit_code = 0
        self._timer = self.create_timer(0.0, self._run_once)

    def _run_once(self):
        self._timer.cancel()
        try:
            log = self.get_logger().info
            calibrate_tissue(self.tissue, self.scene, output=self.output,
                             report_dir=self.report_dir, rings=tuple(self.rings),
                             points=int(self.points), ratio=self.ratio, log=log,
                             tool_radii=tuple(self.tool_radii),
                             progress=Progress(log, bar=False, cancelled=interrupted))
        except HapticsubError as exc:
            self.get_logger().error(str(exc))
            self.exit_code = 1
        except KeyboardInterrupt:   # progress.Interrupted: a Ctrl-C reached the node
            self.get_logger().warning('calibration interrupted; nothing was written')
            self.exit_code = 130
        self.finished = True
