"""simulation: runs the subdivided mass-spring model and answers poses with wrenches."""
from hapticsub_ros.nodes.runner import run

DOC = ('Loads a scene and a tissue file, runs one haptic step per stylus/pose and publishes\n'
       'tissue/wrench, tissue/mesh and diagnostics.')
PARAMS = """  scene            scene name or path (default flat_patch)
  tissue           tissue name or path (default paper_default)
  run_duration_s   stop after this long [s]; 0 = until shut down"""


def make_node():
    from rclpy.node import Node

    from hapticsub_ros.nodes.params import add_run_duration, declare

    class Simulation(Node):
        """The simulation node (full behaviour: issue 5)."""

        def __init__(self):
            super().__init__('simulation')
            self.scene = declare(self, 'scene', 'flat_patch', 'scene name or file',
                                 read_only=True)
            self.tissue = declare(self, 'tissue', 'paper_default', 'tissue name or file',
                                  read_only=True)
            add_run_duration(self)

    return Simulation()


def main(args=None):
    raise SystemExit(run(make_node, name='simulation', doc=DOC, params=PARAMS, args=args))
