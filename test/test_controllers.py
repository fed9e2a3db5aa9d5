"""The Kanayama law and the computed-torque law on their own and in closed loop."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from wmr_control.core.computed_torque import (ComputedTorqueController, DynamicGains,
                                              SteadyStateInversion)
from wmr_control.core.kanayama import (KanayamaController, KanayamaGains, tracking_error)
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import Backward, Circle, FigureEight, ReferenceSample
from wmr_control.errors import InvalidCommandError, InvalidParameterError
from wmr_sim.closed_loop import LoopConfig, simulate
from wmr_sim.plant import Plant, PlantParams


def test_tracking_error_is_in_the_robot_frame():
    error = tracking_error((1.0, 1.0, math.pi / 2), (1.0, 2.0, math.pi))
    assert_allclose(error, (1.0, 0.0, math.pi / 2), atol=1e-15)


def test_zero_error_gives_the_feedforward():
    reference = ReferenceSample(0.0, 1.0, 2.0, 0.3, 0.25, -0.4, 0.0, 0.0)
    command = KanayamaController().command(tracking_error(reference.pose, reference.pose),
                                           reference)
    assert command == pytest.approx((0.25, -0.4))


def test_lyapunov_function_decreases_on_the_kinematic_loop():
    """V = (e_x^2 + e_y^2)/2 + (1 - cos e_theta)/k_y never grows (eq. 48), v_r > 0."""
    log = simulate(Circle(), LoopConfig(config='a', rate_hz=1000.0, duration_s=20.0,
                                        start_pose=(0.3, -0.4, 0.5)))
    k_y = KanayamaGains().k_y_1_m2
    lyapunov = (0.5 * (log.column('e_x') ** 2 + log.column('e_y') ** 2)
                + (1 - np.cos(log.column('e_theta'))) / k_y)
    assert lyapunov[-1] < 1e-6 * lyapunov[0]
    assert np.all(np.diff(lyapunov) <= 1e-9)


@pytest.mark.parametrize('config', ['a', 'c'])
def test_backing_along_a_circle_converges_and_the_lyapunov_function_never_grows(config):
    """v_r < 0: the paper's law would turn away from a heading error (dV/dt > 0 there)."""
    log = simulate(Backward(Circle()), LoopConfig(config=config, rate_hz=1000.0,
                                                  duration_s=20.0,
                                                  start_pose=(0.05, -0.3, math.pi + 0.3)))
    assert np.all(log.column('v') < 0.05)      # it backs all the way
    k_y = KanayamaGains().k_y_1_m2
    lyapunov = (0.5 * (log.column('e_x') ** 2 + log.column('e_y') ** 2)
                + (1 - np.cos(log.column('e_theta'))) / k_y)
    assert lyapunov[-1] < 1e-6 * lyapunov[0]
    if config == 'a':                           # the kinematic loop: exactly Kanayama's
        assert np.all(np.diff(lyapunov) <= 1e-9)


@pytest.mark.parametrize('tracked_point', ['P', 'C'])
def test_command_rate_is_the_derivative_of_the_command(tracked_point):
    """The analytic (v_c_dot, w_c_dot) fed to computed torque matches the command's slope."""
    rate = 2000.0
    log = simulate(FigureEight(), LoopConfig(config='c', rate_hz=rate, duration_s=6.0,
                                             tracked_point=tracked_point))
    controller = KanayamaController()
    offset = 0.0 if tracked_point == 'P' else RobotParams().com_offset_m
    figure_eight = FigureEight()
    for k in (1000, 3000, 9000):
        row = {name: log.column(name)[k] for name in ('e_x', 'e_y', 'e_theta', 'v', 'w', 't')}
        rates = controller.command_rate((row['e_x'], row['e_y'], row['e_theta']),
                                        figure_eight.sample(row['t']), row['v'], row['w'],
                                        offset)
        slope_v = (log.column('v_cmd')[k + 1] - log.column('v_cmd')[k - 1]) * rate / 2
        slope_w = (log.column('w_cmd')[k + 1] - log.column('w_cmd')[k - 1]) * rate / 2
        assert rates == pytest.approx((slope_v, slope_w), rel=0.02, abs=2e-4)


@pytest.mark.parametrize('k_v, k_w', [(10.0, 10.0), (4.0, 7.0)])
def test_velocity_error_decays_as_exp_minus_kp_t_on_the_exact_model(k_v, k_w):
    """With torque actuation and the exact model, e(t) = e(0) exp(-K_p t)."""
    robot = RobotParams(viscous_friction_N_m_s=0.02, coulomb_friction_N_m=0.05,
                        com_offset_m=0.1)
    controller = ComputedTorqueController(robot, MotorParams(), DynamicGains(k_v, k_w))
    plant = Plant(PlantParams(robot, actuation='torque'), max_substep_s=1e-4)
    v_c, w_c, dt = 0.4, 0.6, 1e-4
    errors = []
    for _ in range(int(0.5 / dt)):
        v, w = plant.body_velocity
        errors.append((v_c - v, w_c - w))
        tau_right, tau_left = controller.torques(v_c, w_c, 0.0, 0.0, v, w)
        plant.step(dt, tau_right, tau_left)
    errors = np.array(errors)
    t = np.arange(len(errors)) * dt
    # The torque is held over each 0.1 ms step, so each step shrinks the error by
    # (1 - k dt) rather than exp(-k dt): about k^2 dt t / 2 = 0.25 % apart at t = 0.5 s.
    assert_allclose(errors[:, 0], v_c * np.exp(-k_v * t), rtol=4e-3, atol=1e-6)
    assert_allclose(errors[:, 1], w_c * np.exp(-k_w * t), rtol=4e-3, atol=1e-6)


def test_torque_limit_cuts_and_reports():
    controller = ComputedTorqueController(RobotParams(), MotorParams(), torque_limit_N_m=0.5)
    command = controller.command(1.0, 0.0, 5.0, 0.0, 0.0, 0.0)
    assert command.saturated
    assert command.tau_right_N_m == 0.5 and command.tau_left_N_m == 0.5


def test_steady_state_inversion_holds_the_commanded_speed():
    # With the centre of mass on the axle (a = 0) nothing couples v and w at steady state;
    # for a != 0 the uncompensated m a w^2 term is what configuration (b) gets wrong.
    robot = RobotParams(viscous_friction_N_m_s=0.01, coulomb_friction_N_m=0.05,
                        com_offset_m=0.0)
    inversion = SteadyStateInversion(robot, MotorParams())
    plant = Plant(PlantParams(robot))
    for _ in range(300):
        v, w = plant.body_velocity
        command = inversion.command(0.3, 0.2, v, w)
        plant.step(0.01, command.duty_right, command.duty_left)
    assert plant.body_velocity == pytest.approx((0.3, 0.2), rel=1e-4)


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_commands_are_refused(bad):
    controller = ComputedTorqueController(RobotParams(), MotorParams())
    with pytest.raises(InvalidCommandError, match='v_c must be finite'):
        controller.command(bad, 0.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(InvalidCommandError, match='w must be finite'):
        SteadyStateInversion(RobotParams(), MotorParams()).command(0.0, 0.0, 0.0, bad)
    with pytest.raises(InvalidCommandError, match='plant input must be finite'):
        Plant().step(0.01, bad, 0.0)


@pytest.mark.parametrize('factory, message', [
    (lambda: KanayamaGains(k_x_1_s=0.0), 'KanayamaGains.k_x_1_s'),
    (lambda: DynamicGains(k_p_w_1_s=-1.0), 'DynamicGains.k_p_w_1_s'),
    (lambda: ComputedTorqueController(RobotParams(), MotorParams(), torque_limit_N_m=0.0),
     'torque_limit_N_m'),
    (lambda: LoopConfig(config='e'), "config must be one of \\('a', 'b', 'c', 'd'\\)"),
    (lambda: LoopConfig(tracked_point='Q'), 'tracked_point must be one of'),
])
def test_invalid_controller_settings_are_named(factory, message):
    with pytest.raises(InvalidParameterError, match=message):
        factory()
