"""The computed-torque dynamic controller, and the kinematic-only alternative.

Computed torque (paper eqs. 51-52 as corrected in paper-notes), for the reduced model
M v_dot + V v + F = B tau:

    tau = B^-1 [ M (v_c_dot + K_p (v_c - v)) + V v ] + F(phi_dot)

so that on the exact model the velocity error e = v_c - v obeys e_dot = -K_p e. The torques
become PWM duty through the inverse motor model (``DcMotor.duty_for_torque``).

``SteadyStateInversion`` is what an Arduino robot with no low-level controller runs
(configuration (b) of the study): each wheel's commanded speed is turned into the duty that
would hold that speed at steady state, with no velocity feedback at all.
"""

from dataclasses import dataclass
import math
from typing import NamedTuple, Optional

from wmr_control.core.dynamics import wheel_friction_N_m
from wmr_control.core.motor import DcMotor, MotorParams
from wmr_control.core.robot import body_to_wheels, RobotParams
from wmr_control.core.validation import check_positive
from wmr_control.errors import InvalidCommandError


@dataclass(frozen=True)
class DynamicGains:
    """Velocity-error gains K_p = diag(k_p_v, k_p_w) [1/s]; Table 1: 10 and 10."""

    k_p_v_1_s: float = 10.0
    k_p_w_1_s: float = 10.0

    def __post_init__(self):
        check_positive('DynamicGains', 'k_p_v_1_s', self.k_p_v_1_s)
        check_positive('DynamicGains', 'k_p_w_1_s', self.k_p_w_1_s)


class WheelCommand(NamedTuple):
    """What goes to the wheels: torques [N m] and duties in [-1, 1], right then left.

    ``saturated`` is True when a torque limit or the driver's duty limit cut the command.
    """

    tau_right_N_m: float
    tau_left_N_m: float
    duty_right: float
    duty_left: float
    saturated: bool


ZERO_COMMAND = WheelCommand(0.0, 0.0, 0.0, 0.0, False)


def _require_finite(**values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise InvalidCommandError(
                f'{name} must be finite, got {value!r}: the command is refused; '
                'check the controller upstream and the measurements it gets')


def _clip(value: float, limit: Optional[float]):
    if limit is None or abs(value) <= limit:
        return value, False
    return math.copysign(limit, value), True


class ComputedTorqueController:
    """(v_c, w_c, their rates, measured v, w) -> wheel torques and duty."""

    def __init__(self, robot: RobotParams, motor: MotorParams,
                 gains: DynamicGains = DynamicGains(),
                 torque_limit_N_m: Optional[float] = None):
        if torque_limit_N_m is not None:
            check_positive('ComputedTorqueController', 'torque_limit_N_m', torque_limit_N_m)
        self.robot = robot
        self.gains = gains
        self.torque_limit_N_m = torque_limit_N_m
        self._motor = DcMotor(motor)

    def set_battery_voltage(self, volts: float) -> None:
        """Map torque to duty with this measured battery voltage from now on."""
        self._motor.battery_voltage_V = volts

    def torques(self, v_c: float, w_c: float, v_c_dot: float, w_c_dot: float,
                v: float, w: float):
        """Compute the model torques, right then left [N m], friction compensated, unlimited."""
        robot = self.robot
        m = robot.mass_kg
        a = robot.com_offset_m
        accel_v = v_c_dot + self.gains.k_p_v_1_s * (v_c - v)
        accel_w = w_c_dot + self.gains.k_p_w_1_s * (w_c - w)
        force = m * accel_v - m * a * w * w
        moment = robot.inertia_about_p_kg_m2 * accel_w + m * a * v * w
        r = robot.wheel_radius_m
        turn = moment / robot.half_track_m
        right_speed, left_speed = body_to_wheels(robot, v, w)
        return (r * (force + turn) / 2.0 + wheel_friction_N_m(robot, right_speed),
                r * (force - turn) / 2.0 + wheel_friction_N_m(robot, left_speed))

    def command(self, v_c: float, w_c: float, v_c_dot: float, w_c_dot: float,
                v: float, w: float) -> WheelCommand:
        """Torques limited, then turned into duty at the measured wheel speeds."""
        _require_finite(v_c=v_c, w_c=w_c, v_c_dot=v_c_dot, w_c_dot=w_c_dot, v=v, w=w)
        tau_right, tau_left = self.torques(v_c, w_c, v_c_dot, w_c_dot, v, w)
        tau_right, cut_right = _clip(tau_right, self.torque_limit_N_m)
        tau_left, cut_left = _clip(tau_left, self.torque_limit_N_m)
        right_speed, left_speed = body_to_wheels(self.robot, v, w)
        duty_right, sat_right = self._motor.duty_for_torque(tau_right, right_speed)
        duty_left, sat_left = self._motor.duty_for_torque(tau_left, left_speed)
        return WheelCommand(tau_right, tau_left, duty_right, duty_left,
                            cut_right or cut_left or sat_right or sat_left)


class SteadyStateInversion:
    """(v_c, w_c) -> the duty that holds those wheel speeds at steady state; no feedback.

    At steady state the motor's torque only balances friction, so the duty is that of the
    back-EMF at the commanded speed plus the friction torque. The torques it reports are
    those the motors give at the measured wheel speeds.
    """

    def __init__(self, robot: RobotParams, motor: MotorParams):
        self.robot = robot
        self._motor = DcMotor(motor)

    def set_battery_voltage(self, volts: float) -> None:
        """Map speed to duty with this measured battery voltage from now on."""
        self._motor.battery_voltage_V = volts

    def command(self, v_c: float, w_c: float, v: float, w: float) -> WheelCommand:
        """Duty for the commanded speeds, and the torque it gives at the measured ones."""
        _require_finite(v_c=v_c, w_c=w_c, v=v, w=w)
        robot = self.robot
        motor = self._motor
        right_cmd, left_cmd = body_to_wheels(robot, v_c, w_c)
        duty_right, sat_right = motor.duty_for_torque(
            wheel_friction_N_m(robot, right_cmd), right_cmd)
        duty_left, sat_left = motor.duty_for_torque(
            wheel_friction_N_m(robot, left_cmd), left_cmd)
        right_speed, left_speed = body_to_wheels(robot, v, w)
        return WheelCommand(motor.torque_N_m(duty_right, right_speed),
                            motor.torque_N_m(duty_left, left_speed),
                            duty_right, duty_left, sat_right or sat_left)
