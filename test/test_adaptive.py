"""Configuration (d): adaptive computed torque, against the computed torque it improves."""

import numpy as np
import pytest

from wmr_control.core.adaptive import (AdaptationGains, AdaptiveComputedTorque,
                                       encoder_dead_zone_N, ParameterBounds, PARAMETERS)
from wmr_control.core.metrics import position_figure
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectory_catalog import make_trajectory
from wmr_sim.closed_loop import fastest_engine, LoopConfig, simulate
from wmr_sim.plant import EncoderParams, Plant, PlantParams

# The hidden robot of the issue; its motor's k_t is 15 % above the model's, so every
# parameter the duty needs (in the model motor's torque) is the true one over 1.15.
HIDDEN = RobotParams(mass_kg=14.3, inertia_kg_m2=3.1, com_offset_m=0.08,
                     viscous_friction_N_m_s=0.02, coulomb_friction_N_m=0.05)
HIDDEN_MOTOR = MotorParams(torque_constant_N_m_per_A=0.01104 * 1.15)
NEEDED = np.array([14.3, 3.1 + 14.3 * 0.08 ** 2, 14.3 * 0.08, 0.02, 0.05]) / 1.15
MISMATCH = dict(robot=HIDDEN, motor=HIDDEN_MOTOR, controller_robot=RobotParams(),
                controller_motor=MotorParams())


def _steady_rms(trajectory, config, **loop):
    config = LoopConfig(config=config, **loop)
    # c's baseline on the compiled engine where it runs (equal to 1e-9: test_compiled.py).
    log = simulate(make_trajectory(trajectory), config, engine=fastest_engine(config))
    return position_figure(log.metrics(), 'rms_position_error_m'), log


@pytest.mark.parametrize('sensing', ['truth', 'noisy encoders'])
@pytest.mark.parametrize('rate_hz', [10.0, 20.0, 100.0])
@pytest.mark.parametrize('point', ['P', 'C'])
@pytest.mark.parametrize('trajectory', ['square', 'figure8'])
def test_with_the_exact_model_d_tracks_as_well_as_c(trajectory, point, rate_hz, sensing):
    loop = dict(tracked_point=point, rate_hz=rate_hz)
    if sensing == 'noisy encoders':
        loop.update(measurement='encoders', encoder=EncoderParams(angle_noise_std_rad=0.005))
    c, _ = _steady_rms(trajectory, 'c', **loop)
    d, _ = _steady_rms(trajectory, 'd', **loop)
    assert abs(d - c) <= max(0.1 * c, 1e-5), (c, d)


@pytest.mark.parametrize('rate_hz, factor', [(100.0, 5.0), (20.0, 2.0), (10.0, 2.0)])
@pytest.mark.parametrize('trajectory', ['square', 'figure8'])
def test_on_the_hidden_robot_d_beats_c(trajectory, rate_hz, factor):
    c, _ = _steady_rms(trajectory, 'c', rate_hz=rate_hz, **MISMATCH)
    d, log = _steady_rms(trajectory, 'd', rate_hz=rate_hz, **MISMATCH)
    assert d * factor <= c, (c, d)
    # Its estimates move toward what the duty needs (Gamma^-1 norm, Gamma the box's widths).
    widths = np.array([15.0, 7.5375, 20.0, 0.0478, 1.034])
    start, end = log.estimates[0], log.estimates[-1]
    distance_start = np.linalg.norm((start - NEEDED) / widths)
    assert np.linalg.norm((end - NEEDED) / widths) < 0.5 * distance_start


def test_the_estimation_error_never_grows_on_an_exact_structure():
    """The projection algorithm: ||p~|| in Gamma^-1 never grows when eps = W p~ exactly.

    A friction-free plant, the model's motor exact, the estimates 50 % off; rich excitation.
    """
    true = RobotParams(mass_kg=15.0, inertia_kg_m2=7.5)
    wrong = RobotParams()
    controller = AdaptiveComputedTorque(wrong, MotorParams(),
                                        adaptation=AdaptationGains(time_constant_s=0.5))
    plant = Plant(PlantParams(true), max_substep_s=1e-4)
    truth = np.array([true.mass_kg, true.inertia_about_p_kg_m2,
                      true.mass_kg * true.com_offset_m, 0.0, 0.0])
    widths = np.array(controller._gamma) ** 0.5
    dt, norms = 0.01, []
    for k in range(3000):
        t = k * dt
        v_c, w_c = 0.3 + 0.25 * np.sin(2.0 * t), 0.4 * np.cos(0.6 * t)
        v_c_dot, w_c_dot = 0.5 * np.cos(2.0 * t), -0.24 * np.sin(0.6 * t)
        v, w = plant.body_velocity
        command = controller.command(v_c, w_c, v_c_dot, w_c_dot, v, w, dt if k else 0.0)
        norms.append(np.linalg.norm((np.array(controller.parameters()) - truth) / widths))
        plant.step(dt, command.duty_right, command.duty_left)
    norms = np.array(norms)
    assert controller.updates > 200
    assert np.all(np.diff(norms) <= 1e-6 * norms[0])
    assert norms[-1] < 0.1 * norms[0]
    assert controller.parameters()[:3] == pytest.approx(truth[:3], rel=0.02)


def test_estimates_never_leave_their_box_and_never_move_while_saturated(rng):
    bounds = ParameterBounds(low_factor=0.5, high_factor=2.0, max_com_offset_m=0.03,
                             max_viscous_N_m_s=0.05, max_coulomb_N_m=0.2)
    controller = AdaptiveComputedTorque(
        RobotParams(), MotorParams(), adaptation=AdaptationGains(time_constant_s=1e-6,
                                                                 window_s=0.01),
        bounds=bounds)
    moved_while_saturated = 0
    for _ in range(2000):
        before = controller.parameters()
        was_saturated = controller._previous is not None and controller._previous[4]
        v, w, v_c, w_c = rng.uniform(-1, 1, 4)
        accel = rng.choice([0.0, 50.0])   # half the commands ask what the motors cannot
        command = controller.command(v_c, w_c, accel, accel, v, w, 0.01)
        m, j_p, m_a, b, c = controller.parameters()
        assert 5.0 <= m <= 20.0 and 0.5 * RobotParams().inertia_about_p_kg_m2 <= j_p
        assert j_p <= 2.0 * RobotParams().inertia_about_p_kg_m2 and abs(m_a) <= 0.6 + 1e-12
        assert 0.0 <= b <= 0.05 and 0.0 <= c <= 0.2
        if was_saturated or command.saturated:
            moved_while_saturated += controller.parameters() != before and was_saturated
    assert controller.frozen_steps > 100 and controller.updates > 100
    assert moved_while_saturated == 0
    assert controller.estimated_robot().mass_kg == pytest.approx(m)


def test_the_encoder_dead_zone_follows_resolution_rate_and_noise():
    robot = RobotParams()
    coarse = encoder_dead_zone_N(robot, 1600, 0.01, 0.1)
    assert coarse == pytest.approx(2 * 10.0 * 2 * np.pi / 1600 * 0.05 / 0.01 / 0.1)
    assert encoder_dead_zone_N(robot, 3200, 0.01, 0.1) == pytest.approx(coarse / 2)
    assert encoder_dead_zone_N(robot, 1600, 0.05, 0.1) == pytest.approx(coarse / 5)
    assert encoder_dead_zone_N(robot, 1600, 0.01, 0.1, noise_rad=0.005) > 5 * coarse


def test_bad_adaptation_settings_are_named():
    with pytest.raises(ValueError, match='AdaptationGains.time_constant_s'):
        AdaptationGains(time_constant_s=0.0)
    with pytest.raises(ValueError, match='ParameterBounds.low_factor'):
        ParameterBounds(low_factor=0.0)
    with pytest.raises(ValueError, match='nominal model is inside the box'):
        ParameterBounds(high_factor=0.8)


def test_an_unknown_dead_band_is_learnt_as_coulomb_friction_as_model_md_says():
    """docs/MODEL.md: the dead band goes into the Coulomb estimate; tracking still gains."""
    import dataclasses
    loop = dict(robot=RobotParams(mass_kg=7.2, coulomb_friction_N_m=0.03),
                motor=dataclasses.replace(MotorParams(), deadband_duty=0.04),
                controller_robot=RobotParams(), controller_motor=MotorParams())
    c, _ = _steady_rms('figure8', 'c', **loop)
    d, log = _steady_rms('figure8', 'd', **loop)
    final = dict(zip(PARAMETERS, log.estimates[-1]))
    assert final['coulomb_friction_N_m'] > 3 * 0.03
    assert final['mass_kg'] > 9.0                        # not the robot's 7.2 kg
    assert d < c / 10
