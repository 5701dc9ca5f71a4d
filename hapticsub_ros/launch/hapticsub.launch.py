"""Full ROS 2 installs: `ros2 launch hapticsub_ros hapticsub.launch.py scene:=hemisphere`.

Starts the simulation and the device driver with the same choices as `hapticsub bringup`
(namespace, backend, bag_path, params_file, tissue, scene), and stops both when either
exits. Run the calibration node first if the tissue has no table for the scene. With
`rviz:=true` RViz shows the mesh and the wrench (config/hapticsub.rviz).

Each node applies the package's DDS transport itself at start (UDPv4 with the reach of
ROS_AUTOMATIC_DISCOVERY_RANGE, unless a profile or transport of the user's is set:
hapticsub_ros/nodes/transport.py, docs/nodes.md "Surviving restarted peers").
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration, PythonExpression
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
)


def generate_launch_description():
    arg = LaunchConfiguration
    params_file = arg('params_file')
    sim_params = [{'scene': arg('scene'), 'tissue': arg('tissue')}]
    simulation = Node(
        package='hapticsub_ros', executable='simulation', name='simulation',
        namespace=arg('namespace'), output='screen',
        # A params file first, then the explicit choices over it.
        parameters=[params_file] + sim_params,
        condition=IfCondition(PythonExpression(["'", params_file, "' != ''"])))
    simulation_plain = Node(
        package='hapticsub_ros', executable='simulation', name='simulation',
        namespace=arg('namespace'), output='screen', parameters=sim_params,
        condition=IfCondition(PythonExpression(["'", params_file, "' == ''"])))
    driver = Node(package='hapticsub_ros', executable='device_driver', name='device_driver',
                  namespace=arg('namespace'), output='screen',
                  parameters=[{'scene': arg('scene'), 'backend': arg('backend'),
                               'bag_path': arg('bag_path')}])
    rviz = Node(package='rviz2', executable='rviz2', name='rviz2', output='screen',
                arguments=['-d', os.path.join(get_package_share_directory('hapticsub_ros'),
                                              'config', 'hapticsub.rviz')],
                condition=IfCondition(arg('rviz')))
    stop_all = [RegisterEventHandler(OnProcessExit(target_action=node,
                                                   on_exit=[EmitEvent(event=Shutdown())]))
                for node in (simulation, simulation_plain, driver)]
    declared = [DeclareLaunchArgument(name, default_value=default, description=text,
                                      **({'choices': choices} if choices else {}))
                for name, default, text, choices in ARGUMENTS]
    return LaunchDescription(declared + [simulation, simulation_plain, driver, rviz,
                                         *stop_all])
