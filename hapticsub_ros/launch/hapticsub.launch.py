"""Full ROS 2 installs: `ros2 launch hapticsub_ros hapticsub.launch.py scene:=hemisphere`.

Starts the simulation and the device driver from the same bring-up plan as `hapticsub
bringup` (hapticsub_ros/tools/plan.py: namespace, backend, bag_path, params_file, tissue,
scene, instruments, device_names; an inconsistent choice is refused there with one line),
and stops all when one exits. With `instruments:='left right'` one simulation serves both
hands and one driver per instrument runs in its namespace (scripted: the left presses the
contact node, the right the node nearest two element sizes along x). Run the calibration
node first if the tissue has no table for the scene. With `rviz:=true` RViz shows the mesh
and the wrench (config/hapticsub.rviz).

Each node applies the package's DDS transport itself at start (UDPv4 with the reach of
ROS_AUTOMATIC_DISCOVERY_RANGE, unless a profile or transport of the user's is set:
hapticsub_ros/nodes/transport.py, docs/nodes.md "Surviving restarted peers").
"""
import os

from hapticsub_ros.tools.plan import LAUNCH_ARGUMENTS, bringup_plan, launch_choices, \
    node_kwargs


def generate_launch_description():
    # `launch` and `launch_ros` exist on a full ROS install only (no wheels): imported here,
    # so that the plan above stays importable and testable without them.
    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, \
        RegisterEventHandler
    from launch.conditions import IfCondition
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    def nodes(context):
        """The planned nodes (the choices read at launch time), each stopping all when it
        exits."""
        actions = []
        for entry in bringup_plan(**launch_choices(context.launch_configurations)):
            node = Node(**node_kwargs(entry))
            actions += [node, RegisterEventHandler(OnProcessExit(
                target_action=node, on_exit=[EmitEvent(event=Shutdown())]))]
        return actions

    rviz = Node(package='rviz2', executable='rviz2', name='rviz2', output='screen',
                arguments=['-d', os.path.join(get_package_share_directory('hapticsub_ros'),
                                              'config', 'hapticsub.rviz')],
                condition=IfCondition(LaunchConfiguration('rviz')))
    declared = [DeclareLaunchArgument(name, default_value=default, description=text,
                                      **({'choices': choices} if choices else {}))
                for name, default, text, choices in LAUNCH_ARGUMENTS]
    return LaunchDescription(declared + [OpaqueFunction(function=nodes), rviz])
