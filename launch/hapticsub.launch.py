"""Full ROS 2 installs: `ros2 launch hapticsub_ros hapticsub.launch.py scene:=hemisphere`.

Starts the simulation and the device driver with shared scene/tissue parameters (the
`hapticsub bringup` command does the same where `launch` is not installed). Run the
calibration node first if the tissue has no table for the scene.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    scene = LaunchConfiguration('scene')
    tissue = LaunchConfiguration('tissue')
    backend = LaunchConfiguration('backend')
    simulation = Node(package='hapticsub_ros', executable='simulation', name='simulation',
                      output='screen', parameters=[{'scene': scene, 'tissue': tissue}])
    driver = Node(package='hapticsub_ros', executable='device_driver', name='device_driver',
                  output='screen', parameters=[{'scene': scene, 'backend': backend}])
    stop_all = [RegisterEventHandler(OnProcessExit(target_action=node,
                                                   on_exit=[EmitEvent(event=Shutdown())]))
                for node in (simulation, driver)]
    return LaunchDescription([
        DeclareLaunchArgument('scene', default_value='flat_patch'),
        DeclareLaunchArgument('tissue', default_value=''),
        DeclareLaunchArgument('backend', default_value='scripted'),
        simulation, driver, *stop_all])
