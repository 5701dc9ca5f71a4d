"""Names kept for one release (hapticsub_ros/nodes/deprecated.py and the Python API), each
working and each warning, over DDS where it is a topic."""
import os
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

from ros_helpers import ROOT, stop, wait_for
from test_nodes import PoseRig, node


def test_old_python_names_still_work_and_warn():
    from hapticsub_ros.core import local_model
    from hapticsub_ros.core.config import load_scene, load_tissue
    from hapticsub_ros.core.simulator import build_simulator
    with pytest.warns(DeprecationWarning, match='LocalForceModel'):
        assert local_model.ContactModel is local_model.LocalForceModel
    scene, tissue = load_scene('flat_patch'), load_tissue('paper_default')
    with pytest.warns(DeprecationWarning, match='contact_kind'):
        sim = build_simulator(scene, tissue, contact_model='node')
    assert sim.contact_kind == 'node'
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        assert build_simulator(scene, tissue, contact_kind='node').contact_kind == 'node'


@pytest.mark.dds
def test_a_driver_of_the_last_release_gets_models_on_the_old_topic(ros_context, tmp_path):
    """A subscriber of tissue/force_model (std_msgs/Float64MultiArray) in the graph: the
    simulation publishes the local force model there too, the same values as on
    tissue/local_force_model, and says that the topic is deprecated."""
    from rclpy.qos import qos_profile_sensor_data
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Float64MultiArray
    from hapticsub_ros.core.local_model import LABEL
    rig = PoseRig(ros_context, 'old_driver', tmp_path / 'sim.json')
    old = []
    rig.node.create_subscription(Float64MultiArray, 'tissue/force_model', old.append,
                                 qos_profile_sensor_data)
    try:
        rig.wait_matched()
        msg = PoseStamped()
        msg.pose.position.z = 0.001
        for k in range(6000):            # up to a minute: the graph is looked at once a second
            if old:
                break
            msg.header.stamp.sec, msg.header.stamp.nanosec = 100, k
            rig.pub.publish(msg)
            time.sleep(0.005)
            rig.spin()
        assert old, 'nothing arrived on the old topic'
        assert old[-1].layout.dim[0].label == LABEL and len(old[-1].data) == 16
    finally:
        code, err = rig.close()
    assert code == 0, err
    assert 'tissue/force_model (std_msgs/Float64MultiArray) is deprecated' in err, err[-2000:]


@pytest.mark.dds
def test_a_simulation_of_the_last_release_is_heard_on_the_old_topic(tmp_path):
    """Only a publisher of tissue/force_model (std_msgs/Float64MultiArray): the driver
    listens there, renders its models (1 N at the hand) and says that the topic is
    deprecated."""
    from hapticsub_ros.tools.relay import read_log
    peer = subprocess.Popen([sys.executable, os.path.join(ROOT, 'test', 'model_peer.py'),
                             'tissue/force_model'], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=dict(os.environ))
    log = tmp_path / 'force.bin'
    driver = None
    try:
        while peer.stdout.readline().strip() != 'up':
            pass
        peer.stdin.write('go\n')
        peer.stdin.flush()
        driver = subprocess.Popen(
            node('device_driver', force_log=str(log), scene="''", trajectory='press',
                 depth=0.0, ramp_s=0.01, hold_s=100000.0, wait_subscribers=0,
                 wait_timeout_s=0.0, passivity=False),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))

        def rendered():
            rec = read_log(log) if log.exists() else None
            return rec is not None and len(rec) > 0 and rec['v'][-1, 5] > 0.99
        assert wait_for(rendered, timeout_s=60.0), 'the old topic\'s models never reached '\
            'the hand'
    finally:
        code, _out, err = stop(driver) if driver is not None else (0, '', '')
        peer.kill()
        peer.wait(10)
    assert code == 0, err
    assert 'tissue/force_model (std_msgs/Float64MultiArray) is deprecated' in err, err[-2000:]
    assert np.isfinite(read_log(log)['v']).all()
