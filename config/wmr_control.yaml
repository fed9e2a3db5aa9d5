# The robot's parameters (the paper's robot, Table 1, in SI units, and a Pololu 37D 50:1 12 V
# gearmotor), shared by every node: the same names in each, under /**. Use it as it is or as a
# template (`calibrate` writes one in this form for your robot):
#   ros2 launch wmr_control sim.launch.xml params_file:=my_robot.yaml
#   tracker --ros-args --params-file config/wmr_control.yaml
#   tracker --ros-args -p params_file:=my_robot.yaml
#
# Node parameters (gains, rates, timeouts, ports) keep the defaults the nodes declare
# (docs/INTERFACES.md lists them; `ros2 param describe` shows each) and are set with launch
# arguments or -p. This file names no node on purpose: rcl gives a key under a node's own
# section precedence over every /** key and over `-p NAME:=VALUE`, so a node section here
# would silently win over the command line. To keep a node setting in your own file anyway,
# give it a section of its node's name, as a namespace-proof pattern:
#   /**/kinematic_controller:
#     ros__parameters:
#       k_x: 12.0
# (the launch files' arguments still win over it: they name each node in full).
/**:
  ros__parameters:
    robot:
      mass: 10.0              # kg
      inertia: 5.0            # kg m^2, about the centre of mass
      wheel_radius: 0.05      # m
      half_track: 0.5         # m, wheel to axle midpoint
      com_offset: 0.05        # m, axle midpoint P forward to the centre of mass C
      viscous_friction: 0.0   # N m per rad/s, per wheel
      coulomb_friction: 0.0   # N m, per wheel
    motor:
      resistance: 2.18        # ohm
      torque_constant: 0.01104      # N m/A at the motor shaft
      back_emf_constant: 0.01104    # V s/rad at the motor shaft
      gear_ratio: 50.0
      efficiency: 0.68
      battery_voltage: 12.0   # V
      deadband: 0.0           # duty
      max_duty: 1.0
      max_current: 0.0        # A per motor; 0: no limit. On a robot: the driver's continuous
                              # rating (MD10C 10, TB6612FNG 1.2, L298N 2; firmware/README.md)
