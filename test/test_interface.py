"""One declaration per node (hapticsub_ros/nodes/interface.py) is what the nodes
declare over DDS, what --help prints and what docs/nodes.md shows."""
import os
import subprocess

import pytest

from hapticsub_ros.nodes import interface
from ros_helpers import ROOT, executable, start, stop, wait_for

# Declared only with the backend that uses them (the driver below runs `scripted`).
CONDITIONAL = {'device_driver': {'bag_path', 'bag_rate', 'bag_pace', 'device_name',
                                  'device_offset_m', 'workspace_scale'},
               'simulation': set()}


def test_docs_tables_are_the_declarations():
    with open(os.path.join(ROOT, 'docs', 'nodes.md')) as fh:
        page = fh.read()
    for name in interface.NODES:
        assert interface.markdown(name) in page, \
            f'docs/nodes.md is stale for {name}: python -m hapticsub_ros.nodes.interface'


@pytest.mark.parametrize('name', list(interface.NODES))
def test_help_lists_every_declared_parameter(name):
    out = subprocess.run([executable(name), '--help'], capture_output=True, text=True,
                         timeout=60).stdout
    for p in interface.NODES[name][0]:
        assert f'  {p.name} ' in out, p.name


@pytest.mark.dds
def test_the_running_nodes_declare_and_publish_what_the_tables_say(ros_context):
    import rclpy
    from rcl_interfaces.srv import DescribeParameters, ListParameters
    from rclpy.executors import SingleThreadedExecutor
    from test_nodes import _call, wait_ready
    probe = rclpy.create_node('interface_probe', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe)
    spin = lambda: executor.spin_once(timeout_sec=0.01)  # noqa: E731
    sim = start([executable('simulation')])
    wait_ready(sim)
    drv = start([executable('device_driver'), '--ros-args', '-p', 'hold_s:=60.0'])
    try:
        for name in ('simulation', 'device_driver'):
            names = _call(probe, spin, ListParameters, f'/{name}/list_parameters',
                          ListParameters.Request()).result.names
            declared = set(names) - {'use_sim_time', 'start_type_description_service'}
            table = interface.table(name)
            assert declared <= set(table), declared - set(table)
            assert set(table) - declared <= CONDITIONAL[name], set(table) - declared
            described = _call(probe, spin, DescribeParameters,
                              f'/{name}/describe_parameters',
                              DescribeParameters.Request(names=sorted(declared))).descriptors
            for d in described:
                assert d.read_only == (not table[d.name].runtime), d.name
            topics = interface.NODES[name][1]

            def published():  # the node may not be in this participant's graph yet
                try:
                    return {n.lstrip('/') for n, _ in
                            probe.get_publisher_names_and_types_by_node(name, '/')}
                except Exception:  # noqa: BLE001 - NodeNameNonExistentError
                    return set()
            assert wait_for(lambda: {t.name.lstrip('/') for t in topics if t.direction == 'out'}
                            <= published(),
                            timeout_s=30, spin=spin)
            if name == 'simulation':  # the "latched" mesh really is transient-local
                from rclpy.qos import DurabilityPolicy
                assert wait_for(lambda: probe.get_publishers_info_by_topic('/tissue/mesh'),
                                timeout_s=30, spin=spin)
                info = probe.get_publishers_info_by_topic('/tissue/mesh')[0]
                assert info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
            pubs = dict(probe.get_publisher_names_and_types_by_node(name, '/'))
            subs = dict(probe.get_subscriber_names_and_types_by_node(name, '/'))
            for t in topics:
                found = pubs if t.direction == 'out' else subs
                assert found.get('/' + t.name.lstrip('/')) == [t.type], (name, t.name, found)
    finally:
        stop(drv)
        stop(sim)
        executor.shutdown()
        probe.destroy_node()
