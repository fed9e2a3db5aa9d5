<!-- The real robot: the Arduino with firmware/wmr_firmware on a serial port.
       ros2 launch wmr_control robot.launch.xml port:=/dev/ttyACM0 [trajectory:=square]
     Everything runs on wall time (no use_sim_time); the trajectory starts when
     trajectory_publisher does, and the robot is assumed placed at the trajectory's start
     pose (serial_bridge's start.*; the tracked point P). The odometry is counted from the
     encoders, so its twist is each period's mean (odom_speeds period_mean), and a wheel
     command acts about one telemetry period (10 ms) after the odometry it answers: a
     driver's command (teleop, Nav2) compares the odometry with its profile that long ago
     (cmd_vel.link_delay).
     Every node is named in full (name and namespace): launch_ros then writes the arguments
     below under the node's own name, after params_file, so they win over any section of it. -->
<launch>
  <arg name="port" default="/dev/ttyACM0" description="the Arduino's serial port"/>
  <arg name="trajectory" default="figure8"
       description="square, figure8, circle, excitation (for identify), umbmark_cw:SIDE, umbmark_ccw:SIDE, csv:FILE (timed waypoints) or path:FILE (a planner's untimed path, timed to the motors)"/>
  <arg name="params_file" default="$(find-pkg-share wmr_control)/config/wmr_control.yaml"
       description="the robot's parameters (calibrate writes one)"/>
  <arg name="mode" default="computed_torque"
       description="dynamic_controller mode: computed_torque (c), inversion (b), adaptive (d)"/>
  <arg name="start_x" default="0.0" description="start x of the tracked point [m]"/>
  <arg name="start_y" default="1.0" description="start y of the tracked point [m]"/>
  <arg name="start_theta" default="0.0" description="start heading [rad]"/>
  <arg name="namespace" default="" description="namespace of every node and topic, e.g. robot1"/>
  <arg name="frame_prefix" default=""
       description="prefix of every frame id, e.g. robot1/ (with namespace, for several robots)"/>

  <node pkg="wmr_control" exec="serial_bridge" name="serial_bridge" namespace="$(var namespace)">
    <param from="$(var params_file)"/>
    <param name="port" value="$(var port)"/>
    <param name="start.x" value="$(var start_x)"/>
    <param name="start.y" value="$(var start_y)"/>
    <param name="start.theta" value="$(var start_theta)"/>
    <param name="frame_prefix" value="$(var frame_prefix)"/>
  </node>
  <node pkg="wmr_control" exec="trajectory_publisher" name="trajectory_publisher"
        namespace="$(var namespace)">
    <param from="$(var params_file)"/>
    <param name="trajectory" value="$(var trajectory)"/>
    <param name="frame_prefix" value="$(var frame_prefix)"/>
  </node>
  <node pkg="wmr_control" exec="kinematic_controller" name="kinematic_controller"
        namespace="$(var namespace)">
    <param from="$(var params_file)"/>
    <param name="frame_prefix" value="$(var frame_prefix)"/>
  </node>
  <node pkg="wmr_control" exec="dynamic_controller" name="dynamic_controller"
        namespace="$(var namespace)">
    <param from="$(var params_file)"/>
    <param name="mode" value="$(var mode)"/>
    <param name="odom_speeds" value="period_mean"/>
    <param name="cmd_vel.link_delay" value="0.01"/>
  </node>
</launch>
