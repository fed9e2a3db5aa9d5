/* The robot plant in C: see plant.h. Every expression follows wmr_sim/plant.py's order of
 * operations, so that the two agree to rounding. */
#include "plant.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

void plant_default_params(plant_params_t *p) {
  *p = (plant_params_t){
      .mass_kg = 10.0, .inertia_kg_m2 = 5.0, .wheel_radius_m = 0.05, .half_track_m = 0.5,
      .com_offset_m = 0.05, .viscous_friction_N_m_s = 0.0, .coulomb_friction_N_m = 0.0,
      .coulomb_speed_rad_s = 0.05, .wheel_diameter_ratio = 1.0, .armature_resistance_ohm = 2.18,
      .torque_constant_N_m_per_A = 0.01104, .back_emf_constant_V_s_per_rad = 0.01104,
      .gear_ratio = 50.0, .gearbox_efficiency = 0.68, .battery_voltage_V = 12.0,
      .deadband_duty = 0.0, .max_duty = 1.0, .max_current_A = 0.0,
      .battery_resistance_ohm = 0.0, .true_right_wheel_radius_m = 0.0,
      .true_left_wheel_radius_m = 0.0, .true_half_track_m = 0.0};
}

int plant_set_param(plant_params_t *p, const char *name, double value) {
  static const struct { const char *name; size_t offset; } FIELDS[] = {
      {"robot.mass", offsetof(plant_params_t, mass_kg)},
      {"robot.inertia", offsetof(plant_params_t, inertia_kg_m2)},
      {"robot.wheel_radius", offsetof(plant_params_t, wheel_radius_m)},
      {"robot.half_track", offsetof(plant_params_t, half_track_m)},
      {"robot.com_offset", offsetof(plant_params_t, com_offset_m)},
      {"robot.viscous_friction", offsetof(plant_params_t, viscous_friction_N_m_s)},
      {"robot.coulomb_friction", offsetof(plant_params_t, coulomb_friction_N_m)},
      {"robot.coulomb_speed", offsetof(plant_params_t, coulomb_speed_rad_s)},
      {"robot.wheel_diameter_ratio", offsetof(plant_params_t, wheel_diameter_ratio)},
      {"motor.resistance", offsetof(plant_params_t, armature_resistance_ohm)},
      {"motor.torque_constant", offsetof(plant_params_t, torque_constant_N_m_per_A)},
      {"motor.back_emf_constant", offsetof(plant_params_t, back_emf_constant_V_s_per_rad)},
      {"motor.gear_ratio", offsetof(plant_params_t, gear_ratio)},
      {"motor.efficiency", offsetof(plant_params_t, gearbox_efficiency)},
      {"motor.battery_voltage", offsetof(plant_params_t, battery_voltage_V)},
      {"motor.deadband", offsetof(plant_params_t, deadband_duty)},
      {"motor.max_duty", offsetof(plant_params_t, max_duty)},
      {"motor.max_current", offsetof(plant_params_t, max_current_A)},
      {"motor.battery_resistance", offsetof(plant_params_t, battery_resistance_ohm)},
      {"truth.right_wheel_radius", offsetof(plant_params_t, true_right_wheel_radius_m)},
      {"truth.left_wheel_radius", offsetof(plant_params_t, true_left_wheel_radius_m)},
      {"truth.half_track", offsetof(plant_params_t, true_half_track_m)},
  };
  for (size_t i = 0; i < sizeof(FIELDS) / sizeof(FIELDS[0]); ++i) {
    if (strcmp(FIELDS[i].name, name) == 0) {
      *(double *)((char *)p + FIELDS[i].offset) = value;
      return 1;
    }
  }
  return 0;
}

void plant_init(plant_t *plant, const plant_params_t *params, double x, double y, double theta,
                double max_substep_s) {
  const plant_params_t *p = params;
  plant->params = *params;
  plant->gain = p->gearbox_efficiency * p->gear_ratio * p->torque_constant_N_m_per_A /
                p->armature_resistance_ohm;
  plant->emf = p->gear_ratio * p->back_emf_constant_V_s_per_rad;
  plant->inertia_p = p->inertia_kg_m2 + p->mass_kg * pow(p->com_offset_m, 2);
  plant->max_torque = p->max_current_A == 0.0 ? INFINITY :
      p->gearbox_efficiency * p->gear_ratio * p->torque_constant_N_m_per_A * p->max_current_A;
  /* TrueGeometry.of, RobotParams.right_wheel_radius_m and left_wheel_radius_m */
  double ratio = p->wheel_diameter_ratio;
  plant->r_right = p->true_right_wheel_radius_m != 0.0
                       ? p->true_right_wheel_radius_m
                       : p->wheel_radius_m * (2.0 * ratio / (ratio + 1.0));
  plant->r_left = p->true_left_wheel_radius_m != 0.0 ? p->true_left_wheel_radius_m
                                                     : p->wheel_radius_m * (2.0 / (ratio + 1.0));
  plant->half_track = p->true_half_track_m != 0.0 ? p->true_half_track_m : p->half_track_m;
  plant->equal_wheels = plant->r_right == plant->r_left;
  double state[6] = {x, y, theta, 0.0, 0.0, 0.0};
  memcpy(plant->x, state, sizeof(state));
  plant->start_theta = theta;
  plant->max_substep_s = max_substep_s;
  plant->battery_V = p->battery_voltage_V;
}

/* DcMotor.voltage_V */
static double voltage(const plant_params_t *p, double duty) {
  duty = fmin(fmax(duty, -p->max_duty), p->max_duty);
  double magnitude = fabs(duty);
  if (magnitude <= p->deadband_duty) return 0.0;
  double span = p->max_duty - p->deadband_duty;
  double scaled = p->max_duty * (magnitude - p->deadband_duty) / span;
  return copysign(scaled * p->battery_voltage_V, duty);
}

typedef struct { double tau0_right, tau0_left, slope_right, slope_left; } drive_t;

static double clamp(double value, double limit) { return fmin(fmax(value, -limit), limit); }

/* _Model.rates, with a slope per wheel (0 for a coasting one). */
static void rates(const plant_t *plant, const double *x, const drive_t *drive, double *out) {
  const plant_params_t *p = &plant->params;
  double theta = x[2], v = x[3], w = x[4];
  double r_right = plant->r_right, r_left = plant->r_left, half_track = plant->half_track;
  double right_speed = (v + half_track * w) / r_right;
  double left_speed = (v - half_track * w) / r_left;
  double tau_right, tau_left;
  if (isfinite(plant->max_torque)) {
    tau_right = clamp(drive->tau0_right - drive->slope_right * right_speed, plant->max_torque) -
                p->viscous_friction_N_m_s * right_speed;
    tau_left = clamp(drive->tau0_left - drive->slope_left * left_speed, plant->max_torque) -
               p->viscous_friction_N_m_s * left_speed;
  } else {
    tau_right = drive->tau0_right - (drive->slope_right + p->viscous_friction_N_m_s) *
                right_speed;
    tau_left = drive->tau0_left - (drive->slope_left + p->viscous_friction_N_m_s) * left_speed;
  }
  if (p->coulomb_friction_N_m != 0.0) {
    tau_right -= p->coulomb_friction_N_m * tanh(right_speed / p->coulomb_speed_rad_s);
    tau_left -= p->coulomb_friction_N_m * tanh(left_speed / p->coulomb_speed_rad_s);
  }
  double m = p->mass_kg, a = p->com_offset_m;
  double v_dot, w_dot;
  if (plant->equal_wheels) {
    v_dot = a * w * w + (tau_right + tau_left) / (m * r_right);
    w_dot = (half_track * (tau_right - tau_left) / r_right - m * a * v * w) / plant->inertia_p;
  } else {
    double force_right = tau_right / r_right, force_left = tau_left / r_left;
    v_dot = a * w * w + (force_right + force_left) / m;
    w_dot = (half_track * (force_right - force_left) - m * a * v * w) / plant->inertia_p;
  }
  out[0] = v * cos(theta);
  out[1] = v * sin(theta);
  out[2] = w;
  out[3] = v_dot;
  out[4] = w_dot;
  out[5] = v;
}

void plant_step(plant_t *plant, double dt_s, double u_right, double u_left, int coast_right,
                int coast_left) {
  const plant_params_t *p = &plant->params;
  double slope = plant->gain * plant->emf;
  int sagging = p->battery_resistance_ohm > 0.0;
  double sag = sagging ? plant->battery_V / p->battery_voltage_V : 1.0;
  drive_t drive = {plant->gain * voltage(p, u_right) * sag, plant->gain * voltage(p, u_left) * sag,
                   slope, slope};
  if (coast_right) drive.tau0_right = drive.slope_right = 0.0;
  if (coast_left) drive.tau0_left = drive.slope_left = 0.0;
  int substeps = (int)ceil(dt_s / plant->max_substep_s - 1e-9);
  if (substeps < 1) substeps = 1;
  double h = dt_s / substeps, half = 0.5 * h, sixth = h / 6.0;
  double *x = plant->x;
  for (int step = 0; step < substeps; ++step) {
    double a[6], b[6], c[6], d[6], tmp[6];
    rates(plant, x, &drive, a);
    for (int i = 0; i < 6; ++i) tmp[i] = x[i] + half * a[i];
    rates(plant, tmp, &drive, b);
    for (int i = 0; i < 6; ++i) tmp[i] = x[i] + half * b[i];
    rates(plant, tmp, &drive, c);
    for (int i = 0; i < 6; ++i) tmp[i] = x[i] + h * c[i];
    rates(plant, tmp, &drive, d);
    for (int i = 0; i < 6; ++i) x[i] = x[i] + sixth * (a[i] + 2.0 * (b[i] + c[i]) + d[i]);
  }
  if (sagging) {
    /* The terminal voltage for the next step, from the motors' currents at this step's end. */
    double speeds[2] = {(x[3] + plant->half_track * x[4]) / plant->r_right,
                        (x[3] - plant->half_track * x[4]) / plant->r_left};
    double duties[2] = {u_right, u_left};
    int coasting[2] = {coast_right, coast_left};
    double total = 0.0;
    for (int wheel = 0; wheel < 2; ++wheel) {
      if (coasting[wheel]) continue;
      double applied = voltage(p, duties[wheel]) * plant->battery_V / p->battery_voltage_V;
      total += fabs(applied - plant->emf * speeds[wheel]) / p->armature_resistance_ohm;
    }
    plant->battery_V = fmax(p->battery_voltage_V - p->battery_resistance_ohm * total, 0.0);
  }
}

void plant_wheel_angles(const plant_t *plant, double *right, double *left) {
  double distance = plant->x[5], theta = plant->x[2] - plant->start_theta;
  *right = (distance + plant->half_track * theta) / plant->r_right;
  *left = (distance - plant->half_track * theta) / plant->r_left;
}
