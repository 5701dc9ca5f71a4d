"""calibration: writes the look-up table of a tissue as a ROS 2 parameter file.

The node class is `nodes/calibration_node.py`, imported only once `--help` is ruled out.
"""
from hapticsub_ros.nodes.runner import run

DOC = ("Calibrates K'h(x), K'm(x) of the subdivided area for a tissue on a scene and writes\n"
       'the tissue parameter file; exits 0 when the file is written, 1 with a message if not.')


def make_node():
    from hapticsub_ros.nodes.calibration_node import Calibration
    return Calibration()


def main(args=None):
    raise SystemExit(run(make_node, name='calibration', doc=DOC, args=args))
