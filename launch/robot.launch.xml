<!-- The real robot: the Arduino with firmware/wmr_firmware on a serial port.
       ros2 launch wmr_control robot.launch.xml port:=/dev/ttyACM0 [trajectory:=square]
     Everything runs on wall time (no use_sim_time); the trajectory starts when
     trajectory_publisher does, and the robot is assumed placed at the trajectory's start
     pose (serial_bridge's start.*; the tracked point P). The odometry is counted from the
     encoders, so its twist is each period's mean (odom_speeds period_mean). -->
<launch>
  <arg name="port" default="/dev/ttyACM0" description="the Arduino's serial port"/>
  <arg name="trajectory" default="figure8" description="square, figure8, circle or csv:FILE"/>
  <arg name="params_file" default="$(find-pkg-share wmr_control)/config/wmr_control.yaml"
       description="robot, motor and node parameters (calibrate writes one)"/>
  <arg name="mode" default="computed_torque"
       description="dynamic_controller mode: computed_torque (c), inversion (b), adaptive (d)"/>
  <arg name="start_x" default="0.0"/>
  <arg name="start_y" default="1.0"/>
  <arg name="start_theta" default="0.0"/>

  <node pkg="wmr_control" exec="serial_bridge" name="serial_bridge">
    <param from="$(var params_file)"/>
    <param name="port" value="$(var port)"/>
    <param name="start.x" value="$(var start_x)"/>
    <param name="start.y" value="$(var start_y)"/>
    <param name="start.theta" value="$(var start_theta)"/>
  </node>
  <node pkg="wmr_control" exec="trajectory_publisher" name="trajectory_publisher">
    <param from="$(var params_file)"/>
    <param name="trajectory" value="$(var trajectory)"/>
  </node>
  <node pkg="wmr_control" exec="kinematic_controller" name="kinematic_controller">
    <param from="$(var params_file)"/>
  </node>
  <node pkg="wmr_control" exec="dynamic_controller" name="dynamic_controller">
    <param from="$(var params_file)"/>
    <param name="mode" value="$(var mode)"/>
    <param name="odom_speeds" value="period_mean"/>
  </node>
</launch>
