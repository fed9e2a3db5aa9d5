"""The base under a driver's cmd_vel: the shaped reference and the loop dynamic_controller runs.

The closed-loop tests run on a robot the model does not know (bench/bench_base.py's: mass
and inertia 25 % off, friction, a 4 % dead band), encoders at 100 Hz, and assert the targets
of docs/BENCHMARKS.md's base table.
"""

import dataclasses
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from bench.bench_base import identified_model, MODEL_MOTOR, MODEL_ROBOT, TELEOP_KEYS, \
    unknown_robot
from wmr_control.core.computed_torque import ComputedTorqueController, DynamicGains
from wmr_control.core.limits import CommandLimits
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import body_to_wheels, RobotParams
from wmr_control.core.shaping import (CmdVelReference, CmdVelShaper, MotorEnvelope,
                                      ShapingParams, VelocityIntegral)
from wmr_control.errors import InvalidParameterError
from wmr_sim.base_loop import (commands_ending_saturated, ENCODER_LAG_S, ModelBase,
                               reversals_against, run_base, shaped_rise_time, step_driver,
                               step_response, teleop_driver)
from wmr_sim.plant import EncoderParams

ENCODER = EncoderParams(counts_per_rev=3200)
STEPS = [(0.3, 0.0), (0.0, 1.0), (-0.3, 0.0)]


def _profile(shaper, command, seconds=1.5, dt=0.01):
    points = []
    for _ in range(int(round(seconds / dt))):
        points.append(shaper.step(*command, dt))
    return np.array([point[:4] for point in points])


# --- The shaper alone --------------------------------------------------------------------

def test_the_standstill_budget_is_the_motors_torque_at_the_voltage_share():
    shaper = CmdVelShaper(MODEL_ROBOT, MODEL_MOTOR, ShapingParams(margin=0.25))
    torque = 0.75 * MODEL_MOTOR.stall_torque_N_m            # per wheel, at standstill
    accel_v, accel_w = shaper.standstill_accelerations()
    assert accel_v == pytest.approx(2 * torque / (MODEL_ROBOT.mass_kg
                                                  * MODEL_ROBOT.wheel_radius_m))
    assert accel_w == pytest.approx(2 * torque * MODEL_ROBOT.half_track_m / (
        MODEL_ROBOT.wheel_radius_m * MODEL_ROBOT.inertia_about_p_kg_m2))


@pytest.mark.parametrize('command', [(0.3, 0.0), (0.0, 1.0), (0.4, -0.8), (-0.2, 0.5)])
@pytest.mark.parametrize('jerk_time', [0.0, 0.1])
def test_the_profile_reaches_the_command_within_the_budget_and_never_passes_it(command,
                                                                               jerk_time):
    shaper = CmdVelShaper(MODEL_ROBOT, MODEL_MOTOR, ShapingParams(0.25, jerk_time))
    envelope = MotorEnvelope(MODEL_ROBOT, MODEL_MOTOR, 0.25)
    model = ComputedTorqueController(MODEL_ROBOT, MODEL_MOTOR, DynamicGains())
    profile = _profile(shaper, command)
    assert_allclose(profile[-1, :2], command, atol=1e-12)
    for axis in (0, 1):
        if command[axis]:
            progress = profile[:, axis] / command[axis]
            assert np.all(progress <= 1.0 + 1e-12) and np.all(np.diff(progress) >= -1e-12)
    for v, w, v_dot, w_dot in profile:
        torques = model.torques(v, w, v_dot, w_dot, v, w)
        for speed, torque in zip(body_to_wheels(MODEL_ROBOT, v, w), torques):
            low, high = envelope.torque_range_N_m(speed)
            assert low - 1e-9 <= torque <= high + 1e-9


def test_the_jerk_is_bounded_by_the_jerk_time():
    shaper = CmdVelShaper(MODEL_ROBOT, MODEL_MOTOR, ShapingParams(0.25, 0.1))
    accel_v, _ = shaper.standstill_accelerations()
    profile = _profile(shaper, (0.3, 0.0), dt=0.001)
    ramp = np.nonzero(profile[:, 2])[0]
    assert ramp[0] == 0 and np.all(np.diff(ramp) == 1)
    # Every change of rate but the arrival's (the last step takes what is left, a braking
    # rate within 10 % of the curve's).
    jerk = np.abs(np.diff(profile[ramp[:-1], 2])) / 0.001
    assert np.max(jerk) <= accel_v / 0.1 * (1 + 1e-9)
    assert abs(profile[ramp[-1], 2] - profile[ramp[-2], 2]) / 0.001 <= 1.1 * accel_v / 0.1


def test_a_speed_the_motors_cannot_hold_is_limited_keeping_the_curvature_and_said():
    shaper = CmdVelShaper(MODEL_ROBOT, MODEL_MOTOR)
    top = shaper.envelope.max_wheel_speed_rad_s
    v, w = shaper.limit_speeds(2.0, 1.0)                  # far beyond the no-load speed
    assert max(abs(speed) for speed in body_to_wheels(MODEL_ROBOT, v, w)) == pytest.approx(top)
    assert w / v == pytest.approx(0.5)
    assert shaper.step(2.0, 1.0, 0.01).limited
    assert not shaper.step(0.2, 0.1, 0.01).limited


def test_user_limits_cap_the_speeds_and_the_acceleration():
    limits = CommandLimits(max_v_m_s=0.2, max_accel_v_m_s2=0.5)
    shaper = CmdVelShaper(MODEL_ROBOT, MODEL_MOTOR, ShapingParams(0.25, 0.0), limits)
    profile = _profile(shaper, (0.3, 0.0), seconds=1.0)
    assert profile[-1, 0] == pytest.approx(0.2)
    assert np.max(np.abs(profile[:, 2])) <= 0.5 + 1e-12
    assert profile[20, 0] == pytest.approx(0.1)         # 0.5 m/s^2 for 0.2 s


@pytest.mark.parametrize('field, value', [('margin', 1.0), ('margin', -0.1),
                                          ('jerk_time_s', -1.0), ('margin', math.nan)])
def test_bad_shaping_parameters_are_named(field, value):
    with pytest.raises(InvalidParameterError, match=field):
        ShapingParams(**{field: value})


def test_the_integral_holds_while_saturated_and_is_bounded():
    integral = VelocityIntegral(100.0, 100.0, bound=(2.0, 3.0))
    assert integral.update(0.1, 0.0, 0.01, saturated=False) == pytest.approx((0.1, 0.0))
    assert integral.update(0.1, 0.0, 0.01, saturated=True) == pytest.approx((0.1, 0.0))
    for _ in range(1000):
        integral.update(1.0, -1.0, 0.01, saturated=False)
    assert integral.correction == (2.0, -3.0)


def test_the_reference_starts_at_the_measured_velocity():
    reference = CmdVelReference(CmdVelShaper(MODEL_ROBOT, MODEL_MOTOR))
    first = reference.step(0.3, 0.0, 0.12, 0.05, 0.0, False)
    assert (first.v_m_s, first.w_rad_s, first.v_dot_m_s2) == (0.12, 0.05, 0.0)


@pytest.mark.parametrize('lag_s', [0.005, 0.015, 0.04])
def test_the_velocity_error_compares_the_measurement_with_the_profile_it_lags(lag_s):
    # The odometry's speed is that long behind: the law and the integral compare it with the
    # profile then (interpolated, at rest before the start), the feedforward is now's.
    dt = 0.01
    profile = CmdVelShaper(MODEL_ROBOT, MODEL_MOTOR)
    lagged = CmdVelReference(CmdVelShaper(MODEL_ROBOT, MODEL_MOTOR), measurement_lag_s=lag_s)
    times, speeds, rows = [], [], []
    for k in range(40):
        step = 0.0 if k == 0 else dt
        profile_point = profile.step(0.3, 0.5, step)
        times.append(k * dt)
        speeds.append((profile_point.v_m_s, profile_point.w_rad_s))
        rows.append((profile_point, lagged.step(0.3, 0.5, 0.0, 0.0, step, False)))
    speeds = np.array(speeds)
    for k, (profile_point, point) in enumerate(rows):
        then = max(times[k] - lag_s, 0.0)
        assert point.v_m_s == pytest.approx(np.interp(then, times, speeds[:, 0]), abs=1e-12)
        assert point.w_rad_s == pytest.approx(np.interp(then, times, speeds[:, 1]), abs=1e-12)
        assert point.v_dot_m_s2 == pytest.approx(profile_point.v_dot_m_s2, abs=1e-12)
    assert any(point.v_m_s < now.v_m_s - 1e-3 for now, point in rows)   # behind in the rise
    with pytest.raises(InvalidParameterError, match='measurement_lag_s'):
        CmdVelReference(CmdVelShaper(MODEL_ROBOT, MODEL_MOTOR), measurement_lag_s=-0.01)


# --- The closed loop on a robot the model does not know ----------------------------------

@pytest.fixture(scope='module', params=[0.75, 1.25], ids=['lighter', 'heavier'])
def robot(request):
    """Give the unknown robot, and the model identified from it (as calibrate would)."""
    plant = unknown_robot(request.param)
    return plant, identified_model(plant, seconds=30.0)


def _step(plant, model, command, seconds=2.5, **base):
    run = run_base(plant, ModelBase(*model, measurement_lag_s=ENCODER_LAG_S, **base),
                   step_driver(*command), seconds,
                   encoder=ENCODER, nominal_robot=MODEL_ROBOT)
    axis, target = ('v', command[0]) if command[0] else ('w', command[1])
    return run, step_response(run.column('t'), run.column(axis), target)


@pytest.mark.parametrize('command', STEPS)
def test_calibrated_steps_rise_as_the_limits_allow_without_overshoot(robot, command):
    plant, model = robot
    run, response = _step(plant, model, command)
    allowed = shaped_rise_time(CmdVelShaper(*model), *command)
    assert response.overshoot <= 0.05
    assert abs(response.rise_time_s / allowed - 1.0) <= 0.2, (response.rise_time_s, allowed)
    assert abs(response.final_error) <= 0.01
    assert not run.column('saturated').any()


@pytest.mark.parametrize('command', STEPS)
def test_uncalibrated_the_integral_settles_within_3_percent(robot, command):
    plant, _ = robot
    run, response = _step(plant, (MODEL_ROBOT, MODEL_MOTOR), command)
    assert abs(response.final_error) <= 0.03
    assert response.overshoot <= 0.05
    assert not run.column('saturated').any()
    # Without it (the paper's computed torque), the dead band and friction leave 7-20 %.
    _, proportional = _step(plant, (MODEL_ROBOT, MODEL_MOTOR), command, k_i=(0.0, 0.0),
                            gains=DynamicGains())
    assert abs(proportional.final_error) > 0.05


@pytest.mark.parametrize('calibrated', [True, False], ids=['calibrated', 'uncalibrated'])
def test_a_teleop_sequence_ends_no_command_saturated_and_reverses_no_wheel(robot, calibrated):
    plant, model = robot
    run = run_base(plant, ModelBase(*(model if calibrated else (MODEL_ROBOT, MODEL_MOTOR)),
                                    measurement_lag_s=ENCODER_LAG_S),
                   teleop_driver(TELEOP_KEYS), sum(key[0] for key in TELEOP_KEYS) + 1.0,
                   encoder=ENCODER, nominal_robot=MODEL_ROBOT)
    assert commands_ending_saturated(run) == 0
    assert reversals_against(run, MODEL_ROBOT) == 0
    # And the robot did what the keys said: at rest at the end, every key's speed reached.
    assert abs(run.column('v')[-1]) < 0.005


def test_reversals_against_the_command_are_counted():
    """The measure itself: an overshooting stop reverses a wheel against a zero command."""
    from wmr_sim.base_loop import BaseRun, COLUMNS
    t = np.arange(0.0, 1.0, 0.01)
    speed = np.where(t < 0.5, 3.0, -0.5)                   # forward, then back past zero
    rows = np.zeros((len(t), len(COLUMNS)))
    rows[:, COLUMNS.index('t')] = t
    rows[:, COLUMNS.index('v_cmd')] = np.where(t < 0.4, 0.15, 0.0)
    rows[:, COLUMNS.index('right_speed')] = speed
    rows[:, COLUMNS.index('left_speed')] = speed
    assert reversals_against(BaseRun(rows, 0.01), MODEL_ROBOT) == 2
    rows[:, COLUMNS.index('v_cmd')] = np.where(t < 0.4, 0.15, -0.1)   # asked for: fine
    assert reversals_against(BaseRun(rows, 0.01), MODEL_ROBOT) == 0


def test_the_model_robot_is_the_controllers_default():
    """The bench's uncalibrated model is what dynamic_controller runs with no params file."""
    assert MODEL_ROBOT == RobotParams() and MODEL_MOTOR == MotorParams()
    assert dataclasses.replace(unknown_robot(1.0).motor, deadband_duty=0.0) == MotorParams()


def test_every_row_of_the_benchmarks_base_table_is_what_its_command_gives():
    """Recompute docs/BENCHMARKS.md's base table row by row.

    The PID and motors' limit rows with the gains the full grid picked (the grid search
    itself runs in test_bench at a tiny size).
    """
    import re
    from bench import bench_base
    from conftest import REPO
    text = (REPO / 'docs' / 'BENCHMARKS.md').read_text()
    section = text.split('## The base under a driver', 1)[1].split('\n## ', 1)[0]
    section = section.split('\n### ', 1)[0]      # the simulation's table, not the firmware's
    lines = [line for line in section.splitlines() if line.startswith('| mass x')]
    assert len(lines) == 40
    specs = bench_base.scenarios(tiny=False)
    cache = {}
    for line in lines:
        robot, scenario, controller = [cell.strip() for cell in line.split('|')[1:4]]
        scale = float(robot.split('x')[1])
        if scale not in cache:
            plant = bench_base.unknown_robot(scale)
            cache[scale] = (plant, bench_base.models(plant))
        plant, models = cache[scale]
        if controller in models:
            row = bench_base.model_row(plant, scale, models[controller], controller, scenario,
                                       specs[scenario])
        elif controller.startswith("motors' limit"):
            k_p = float(re.search(r'k_p (\S+)\)', controller).group(1))
            row = bench_base.motor_limit_row(plant, scale, scenario, specs[scenario], (k_p,))
        else:
            kp, ki, kd, ff = re.match(r'wheel PID \(kp (\S+), ki (\S+), kd (\S+), ff (\S+)\)',
                                      controller).groups()
            row = bench_base.pid_row(plant, scale, (float(kp), float(ki), float(kd),
                                                    ff == 'True'), scenario, specs[scenario])
        assert bench_base.table_line(row) == line
