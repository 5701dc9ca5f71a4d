"""The shipped fitted tissues over DDS: each loads in the simulation node by --params-file
(its constants, stiffening and relaxation read-only parameters), and a press sent as poses
reproduces the curve it was fitted to within 3% RMS of the peak, through the subdivided
mesh and its calibrated table."""
import os
import time

import numpy as np
import pytest

from ros_helpers import PACKAGE_DIR
from test_nodes import PoseRig, _call

pytestmark = [pytest.mark.dds, pytest.mark.slow]

CURVES = os.path.join(PACKAGE_DIR, 'config', 'curves')
TISSUES = os.path.join(PACKAGE_DIR, 'config', 'tissues')
H = 1e-3   # the flat patch's haptic step [s]: one pose a step


def _press_poses(curve, radius):
    """(stamps [s], positions (n, 3) [m]) of the press the curve was taken with, one a
    millisecond, 20 ms above the surface first: a timed curve as timed, a press without
    time at 2 mm/s. A ball's pose is its centre (its lowest point at the depth)."""
    if curve.time is not None:
        t = np.arange(0.0, curve.time[-1] + 1e-9, H)
        depth = np.interp(t, curve.time, curve.depth)
    else:
        t = np.arange(0.0, curve.depth.max() / 2e-3 + 1e-9, H)
        depth = np.minimum(t * 2e-3, curve.depth.max())
    lead = 20
    t = np.concatenate([np.arange(-lead, 0) * H, t])
    depth = np.concatenate([np.full(lead, -1e-3), depth])
    pos = np.zeros((len(t), 3))
    pos[:, 2] = radius - depth
    return t, depth, pos


def _send(rig, t, pos, base_sec=100):
    """Publish the poses at about 1 kHz; the answered wrenches by pose index."""
    from geometry_msgs.msg import PoseStamped
    msg = PoseStamped()
    msg.pose.orientation.w = 1.0
    for k in range(len(t)):
        ns = int(round((t[k] - t[0]) * 1e9))
        msg.header.stamp.sec, msg.header.stamp.nanosec = base_sec + ns // 10**9, ns % 10**9
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, pos[k])
        rig.pub.publish(msg)
        if k % 10 == 9:
            time.sleep(0.008)
            rig.spin()
    last = len(t) - 1
    stamp = lambda w: (w.header.stamp.sec - base_sec) * 10**9 + w.header.stamp.nanosec  # noqa
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and not any(
            stamp(w) >= int(round((t[last] - t[0]) * 1e9)) for w in rig.wrenches[-50:]):
        rig.spin()
    out = {}
    for w in rig.wrenches:
        k = int(round(stamp(w) * 1e-9 / H))
        f = w.wrench.force
        out[k] = np.linalg.norm([f.x, f.y, f.z])
    return out


@pytest.mark.parametrize('tissue, csv, radius', [
    ('silicone_phantom', 'silicone_hertz.csv', 0.01),
    ('liver_relaxing', 'liver_exponential_relaxation.csv', 0.0)])
def test_a_fitted_tissue_loaded_by_params_file_presses_its_curve_over_dds(
        ros_context, tmp_path, tissue, csv, radius):
    from rcl_interfaces.srv import GetParameters
    from hapticsub_ros.calibration.curves import read_curve
    from hapticsub_ros.core.files.config import load_tissue
    path = os.path.join(TISSUES, f'{tissue}.yaml')
    law = load_tissue(path).law
    curve = read_curve(os.path.join(CURVES, csv))
    rig = PoseRig(ros_context, f'{tissue}_presser', tmp_path / 'sim.json',
                  args=['--params-file', path], pose_queue_depth=20000,
                  tool_radius_m=radius)
    try:
        rig.wait_matched()
        got = _call(rig.node, rig.spin, GetParameters, '/simulation/get_parameters',
                    GetParameters.Request(names=['tissue.name', 'tissue.home_stiffening',
                                                 'tissue.relaxation_time_s']))
        assert got.values[0].string_value == tissue
        assert got.values[1].double_value == law.home_b > 0.0
        assert got.values[2].double_value == law.relax_tau
        t, depth, pos = _press_poses(curve, radius)
        forces = _send(rig, t, pos)
    finally:
        code, err = rig.close()
    assert code == 0, err
    lead = int(np.sum(t < 0))
    # The simulated force at each of the curve's points: by time (a timed curve) or by
    # depth (a press), from the answered poses only (a pose lost on the way is no step).
    if curve.time is not None:
        index = lead + np.round(curve.time / H).astype(int)
    else:
        index = lead + np.round(curve.depth / 2e-3 / H).astype(int)
    have = [i for i in range(len(index)) if index[i] in forces]
    assert len(have) >= 0.8 * len(index), (len(have), len(index))
    sim = np.array([forces[index[i]] for i in have])
    data = curve.force[have]
    rms = np.sqrt(np.mean((sim - data) ** 2)) / curve.peak
    assert rms < 0.03, f'{100 * rms:.2f}% RMS of the peak'
    if curve.time is not None:   # the hold relaxed, as the curve does
        assert sim[-1] < 0.8 * sim.max()


def test_a_hand_written_relaxing_tissue_file_loads_with_its_values(ros_context, tmp_path):
    """Kh_inf = 20 of Kh = 60 N/m: the node declares the file's values (1 - p does not give
    20 back to the bit, and a parameter that disagrees with the file is refused)."""
    from rcl_interfaces.srv import GetParameters
    path = tmp_path / 'hand.yaml'
    path.write_text('/**:\n  ros__parameters:\n    tissue:\n      name: hand\n'
                    '      home_stiffness: 60.0\n      mesh_stiffness: 60.0\n'
                    '      node_mass: 0.001\n      damping: 0.2\n      home_stiffening: 35.0\n'
                    '      relaxed_home_stiffness: 20.0\n      relaxation_time_s: 1.5\n')
    rig = PoseRig(ros_context, 'hand_tissue_getter', tmp_path / 'sim.json',
                  args=['--params-file', str(path)], rings=0)
    try:
        rig.wait_matched()
        got = _call(rig.node, rig.spin, GetParameters, '/simulation/get_parameters',
                    GetParameters.Request(names=['tissue.relaxed_home_stiffness',
                                                 'tissue.home_stiffening',
                                                 'tissue.mesh_stiffening']))
        assert [v.double_value for v in got.values] == [20.0, 35.0, 0.0]
    finally:
        code, err = rig.close()
    assert code == 0, err
