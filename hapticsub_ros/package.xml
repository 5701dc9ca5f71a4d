<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hapticsub_ros</name>
  <version>0.2.0</version>
  <description>
    Teleoperated soft-tissue simulation with force feedback: a surface mass-spring model with
    haptic subdivision (Zhang, Payandeh, Dill), a stylus device driver, a simulation node and a
    calibration node.
  </description>
  <maintainer email="maintainers@hapticsub.invalid">hapticsub_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- One exec_depend per import of the package (rosdep keys); test/test_packaging.py reads
       the imports and fails on one that is not declared. The openhaptics backend needs the
       device vendor's OpenHaptics runtime (libHD.so), which has no rosdep key.
       hapticsub_interfaces is this workspace's message package (../hapticsub_interfaces):
       colcon builds it first. -->
  <depend>hapticsub_interfaces</depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>rviz2</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>rosgraph_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
