"""Identification of the dynamic parameters: from drive torques, and from duty and counts."""

import dataclasses
import math

import numpy as np
import pytest

from wmr_control.core.identification import (fit_from_counts, fit_motor, fit_rigid_body,
                                             to_params_from_duty)
from wmr_control.core.motor import DcMotor, MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.errors import IdentificationError
from wmr_sim.plant import EncoderParams, Plant, PlantParams

# Mass, inertia, offset, friction and motor constant all 30-70 % away from the defaults.
TRUE = RobotParams(mass_kg=14.0, inertia_kg_m2=3.0, com_offset_m=0.08,
                   viscous_friction_N_m_s=0.03, coulomb_friction_N_m=0.15)
MOTOR = dataclasses.replace(MotorParams(), torque_constant_N_m_per_A=0.0155,
                            back_emf_constant_V_s_per_rad=0.0155)
TRUTH = (TRUE.mass_kg, TRUE.inertia_about_p_kg_m2, TRUE.mass_kg * TRUE.com_offset_m,
         TRUE.viscous_friction_N_m_s, TRUE.coulomb_friction_N_m)


def _record(duties, noise_std_rad=0.0, dt=0.01):
    """Drive the plant open loop with ``duties(t)``; sample like sim_plant does."""
    plant = Plant(PlantParams(TRUE, MOTOR), encoder=EncoderParams(
        angle_noise_std_rad=noise_std_rad), seed=7)
    rows = []
    for k in range(6000):
        u_right, u_left = duties(k * dt)
        rows.append((*plant.wheel_speeds_rad_s, *plant.last_drive_torques_N_m,
                     *plant.wheel_angles_rad, *plant.encoder_ticks(), u_right, u_left))
        plant.step(dt, u_right, u_left)
    return np.array(rows), dt


def _excitation(t):
    # Two chirp-like mixtures, one per wheel: v and w of both signs, many frequencies.
    return (0.5 * math.sin(0.5 * t + 0.005 * t * t) + 0.3 * math.sin(2.1 * t),
            0.5 * math.sin(0.7 * t) + 0.3 * math.sin(1.3 * t + 1.0))


def test_rigid_body_parameters_within_5_percent_noise_free():
    rows, dt = _record(_excitation)
    fit = fit_rigid_body(dt, rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3],
                         TRUE.wheel_radius_m, TRUE.half_track_m)
    assert fit.values == pytest.approx(TRUTH, rel=0.05)
    assert np.all(fit.ci95 > 0)


def test_rigid_body_parameters_within_10_percent_from_noisy_quantised_encoders():
    rows, dt = _record(_excitation, noise_std_rad=0.002)
    counts_to_rad = 2.0 * math.pi / EncoderParams().counts_per_rev
    right_speed = np.gradient(rows[:, 6] * counts_to_rad, dt)
    left_speed = np.gradient(rows[:, 7] * counts_to_rad, dt)
    fit = fit_rigid_body(dt, right_speed, left_speed, rows[:, 2], rows[:, 3],
                         TRUE.wheel_radius_m, TRUE.half_track_m, window=31)
    assert fit.values == pytest.approx(TRUTH, rel=0.10)


def test_motor_constants_from_duty_speed_and_torque():
    rows, dt = _record(_excitation)
    # Interval k: duty k, mean torque recorded at k+1, mean speed = angle change / dt.
    mean_speed = np.diff(rows[:, 4]) / dt
    motor = DcMotor(MOTOR)
    effective = np.array([motor.voltage_V(u) for u in rows[:-1, 8]]) / MOTOR.battery_voltage_V
    fit = fit_motor(effective, mean_speed, rows[1:, 2], MOTOR.battery_voltage_V)
    assert fit.values == pytest.approx((MOTOR.torque_per_volt_N_m_per_V,
                                        MOTOR.wheel_back_emf_V_s_per_rad), rel=0.01)


def test_too_little_excitation_is_refused_not_fitted():
    rows, dt = _record(lambda t: (0.4, 0.4))  # straight ahead at one speed: w never moves
    with pytest.raises(IdentificationError, match='too little excitation'):
        fit_rigid_body(dt, rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3],
                       TRUE.wheel_radius_m, TRUE.half_track_m)


def test_bad_inputs_are_named():
    with pytest.raises(IdentificationError, match='same length'):
        fit_rigid_body(0.01, [1.0] * 100, [1.0] * 99, [0.0] * 100, [0.0] * 100, 0.05, 0.5)
    with pytest.raises(IdentificationError, match='window must be odd'):
        fit_rigid_body(0.01, *([np.zeros(100)] * 4), 0.05, 0.5, window=4)


# --- From duty and encoder counts (what a real robot measures) --------------------------

def _hidden_run(rng, robot, motor, counts_per_rev=1600, noise_rad=0.0, n=6000, dt=0.01):
    """Drive a hidden robot with random held duties (reversals, braking).

    Give what its encoders count, at 1600 counts per turn unless told.
    """
    from wmr_sim.compiled import wheel_angles_for_duties   # the Python plant's, faster
    from wmr_sim.plant import PlantParams

    def held_levels():
        levels = []
        while len(levels) < n:
            levels += [rng.uniform(-0.7, 0.9)] * int(rng.uniform(30, 100))
        return np.array(levels[:n])
    duty_right, duty_left = held_levels(), held_levels()
    t = np.arange(n + 1) * dt
    angles = wheel_angles_for_duties(PlantParams(robot=robot, motor=motor), t, duty_right,
                                     duty_left)
    # Drawn right then left at each step, as a sampler of the two encoders would.
    angles[1:] += rng.normal(0, noise_rad, (n, 2))
    counts = np.floor(angles * (counts_per_rev / (2 * np.pi)))
    return t, counts[:, 0], counts[:, 1], duty_right, duty_left


def _fit_hidden(rng, robot, motor, **run):
    from wmr_control.cli.identify import simulator
    t, right, left, duty_right, duty_left = _hidden_run(rng, robot, motor, **run)
    guess = RobotParams(wheel_radius_m=robot.wheel_radius_m, half_track_m=robot.half_track_m)
    cpr = run.get('counts_per_rev', 1600)
    return fit_from_counts(t, right, left, duty_right, duty_left, cpr, robot.wheel_radius_m,
                           robot.half_track_m, motor.battery_voltage_V, bootstrap=100,
                           simulate=simulator(guess, MotorParams(), cpr))


def _identifiable(robot, motor):
    """Give what duty and counts can identify of a robot, mass given (docs/MODEL.md)."""
    gain = motor.torque_per_volt_N_m_per_V
    return {'torque_per_volt_N_m_per_V': gain, 'inertia_kg_m2': robot.inertia_kg_m2,
            'com_offset_m': robot.com_offset_m, 'coulomb_friction_N_m': robot.coulomb_friction_N_m,
            'damping_V_s_per_rad': motor.wheel_back_emf_V_s_per_rad
            + robot.viscous_friction_N_m_s / gain}


# The hidden robot of the issue: every parameter off the defaults; the motor's k_t is 15 %
# above its k_e, and its driver has a 6 % dead band.
HIDDEN_ROBOT = RobotParams(mass_kg=14.3, inertia_kg_m2=3.1, com_offset_m=0.08,
                           viscous_friction_N_m_s=0.02, coulomb_friction_N_m=0.05)
HIDDEN_MOTOR = MotorParams(torque_constant_N_m_per_A=0.01104 * 1.15, deadband_duty=0.06)


@pytest.mark.parametrize('noise_rad, tolerance', [(0.0, 0.05), (0.005, 0.10)])
def test_a_hidden_robot_is_identified_from_duty_and_counts(rng, noise_rad, tolerance):
    fit = _fit_hidden(rng, HIDDEN_ROBOT, HIDDEN_MOTOR, noise_rad=noise_rad)
    found = fit.physical(HIDDEN_ROBOT.mass_kg)
    for name, truth in _identifiable(HIDDEN_ROBOT, HIDDEN_MOTOR).items():
        assert found[name] == pytest.approx(truth, rel=tolerance), name
    assert found['deadband_duty'] == pytest.approx(0.06, rel=tolerance)


def test_the_95_percent_intervals_hold_over_20_hidden_robots():
    inside = []
    for seed in range(20):
        from bench.bench_identification import hidden_robot   # the bench's robots, too
        rng = np.random.default_rng(1000 + seed)
        robot, motor = hidden_robot(rng)
        fit = _fit_hidden(rng, robot, motor, n=4000)
        gain = motor.torque_per_volt_N_m_per_V
        truth = np.array([robot.mass_kg / gain, robot.inertia_about_p_kg_m2 / gain,
                          robot.mass_kg * robot.com_offset_m / gain,
                          motor.wheel_back_emf_V_s_per_rad + robot.viscous_friction_N_m_s / gain,
                          robot.coulomb_friction_N_m / gain, motor.deadband_duty])
        estimate = np.append(fit.theta, fit.deadband_duty)
        inside += list(np.abs(estimate - truth) <= np.append(fit.theta_ci95, fit.deadband_ci95))
    assert np.mean(inside) >= 0.90


def test_a_straight_line_is_refused_as_too_little_excitation(rng):
    from wmr_sim.plant import counts_for_duties, PlantParams
    t = np.arange(3001) * 0.01
    duty = np.full(3000, 0.5)
    right, left = counts_for_duties(PlantParams(), t, duty, duty, 1600)
    with pytest.raises(IdentificationError, match='too little excitation'):
        fit_from_counts(t, right, left, duty, duty, 1600, 0.05, 0.5, 12.0, bootstrap=0)


def test_a_scale_free_model_computes_the_same_duties_as_the_weighed_one(rng):
    from wmr_control.core.computed_torque import ComputedTorqueController
    fit = _fit_hidden(rng, HIDDEN_ROBOT, HIDDEN_MOTOR, n=3000)
    guess = RobotParams()
    weighed = to_params_from_duty(fit, guess, MotorParams(), mass_kg=HIDDEN_ROBOT.mass_kg)
    scale_free = to_params_from_duty(fit, guess, MotorParams())
    assert weighed[0].mass_kg != pytest.approx(scale_free[0].mass_kg, rel=0.05)
    controllers = [ComputedTorqueController(robot, motor) for robot, motor, _ in
                   (weighed, scale_free)]
    for state in rng.uniform(-1, 1, (50, 6)):
        duties = [c.command(*state) for c in controllers]
        assert duties[0].duty_right == pytest.approx(duties[1].duty_right, abs=1e-9)
        assert duties[0].duty_left == pytest.approx(duties[1].duty_left, abs=1e-9)


def test_the_dead_band_is_found_between_the_search_grid_points_with_an_interval(rng):
    """The profile search ends at the residual's minimum, not on its grid (0.0005 apart).

    On the grid every bootstrap sample found the same dead band: an interval of zero width
    that missed the truth, and a Coulomb interval too narrow with it (bench_calibrate.py,
    4 of 20 simulated robots).
    """
    motor = dataclasses.replace(HIDDEN_MOTOR, deadband_duty=0.06025)   # between two points
    fit = _fit_hidden(rng, HIDDEN_ROBOT, motor, n=4000)
    assert abs(fit.deadband_duty - 0.06025) < 0.0001
    assert 0.0 < fit.deadband_ci95 and abs(fit.deadband_duty - 0.06025) <= fit.deadband_ci95
