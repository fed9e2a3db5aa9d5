"""The DC motor and driver model, forward and inverse."""

import math

from numpy.testing import assert_allclose
import pytest

from wmr_control.core.motor import DcMotor, MotorParams
from wmr_control.errors import InvalidParameterError


def test_defaults_match_the_pololu_datasheet_figures():
    params = MotorParams()
    assert params.no_load_speed_rad_s * 60 / (2 * math.pi) == pytest.approx(200, rel=0.05)
    assert params.stall_torque_N_m == pytest.approx(2.06, rel=0.03)
    stall_current_A = params.battery_voltage_V / params.armature_resistance_ohm
    assert stall_current_A == pytest.approx(5.5, rel=0.01)


@pytest.mark.parametrize('deadband', [0.0, 0.08])
def test_inverse_after_forward_is_identity_below_saturation(rng, deadband):
    motor = DcMotor(MotorParams(deadband_duty=deadband))
    for duty, speed in zip(rng.uniform(-1, 1, 200), rng.uniform(-25, 25, 200)):
        if abs(duty) <= deadband:
            continue
        recovered, saturated = motor.duty_for_torque(motor.torque_N_m(duty, speed), speed)
        assert not saturated
        assert recovered == pytest.approx(duty, abs=1e-12)


def test_forward_after_inverse_gives_the_wanted_torque(rng):
    motor = DcMotor(MotorParams(deadband_duty=0.05))
    for torque, speed in zip(rng.uniform(-1, 1, 100), rng.uniform(-10, 10, 100)):
        duty, saturated = motor.duty_for_torque(torque, speed)
        assert not saturated
        assert_allclose(motor.torque_N_m(duty, speed), torque, atol=1e-12)


def test_saturation_is_reported_and_applied():
    motor = DcMotor(MotorParams())
    duty, saturated = motor.duty_for_torque(50.0, 0.0)
    assert saturated and duty == 1.0
    assert motor.torque_N_m(1.7, 0.0) == motor.torque_N_m(1.0, 0.0)


def test_deadband_gives_no_voltage():
    motor = DcMotor(MotorParams(deadband_duty=0.1))
    assert motor.voltage_V(0.09) == 0.0
    assert motor.voltage_V(-0.1) == 0.0
    assert motor.voltage_V(1.0) == pytest.approx(12.0)


@pytest.mark.parametrize('field, value', [('armature_resistance_ohm', 0.0),
                                          ('gearbox_efficiency', 1.5),
                                          ('battery_voltage_V', math.nan),
                                          ('deadband_duty', 1.0)])
def test_invalid_motor_parameters_name_the_field(field, value):
    with pytest.raises(InvalidParameterError, match=f'MotorParams.{field}'):
        MotorParams(**{field: value})


@pytest.mark.parametrize('wheel_speed', [-20.0, -5.0, 0.0, 5.0, 20.0])
@pytest.mark.parametrize('torque', [-3.0, -0.2, 0.0, 0.2, 3.0])
def test_the_duty_asked_for_keeps_the_current_under_the_limit(torque, wheel_speed):
    params = MotorParams(max_current_A=1.2)            # a TB6612FNG on a 5.5 A-stall motor
    motor = DcMotor(params)
    duty, saturated = motor.duty_for_torque(torque, wheel_speed)
    current = ((params.battery_voltage_V * duty - params.wheel_back_emf_V_s_per_rad
                * wheel_speed) / params.armature_resistance_ohm)
    assert abs(current) <= 1.2 + 1e-9 or abs(duty) == params.max_duty
    unlimited_duty, unlimited_saturated = DcMotor(MotorParams()).duty_for_torque(
        torque, wheel_speed)
    if abs(torque) > params.max_torque_N_m:
        assert saturated                                # the cut is counted
    else:
        assert (duty, saturated) == (unlimited_duty, unlimited_saturated)


def test_the_plant_never_delivers_more_than_the_current_limit():
    from wmr_sim.plant import PlantParams, rate_function
    limit = MotorParams(max_current_A=1.2)
    plant = rate_function(PlantParams(motor=limit))
    free = rate_function(PlantParams())
    # Standing still at full duty: stall current 5.5 A unlimited, 1.2 A limited.
    state = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    accel_limited = plant(0.0, state, (1.0, 1.0))[3]
    accel_free = free(0.0, state, (1.0, 1.0))[3]
    assert accel_limited == pytest.approx(accel_free * limit.max_torque_N_m
                                          / MotorParams().stall_torque_N_m, rel=1e-9)
    assert DcMotor(limit).torque_N_m(1.0, 0.0) == pytest.approx(limit.max_torque_N_m)
    # Reversing at speed: the unlimited back-EMF-plus-battery current is about twice stall.
    assert DcMotor(limit).torque_N_m(-1.0, 20.0) == pytest.approx(-limit.max_torque_N_m)


def test_the_batch_simulator_refuses_a_current_limit_it_cannot_model():
    from wmr_control.core.robot import RobotParams
    from wmr_sim.batch import BatchModel
    with pytest.raises(InvalidParameterError, match='no driver current limit'):
        BatchModel.from_params([RobotParams()], [MotorParams(max_current_A=2.0)])
