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
