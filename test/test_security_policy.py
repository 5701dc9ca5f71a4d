"""The shipped SROS2 policy (config/security/hapticsub.policy.xml) against the nodes.

The policy is what closes the force path on a lab network (docs/safety.md, "Who can reach the
force path"): deny by default, each node allowed exactly its own endpoints, the force path
(poses in, wrenches and force models out, the safety parameters, enable_force, reset) open to
no other enclave but the operator's services. The wheels' Fast DDS has no security plugins,
so the policy cannot be enforced here; these tests keep it true to the nodes as they are: the
declared interface (nodes/interface.py) and the endpoints the running nodes really make.
"""
import os
import xml.etree.ElementTree as ElementTree

import pytest

from ros_helpers import PACKAGE_DIR, executable, start, stop, wait_for

POLICY = os.path.join(PACKAGE_DIR, 'config', 'security', 'hapticsub.policy.xml')
ENCLAVES = {'simulation': '/hapticsub/simulation', 'device_driver': '/hapticsub/device_driver'}
# The endpoints only a node of the package may serve or publish: the force path.
FORCE_PATH = {
    ('publish', '/stylus/pose'): 'device_driver',
    ('publish', '/stylus/buttons'): 'device_driver',
    ('publish', '/tissue/wrench'): 'simulation',
    ('publish', '/tissue/local_force_model'): 'simulation',
}


def expand(name, ns, node):
    """A policy name as ROS resolves it: ~ is the node's name, relative names sit under ns."""
    if name.startswith('~'):
        name = f'{ns.rstrip("/")}/{node}{name[1:]}'
    elif not name.startswith('/'):
        name = f'{ns.rstrip("/")}/{name}'
    return name


def rules():
    """{enclave path: {(permission, fully qualified name)}} of the policy file, where the
    permission is publish, subscribe, reply or request (ALLOW only; the file has no DENY)."""
    root = ElementTree.parse(POLICY).getroot()
    assert root.tag == 'policy' and root.get('version') == '0.2.0'
    out = {}
    for enclave in root.iter('enclave'):
        allowed = out.setdefault(enclave.get('path'), set())
        for profile in enclave.iter('profile'):
            ns, node = profile.get('ns'), profile.get('node')
            for group in profile:
                assert set(group.attrib.values()) == {'ALLOW'}, group.attrib
                for child in group:
                    for permission in group.attrib:
                        allowed.add((permission, expand(child.text.strip(), ns, node)))
    return out


def test_every_declared_topic_of_a_node_is_allowed_to_its_enclave_only_as_declared():
    from hapticsub_ros.nodes.interface import NODES
    allowed = rules()
    for node, enclave in ENCLAVES.items():
        for topic in NODES[node][1]:
            permission = 'publish' if topic.direction == 'out' else 'subscribe'
            name = expand(topic.name, '/', node)
            assert (permission, name) in allowed[enclave], (node, permission, name)


def test_only_the_package_s_nodes_reach_the_force_path_and_nobody_publishes_clock():
    allowed = rules()
    for (permission, name), owner in FORCE_PATH.items():
        holders = {path for path, got in allowed.items() if (permission, name) in got}
        assert holders == {ENCLAVES[owner]}, (name, holders)
    for node in ENCLAVES:
        for service in ('set_parameters', 'set_parameters_atomically'):
            name = f'/{node}/{service}'
            callers = {path for path, got in allowed.items() if ('request', name) in got}
            assert callers <= {'/hapticsub/operator'}, (name, callers)
    assert not any(('publish', '/clock') in got for got in allowed.values())


@pytest.mark.dds
@pytest.mark.slow
def test_the_running_nodes_endpoints_are_all_in_the_policy(ros_context):
    """Start both nodes as a user does and compare the graph with the policy: a topic or
    service the nodes make that the policy lacks would be refused under SROS2."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    probe = rclpy.create_node('policy_probe', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe)
    spin = lambda: executor.spin_once(timeout_sec=0.05)  # noqa: E731
    procs = [start([executable('simulation'), '--ros-args', '-p', 'scene:=flat_patch']),
             start([executable('device_driver'), '--ros-args', '-p', 'hold_s:=60.0'])]
    allowed = rules()
    try:
        names = lambda: probe.get_node_names()  # noqa: E731
        assert wait_for(lambda: {'simulation', 'device_driver'} <= set(names()),
                        timeout_s=60.0, spin=spin), names()
        for node, enclave in ENCLAVES.items():
            graph = {
                'publish': probe.get_publisher_names_and_types_by_node(node, '/'),
                'subscribe': probe.get_subscriber_names_and_types_by_node(node, '/'),
                'reply': probe.get_service_names_and_types_by_node(node, '/'),
            }
            for permission, endpoints in graph.items():
                for name, _types in endpoints:
                    assert (permission, name) in allowed[enclave], (node, permission, name)
            assert any(n == f'/{node}/set_parameters' for n, _ in graph['reply'])
    finally:
        for proc in procs:
            stop(proc)
        executor.shutdown()
        probe.destroy_node()
