"""Identification of the dynamic parameters from sampled signals (issue 6, in progress)."""

import dataclasses
import math

import numpy as np
import pytest

from wmr_control.core.identification import fit_motor, fit_rigid_body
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
