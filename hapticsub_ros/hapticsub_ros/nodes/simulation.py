"""simulation: runs the subdivided mass-spring model and answers poses with wrenches.

The node class is `nodes/simulation_node.py`, imported only once `--help` is ruled out.
"""
from hapticsub_ros.nodes.runner import run

DOC = ('Loads a scene and a tissue file, runs one haptic step per stylus/pose and publishes\n'
       'tissue/wrench (stamped with the pose it answers), tissue/mesh (only while someone\n'
       'subscribes) and diagnostics. A bad scene or tissue file ends it with a message naming\n'
       'the file and key, before any topic is advertised.')


def make_node():
    from hapticsub_ros.nodes.simulation_node import Simulation
    return Simulation()


def main(args=None):
    raise SystemExit(run(make_node, name='simulation', doc=DOC, args=args))
