<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wmr_control</name>
  <version>0.1.0</version>
  <description>
    Trajectory tracking for low-cost differential-drive robots with no motor controller of
    their own: a Kanayama kinematic controller, a computed-torque dynamic controller, a
    simulated plant, and an Arduino serial bridge.
  </description>
  <maintainer email="wmr-control@example.com">wmr_control developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every key resolves with rosdep (docs/INTERFACES.md, "Installing with rosdep", lists
       them and the command; a test checks this file against that list).
       python3-foxglove-sdk-pip has no rosdistro key yet: rosdep/wmr_control.yaml gives it a
       pip rule (add that file to rosdep's sources as INTERFACES.md shows).
       XML forbids two hyphens in a row inside a comment: write no command options here. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>launch_xml</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>
  <exec_depend>python-cobs-pip</exec_depend>
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <exec_depend>python3-numba-pip</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-scipy</test_depend>
  <test_depend>python3-websockets</test_depend>
  <test_depend>python3-protobuf</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
