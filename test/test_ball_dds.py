"""The ball-tipped tool over DDS: the radius set through a scene file and through the
simulation's `tool_radius_m`, a press on the 2-ring subdivided patch (the shipped ball
table) answered with the ball's wrench and a mesh the ball does not enter."""
import time

import numpy as np
import pytest

from test_nodes import PoseRig

pytestmark = [pytest.mark.dds, pytest.mark.slow]

RADIUS = 0.02      # [m], 2/3 of the flat patch's element
DEPTH = 0.012      # [m], the ball's lowest point below the rest surface


def _centres():
    """The ball's centre along a press at the flat patch's contact node (at the origin):
    down from 2 mm above the surface in 500 poses, held for 700."""
    top, bottom = RADIUS + 0.002, RADIUS - DEPTH
    return [np.array([0.0, 0.0, top + (bottom - top) * min(1.0, k / 500)])
            for k in range(1200)]


def _press(rig, markers):
    """Send the press at about 1 kHz; the wrench of the last pose [N] and the last mesh's
    points."""
    from geometry_msgs.msg import PoseStamped
    rig.wait_matched()
    msg = PoseStamped()
    for k, centre in enumerate(_centres()):
        msg.header.stamp.sec, msg.header.stamp.nanosec = 100, k * 1_000_000
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, centre)
        msg.pose.orientation.w = 1.0
        rig.pub.publish(msg)
        time.sleep(0.001)
        rig.spin()
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and not (
            rig.wrenches and rig.wrenches[-1].header.stamp.nanosec == 1199 * 1_000_000):
        rig.spin()
    for _ in range(200):      # the mesh of the held press (30 Hz)
        rig.spin()
    f = rig.wrenches[-1].wrench.force
    points = np.array([[p.x, p.y, p.z] for p in markers[-1].points])
    return np.array([f.x, f.y, f.z]), points


def _offline(scene_name):
    from hapticsub_ros.core.files.config import load_scene, load_tissue
    from hapticsub_ros.core.sim.simulator import build_simulator
    scene = load_scene(scene_name)
    sim = build_simulator(scene, load_tissue(scene.tissue), tool_radius=RADIUS)
    for centre in _centres():
        force = sim.step(centre)
    return force


@pytest.mark.parametrize('how', ['scene_file', 'parameter'])
def test_a_ball_press_over_dds_gives_the_balls_wrench_and_mesh(ros_context, tmp_path, how):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from visualization_msgs.msg import Marker
    if how == 'scene_file':
        scene = tmp_path / 'ball_patch.yaml'
        scene.write_text('scene:\n  name: flat_patch\n  geometry: {type: flat_patch, rings: 6, '
                         'element_size: 0.03}\n  tissue: paper_default\n  rings: 2\n'
                         f'  tool: {{radius: {RADIUS}}}\n  outputs: {{mesh: true}}\n')
        params = {'scene': str(scene)}
    else:
        params = {'tool_radius_m': RADIUS}
    rig = PoseRig(ros_context, f'ball_{how}', tmp_path / 'sim.json', **params)
    markers = []
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    rig.node.create_subscription(Marker, 'tissue/mesh', markers.append, latched)
    try:
        force, points = _press(rig, markers)
    finally:
        code, err = rig.close()
    assert code == 0, err[-3000:]
    expected = _offline('flat_patch')
    # Settled by the end of the hold: the same force as offline whatever poses a loaded
    # machine's queue dropped on the way.
    assert np.linalg.norm(force - expected) <= 1e-3 * np.linalg.norm(expected), \
        (force, expected)
    assert expected[2] > 0.5
    assert len(points) > 3 * 216     # more triangles than the coarse mesh has (216)
    centre = _centres()[-1]
    assert np.linalg.norm(points - centre, axis=1).min() >= RADIUS - 1e-4
