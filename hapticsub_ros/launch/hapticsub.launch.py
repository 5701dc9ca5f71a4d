"""Full ROS 2 installs: `ros2 launch hapticsub_ros hapticsub.launch.py scene:=hemisphere`.

Starts the simulation and the device driver with the same choices as `hapticsub bringup`
(namespace, backend, bag_path, params_file, tissue, scene, instruments), and stops all when
one exits. With `instruments:='left right'` one simulation serves both hands and one driver
per instrument runs in its namespace (scripted: the left presses the contact node, the
right the node nearest two element sizes along x, as `hapticsub bringup --instruments`). Run the calibration node first if the tissue has no table for the scene. With
`rviz:=true` RViz shows the mesh and the wrench (config/hapticsub.rviz).

Each node applies the package's DDS transport itself at start (UDPv4 with the reach of
ROS_AUTOMATIC_DISCOVERY_RANGE, unless a profile or transport of the user's is set:
hapticsub_ros/nodes/transport.py, docs/nodes.md "Surviving restarted peers").
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, \
    RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

ARGUMENTS = (
    ('namespace', '', 'ROS namespace of the device pair (/left, /right): topics, frames and '
     'services go under it', None),
    ('backend', 'scripted', 'stylus backend of the device driver',
     ['scripted', 'bag', 'openhaptics']),
    ('bag_path', '', 'rosbag2 folder to replay with backend:=bag', None),
    ('params_file', '', 'a ROS parameter file for the simulation, e.g. a tissue file '
     '(config/tissues/NAME.yaml); empty: none', None),
    ('tissue', '', "tissue name or file ('' = the scene's, or the params_file's tissue)", None),
    ('scene', 'flat_patch', 'scene name (flat_patch, hemisphere, organ_cap, haptics_only) or '
     'file', None),
    ('rviz', 'false', 'also start RViz with config/hapticsub.rviz', ['true', 'false']),
    ('instruments', '', "several instruments on one tissue, names separated by spaces "
     "('left right'); empty: one stylus", None),
    ('device_names', '', 'with backend:=openhaptics and instruments: the device of each, '
     'separated by spaces', None),
)


def _stop_all_when(node):
    return RegisterEventHandler(OnProcessExit(target_action=node,
                                              on_exit=[EmitEvent(event=Shutdown())]))


def _nodes(context):
    """The simulation and one device driver, or one driver per instrument in its
    namespace (the choices read at launch time), each stopping all when it exits."""
    config = context.launch_configurations
    names = config.get('instruments', '').split()
    devices = config.get('device_names', '').split()
    namespace = config.get('namespace', '')
    sim_params = {'scene': config['scene'], 'tissue': config['tissue'],
                  'instruments': names or ['']}
    params_file = config.get('params_file', '')
    # A params file first, then the explicit choices over it.
    simulation = Node(package='hapticsub_ros', executable='simulation', name='simulation',
                      namespace=namespace, output='screen',
                      parameters=([params_file] if params_file else []) + [sim_params])
    base = {'scene': config['scene'], 'backend': config['backend'],
            'bag_path': config['bag_path']}
    plan = [(namespace, base)]
    if names:
        from hapticsub_ros.tools.cli import press_place
        plan = []
        for k, name in enumerate(names):
            params = dict(base)
            if config['backend'] == 'scripted':
                params['press_at_m'] = press_place(config['scene'], k)
            elif config['backend'] == 'openhaptics' and k < len(devices):
                params['device_name'] = devices[k]
            plan.append((f"{namespace.rstrip('/')}/{name}", params))
    actions = [simulation, _stop_all_when(simulation)]
    for ns, params in plan:
        driver = Node(package='hapticsub_ros', executable='device_driver',
                      name='device_driver', namespace=ns, output='screen',
                      parameters=[params])
        actions += [driver, _stop_all_when(driver)]
    return actions


def generate_launch_description():
    arg = LaunchConfiguration
    rviz = Node(package='rviz2', executable='rviz2', name='rviz2', output='screen',
                arguments=['-d', os.path.join(get_package_share_directory('hapticsub_ros'),
                                              'config', 'hapticsub.rviz')],
                condition=IfCondition(arg('rviz')))
    declared = [DeclareLaunchArgument(name, default_value=default, description=text,
                                      **({'choices': choices} if choices else {}))
                for name, default, text, choices in ARGUMENTS]
    return LaunchDescription(declared + [OpaqueFunction(function=_nodes), rviz])
