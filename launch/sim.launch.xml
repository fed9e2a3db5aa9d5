<!-- The simulated pipeline as separate processes:
       ros2 launch wmr_control sim.launch.xml [trajectory:=square] [params_file:=my_robot.yaml]
       ros2 launch wmr_control sim.launch.xml namespace:=robot1 frame_prefix:=robot1/
     sim_plant is the clock (sim time from 0): every other node runs on it (use_sim_time
     true), and the trajectory starts at sim time 0 (start_time 0). The clock is the robot's
     own: `clock` in the namespace (/clock without one), so several simulated robots share a
     domain, each on its own time. The start pose is that of the tracked point (P by default),
     as the trajectory's default wants it.
     Every node is named in full (name and namespace): launch_ros then writes the arguments
     below under the node's own name, after params_file, so they win over any section of it.
     The same processes with ros2 run are in docs/INTERFACES.md. -->
<launch>
  <arg name="trajectory" default="figure8"
       description="square, figure8, circle, excitation (for identify), umbmark_cw:SIDE, umbmark_ccw:SIDE, csv:FILE (timed waypoints) or path:FILE (a planner's untimed path, timed to the motors)"/>
  <arg name="params_file" default="$(find-pkg-share wmr_control)/config/wmr_control.yaml"
       description="the robot's parameters (calibrate writes one)"/>
  <arg name="mode" default="computed_torque"
       description="dynamic_controller mode: computed_torque (c), inversion (b), adaptive (d)"/>
  <arg name="real_time_factor" default="1.0"
       description="simulated seconds per wall second; 0: as fast as possible"/>
  <arg name="lockstep" default="true"
       description="sim_plant steps only when the command answering its odometry is in"/>
  <arg name="start_x" default="0.0" description="start x of the tracked point [m]"/>
  <arg name="start_y" default="1.0" description="start y of the tracked point [m]"/>
  <arg name="start_theta" default="0.0" description="start heading [rad]"/>
  <arg name="namespace" default="" description="namespace of every node and topic, e.g. robot1"/>
  <arg name="frame_prefix" default=""
       description="prefix of every frame id, e.g. robot1/ (with namespace, for several robots)"/>

  <node pkg="wmr_control" exec="trajectory_publisher" name="trajectory_publisher"
        namespace="$(var namespace)">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="true"/>
    <param name="trajectory" value="$(var trajectory)"/>
    <param name="start_time" value="0.0"/>
    <param name="frame_prefix" value="$(var frame_prefix)"/>
    <remap from="/clock" to="clock"/>
  </node>
  <node pkg="wmr_control" exec="kinematic_controller" name="kinematic_controller"
        namespace="$(var namespace)">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="true"/>
    <param name="frame_prefix" value="$(var frame_prefix)"/>
    <remap from="/clock" to="clock"/>
  </node>
  <node pkg="wmr_control" exec="dynamic_controller" name="dynamic_controller"
        namespace="$(var namespace)">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="true"/>
    <param name="mode" value="$(var mode)"/>
    <remap from="/clock" to="clock"/>
  </node>
  <node pkg="wmr_control" exec="sim_plant" name="sim_plant" namespace="$(var namespace)">
    <param from="$(var params_file)"/>
    <param name="real_time_factor" value="$(var real_time_factor)"/>
    <param name="lockstep" value="$(var lockstep)"/>
    <param name="start.x" value="$(var start_x)"/>
    <param name="start.y" value="$(var start_y)"/>
    <param name="start.theta" value="$(var start_theta)"/>
    <param name="frame_prefix" value="$(var frame_prefix)"/>
    <remap from="/clock" to="clock"/>
  </node>
</launch>
