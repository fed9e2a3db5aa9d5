# Parameters of the wmr_control nodes, with their defaults (the paper's robot, Table 1, in SI
# units, and a Pololu 37D 50:1 12 V gearmotor). Use it as it is or as a template:
#   tracker --ros-args --params-file config/wmr_control.yaml
#   tracker --ros-args -p params_file:=my_robot.yaml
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

trajectory_publisher:
  ros__parameters:
    trajectory: figure8       # square, figure8, circle or csv:FILE
    time_scale: 1.0
    duration: 0.0             # s; 0: the trajectory's own
    rate: 100.0               # Hz
    lookahead: 0.1            # s
    frame_id: odom

kinematic_controller:
  ros__parameters:
    k_x: 10.0                 # 1/s
    k_y: 64.0                 # 1/m^2
    k_theta: 16.0             # 1/m
    tracked_point: P          # P (axle midpoint) or C (centre of mass, the paper)
    odom_timeout: 0.5         # s
    use_stamped: true

dynamic_controller:
  ros__parameters:
    mode: computed_torque     # computed_torque (config c) or inversion (config b)
    k_p_v: 10.0               # 1/s
    k_p_w: 10.0               # 1/s
    cmd_timeout: 0.5          # s
    odom_timeout: 0.5         # s
    max_v: 0.0                # m/s; 0: no limit
    max_w: 0.0                # rad/s
    max_accel_v: 0.0          # m/s^2
    max_accel_w: 0.0          # rad/s^2
    max_torque: 0.0           # N m per wheel
    feedforward_wait: 0.1     # s
    use_stamped: true

sim_plant:
  ros__parameters:
    model: dynamic            # dynamic or kinematic (config a)
    rate: 100.0               # Hz
    real_time_factor: 1.0     # 0: as fast as possible
    lockstep: true
    lockstep_timeout: 1.0     # s of wall time
    cmd_timeout: 0.5          # s
    encoder:
      counts_per_rev: 3200
      noise: 0.0              # rad
    seed: 0
    measurement: truth        # truth or encoders
    max_substep: 0.001        # s
    publish_clock: true

serial_bridge:
  ros__parameters:
    port: /dev/ttyACM0
    baud: 115200
    telemetry_rate: 100       # Hz, 1 to 250
    watchdog_ms: 200          # ms, 20 to 1000: motors at zero this long after the last duty
    stop_mode: brake          # brake or coast at zero duty (PWM+DIR boards only brake)
    encoder:
      counts_per_rev: 1600    # x2 decoding; 3200 with the firmware built ENCODER=X4
    hello_timeout: 3.0        # s
    link_timeout: 0.5         # s
    reconnect_period: 1.0     # s
    warn_hold: 10.0           # s
