/* The project's robot plant in C, for the simavr harness: a port of wmr_sim/plant.py (the
 * rigid body of eq. 38 driven by two DC motors through a driver with dead band, duty limit
 * and current limit, viscous and Coulomb friction at each wheel), integrated the same way
 * (duty held over each step, classical RK4 in sub-steps of at most max_substep_s). A test
 * holds it to plant.py within 1e-9 on the same duty profile (test/test_hil_plant.py).
 *
 * State x[6] = x_m, y_m, theta_rad (not wrapped), v_m_s, w_rad_s, distance_m of the axle
 * midpoint P; inputs are right then left, as in plant.py.
 *
 * The robot moves on its true wheels (truth.right_wheel_radius, truth.left_wheel_radius,
 * truth.half_track; 0: the nominal robot.wheel_radius / robot.half_track), as plant.py's
 * TrueGeometry: the host's odometry, which knows only the nominal ones, drifts as a robot's.
 */
#ifndef WMR_SIM_PLANT_H
#define WMR_SIM_PLANT_H

typedef struct {
  /* RobotParams */
  double mass_kg, inertia_kg_m2, wheel_radius_m, half_track_m, com_offset_m;
  double viscous_friction_N_m_s, coulomb_friction_N_m, coulomb_speed_rad_s;
  double wheel_diameter_ratio;  /* right over left; wheel_radius_m is their mean */
  /* MotorParams */
  double armature_resistance_ohm, torque_constant_N_m_per_A, back_emf_constant_V_s_per_rad;
  double gear_ratio, gearbox_efficiency, battery_voltage_V, deadband_duty, max_duty;
  double max_current_A, battery_resistance_ohm;
  /* TrueGeometry (0: nominal) */
  double true_right_wheel_radius_m, true_left_wheel_radius_m, true_half_track_m;
} plant_params_t;

typedef struct {
  plant_params_t params;
  double gain, emf, inertia_p, max_torque;  /* derived, as plant.py's _Model */
  double r_right, r_left, half_track;       /* the true wheels */
  int equal_wheels;
  double x[6];
  double start_theta;
  double max_substep_s;
  double battery_V;   /* at the battery's terminals: sags with the motors' current */
} plant_t;

/* The defaults of RobotParams and MotorParams. */
void plant_default_params(plant_params_t *params);

/* Set one parameter by its ROS name (robot.mass, motor.resistance, ...); 0 if unknown. */
int plant_set_param(plant_params_t *params, const char *name, double value);

void plant_init(plant_t *plant, const plant_params_t *params, double x, double y, double theta,
                double max_substep_s);

/* Advance dt_s seconds with the duties held. coast_right/left: that motor's bridge is open
 * (no current, so no motor torque; friction still acts). */
void plant_step(plant_t *plant, double dt_s, double u_right, double u_left, int coast_right,
                int coast_left);

/* True wheel angles since the start [rad] (what the encoders count), right then left. */
void plant_wheel_angles(const plant_t *plant, double *right, double *left);

#endif
