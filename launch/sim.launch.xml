<!-- The simulated pipeline as separate processes:
       ros2 launch wmr_control sim.launch.xml [trajectory:=square] [params_file:=my_robot.yaml]
     sim_plant is the clock (/clock, sim time from 0): every other node runs on it
     (use_sim_time true), and the trajectory starts at sim time 0 (start_time 0). The start
     pose is that of the tracked point (P by default), as the trajectory's default wants it.
     The same processes with ros2 run are in docs/INTERFACES.md. -->
<launch>
  <arg name="trajectory" default="figure8" description="square, figure8, circle or csv:FILE"/>
  <arg name="params_file" default="$(find-pkg-share wmr_control)/config/wmr_control.yaml"
       description="robot, motor and node parameters"/>
  <arg name="mode" default="computed_torque"
       description="dynamic_controller mode: computed_torque (c), inversion (b), adaptive (d)"/>
  <arg name="real_time_factor" default="1.0" description="0: as fast as possible"/>
  <arg name="start_x" default="0.0"/>
  <arg name="start_y" default="1.0"/>
  <arg name="start_theta" default="0.0"/>

  <node pkg="wmr_control" exec="trajectory_publisher" name="trajectory_publisher">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="true"/>
    <param name="trajectory" value="$(var trajectory)"/>
    <param name="start_time" value="0.0"/>
  </node>
  <node pkg="wmr_control" exec="kinematic_controller" name="kinematic_controller">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="true"/>
  </node>
  <node pkg="wmr_control" exec="dynamic_controller" name="dynamic_controller">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="true"/>
    <param name="mode" value="$(var mode)"/>
  </node>
  <node pkg="wmr_control" exec="sim_plant" name="sim_plant">
    <param from="$(var params_file)"/>
    <param name="real_time_factor" value="$(var real_time_factor)"/>
    <param name="start.x" value="$(var start_x)"/>
    <param name="start.y" value="$(var start_y)"/>
    <param name="start.theta" value="$(var start_theta)"/>
  </node>
</launch>
