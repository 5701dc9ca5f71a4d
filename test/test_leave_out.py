"""What a scene does not need is not built, imported, compiled or published."""
import subprocess
import sys
import time

import pytest

from hapticsub_ros.core.step.integrators import Stepper

from meshes import patch
from ros_helpers import executable, start, stop, wait_for


COMPILED = """
import numpy as np
from hapticsub_ros.core.step import integrators
from hapticsub_ros.core.files.config import load_scene, load_tissue
from hapticsub_ros.core.sim.simulator import build_simulator
sim = build_simulator(load_scene('flat_patch'), load_tissue('paper_default'))
for k in range(300):
    sim.step(np.array([0.0, 0.0, 0.001 - 0.01 * min(1.0, k / 100)]))
print(sim.config.stepper.method, len(integrators.symplectic_steps.signatures),
      len(integrators.implicit_step.signatures))
"""


def test_an_integrator_the_scene_does_not_use_is_never_compiled():
    out = subprocess.run([sys.executable, '-c', COMPILED], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    method, symplectic, implicit = out.stdout.split()
    assert method == 'symplectic' and int(symplectic) >= 1 and int(implicit) == 0


def test_no_damping_term_when_damping_is_zero():
    assert not Stepper(patch(2, damping=0.0)).damped
    assert Stepper(patch(2, damping=0.1)).damped
    # Undamped symplectic Euler conserves a shadow energy: no decay over many periods.
    from hapticsub_ros.core.springs import mesh_energy
    m = patch(2, damping=0.0)
    m.node_pos[3, 2] += 1e-3
    st = Stepper(m, 1e-3, method='symplectic')
    e0 = sum(mesh_energy(m))
    for _ in range(2000):
        st.step()
    assert sum(mesh_energy(m)) == pytest.approx(e0, rel=0.05)


@pytest.mark.dds
def test_a_scene_without_mesh_output_publishes_no_mesh(ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from visualization_msgs.msg import Marker

    watcher = rclpy.create_node('mesh_watcher', context=ros_context)
    got = []
    watcher.create_subscription(Marker, 'tissue/mesh', got.append,
                                QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(watcher)
    proc = start([executable('simulation'), '--ros-args', '-p', 'scene:=haptics_only'])
    try:
        spin = lambda: executor.spin_once(timeout_sec=0.05)  # noqa: E731
        assert wait_for(lambda: any('/tissue/wrench' == t for t, _ in
                                    watcher.get_topic_names_and_types()), timeout_s=60,
                        spin=spin)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            spin()
        publishers = watcher.count_publishers('tissue/mesh')
    finally:
        code, _out, err = stop(proc)
        executor.shutdown()
        watcher.destroy_node()
    assert code == 0, err
    # Our own subscription shows in the graph; no publisher of it may exist.
    assert publishers == 0 and not got
