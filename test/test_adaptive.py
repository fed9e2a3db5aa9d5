"""Configuration (d): adaptive computed torque."""

import numpy as np
import pytest

from wmr_control.core.adaptive import AdaptationGains, AdaptiveComputedTorque, ParameterBounds
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import FigureEight
from wmr_sim.closed_loop import LoopConfig, simulate
from wmr_sim.plant import Plant, PlantParams

TRUE = RobotParams(mass_kg=15.0, inertia_kg_m2=7.5, viscous_friction_N_m_s=0.02,
                   coulomb_friction_N_m=0.1)
WRONG = RobotParams()  # 50 % light, no friction


def test_adaptation_recovers_the_tracking_that_a_wrong_model_costs():
    def rms(config):
        return simulate(FigureEight(), LoopConfig(config=config, robot=TRUE,
                                                  controller_robot=WRONG)).metrics()[
            'rms_position_error_m']
    assert rms('d') * 10 < rms('c')


def test_lyapunov_function_never_grows_and_the_velocity_error_vanishes():
    """Check V = e^T M e / 2 + p~^T Gamma^-1 p~ / 2 with the true M and p.

    The plant is friction-free so that p is exactly representable; the estimates start
    50 % off.
    """
    true = RobotParams(mass_kg=15.0, inertia_kg_m2=7.5)
    gains = AdaptationGains(mass=5.0, inertia=5.0, mass_offset=0.5, viscous=0.0, coulomb=0.0)
    controller = AdaptiveComputedTorque(WRONG, MotorParams(), adaptation=gains)
    plant = Plant(PlantParams(true), max_substep_s=1e-4)
    true_p = np.array([true.mass_kg, true.inertia_about_p_kg_m2,
                       true.mass_kg * true.com_offset_m, 0.0, 0.0])
    gamma = np.array(controller.gamma[:3])
    dt, values, errors = 1e-3, [], []
    for k in range(8000):
        t = k * dt
        v_c, w_c = 0.3 * np.sin(0.8 * t), 0.5 * np.cos(0.6 * t)
        v_c_dot, w_c_dot = 0.24 * np.cos(0.8 * t), -0.3 * np.sin(0.6 * t)
        v, w = plant.body_velocity
        e = np.array([v_c - v, w_c - w])
        p_tilde = np.array(controller.parameters()) - true_p
        values.append(0.5 * (true.mass_kg * e[0] ** 2 + true.inertia_about_p_kg_m2 * e[1] ** 2)
                      + 0.5 * np.sum(p_tilde[:3] ** 2 / gamma))
        errors.append(np.abs(e).max())
        command = controller.command(v_c, w_c, v_c_dot, w_c_dot, v, w, dt)
        plant.step(dt, command.duty_right, command.duty_left)
    values = np.array(values)
    assert np.all(np.diff(values) <= 1e-6 * values[0])
    assert values[-1] < values[0]
    assert max(errors[-1000:]) < 0.05 * max(errors[:100])


def test_estimates_stay_in_their_box_whatever_the_gains(rng):
    bounds = ParameterBounds(low_factor=0.5, high_factor=2.0, max_mass_offset_kg_m=0.3,
                             max_viscous_N_m_s=0.05, max_coulomb_N_m=0.2)
    controller = AdaptiveComputedTorque(
        WRONG, MotorParams(), adaptation=AdaptationGains(1e6, 1e6, 1e6, 1e6, 1e6),
        bounds=bounds)
    for _ in range(500):
        v, w, v_c, w_c = rng.uniform(-1, 1, 4)
        controller.command(v_c, w_c, 0.0, 0.0, v, w, 0.01)
        m, j_p, m_a, b, c = controller.parameters()
        assert 5.0 <= m <= 20.0 and 0.5 * WRONG.inertia_about_p_kg_m2 <= j_p
        assert j_p <= 2.0 * WRONG.inertia_about_p_kg_m2 and abs(m_a) <= 0.3
        assert 0.0 <= b <= 0.05 and 0.0 <= c <= 0.2
    assert controller.estimated_robot().mass_kg == pytest.approx(m)


def test_bad_adaptation_settings_are_named():
    with pytest.raises(ValueError, match='AdaptationGains.mass'):
        AdaptationGains(mass=-1.0)
    with pytest.raises(ValueError, match='ParameterBounds.low_factor'):
        ParameterBounds(low_factor=0.0)
