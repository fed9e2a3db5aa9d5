"""Adaptive computed torque (configuration d): the dynamic model's parameters learnt on line.

The reduced model (eq. 38 with wheel friction) is linear in the parameters
p = [m, J_p, m a, b, c] (J_p = I_c + m a^2; b, c: per-wheel viscous and Coulomb friction):

    M v_dot + V v + F = u = Y(v_dot, v) p,   u = B tau (force, moment),
    Y(alpha, v) = [[alpha_v, 0,       -w^2,  (phi_r + phi_l)/R,   (s_r + s_l)/R      ],
                   [0,       alpha_w,  v w,  L (phi_r - phi_l)/R, L (s_r - s_l)/R    ]]

with phi the wheel speeds and s = tanh(phi / 0.05) the smooth sign. The control law is the
computed torque with the estimates, u = Y(alpha, v) p_hat, alpha = v_c_dot + K_p (v_c - v).
Then, with e = v_c - v and p_tilde = p_hat - p, the closed loop is M (e_dot + K_p e) =
-Y p_tilde, and for V = e^T M e / 2 + p_tilde^T Gamma^-1 p_tilde / 2 the update law

    p_hat_dot = Gamma Y^T e

gives V_dot = -e^T M K_p e <= 0: the velocity error goes to zero and the estimates stay
bounded (docs/MODEL.md has the steps). The estimates are projected on a box of physical
values (positive mass and inertia, non-negative friction); with the true parameters inside
the box, projection only makes V_dot more negative (Martins et al. 2008 use the same
argument). The estimates converge to the true values only if the motion excites them.
"""

from dataclasses import dataclass, replace
import math
from typing import Tuple

from wmr_control.core.computed_torque import _clip, _require_finite, DynamicGains, WheelCommand
from wmr_control.core.motor import DcMotor, MotorParams
from wmr_control.core.robot import body_to_wheels, RobotParams
from wmr_control.core.validation import check_non_negative, check_positive

PARAMETERS = ('mass_kg', 'inertia_about_p_kg_m2', 'mass_times_offset_kg_m',
              'viscous_friction_N_m_s', 'coulomb_friction_N_m')


@dataclass(frozen=True)
class AdaptationGains:
    """Gamma = diag of the five adaptation gains (units: parameter^2 per (m/s)^2 s or so)."""

    mass: float = 20.0
    inertia: float = 10.0
    mass_offset: float = 0.5
    viscous: float = 0.002
    coulomb: float = 0.01

    def __post_init__(self):
        for name in ('mass', 'inertia', 'mass_offset', 'viscous', 'coulomb'):
            check_non_negative('AdaptationGains', name, getattr(self, name))


@dataclass(frozen=True)
class ParameterBounds:
    """The box the estimates are projected on.

    A factor range around the initial guess for mass and inertia, an absolute range for m a,
    and upper limits for the frictions.
    """

    low_factor: float = 0.2
    high_factor: float = 5.0
    max_mass_offset_kg_m: float = 2.0
    max_viscous_N_m_s: float = 1.0
    max_coulomb_N_m: float = 2.0

    def __post_init__(self):
        check_positive('ParameterBounds', 'low_factor', self.low_factor)
        check_positive('ParameterBounds', 'high_factor', self.high_factor)
        check_non_negative('ParameterBounds', 'max_mass_offset_kg_m', self.max_mass_offset_kg_m)


class AdaptiveComputedTorque:
    """Computed torque whose model parameters follow the Lyapunov update law above."""

    def __init__(self, initial: RobotParams, motor: MotorParams,
                 gains: DynamicGains = DynamicGains(),
                 adaptation: AdaptationGains = AdaptationGains(),
                 bounds: ParameterBounds = ParameterBounds(), torque_limit_N_m=None):
        self.initial = initial
        self.gains = gains
        self.gamma = (adaptation.mass, adaptation.inertia, adaptation.mass_offset,
                      adaptation.viscous, adaptation.coulomb)
        self.torque_limit_N_m = torque_limit_N_m
        self._motor = DcMotor(motor)
        self.estimate = [initial.mass_kg, initial.inertia_about_p_kg_m2,
                         initial.mass_kg * initial.com_offset_m, initial.viscous_friction_N_m_s,
                         initial.coulomb_friction_N_m]
        self._low = [initial.mass_kg * bounds.low_factor,
                     initial.inertia_about_p_kg_m2 * bounds.low_factor,
                     -bounds.max_mass_offset_kg_m, 0.0, 0.0]
        self._high = [initial.mass_kg * bounds.high_factor,
                      initial.inertia_about_p_kg_m2 * bounds.high_factor,
                      bounds.max_mass_offset_kg_m, bounds.max_viscous_N_m_s,
                      bounds.max_coulomb_N_m]

    def set_battery_voltage(self, volts: float) -> None:
        """Map torque to duty with this measured battery voltage from now on."""
        self._motor.battery_voltage_V = volts

    def estimated_robot(self) -> RobotParams:
        """Give the current estimates as RobotParams (I_c and a recovered from J_p, m a)."""
        m, j_p, m_a, b, c = self.estimate
        a = m_a / m
        return replace(self.initial, mass_kg=m, inertia_kg_m2=max(j_p - m * a * a, 1e-9),
                       com_offset_m=a, viscous_friction_N_m_s=b, coulomb_friction_N_m=c)

    def _regressor(self, alpha_v: float, alpha_w: float, v: float, w: float):
        robot = self.initial
        right, left = body_to_wheels(robot, v, w)
        speed = robot.coulomb_speed_rad_s
        s_r, s_l = math.tanh(right / speed), math.tanh(left / speed)
        r, half_track = robot.wheel_radius_m, robot.half_track_m
        return ((alpha_v, 0.0, -w * w, (right + left) / r, (s_r + s_l) / r),
                (0.0, alpha_w, v * w, half_track * (right - left) / r,
                 half_track * (s_r - s_l) / r))

    def command(self, v_c: float, w_c: float, v_c_dot: float, w_c_dot: float, v: float,
                w: float, dt_s: float) -> WheelCommand:
        """Torques and duty from the current estimates, then one step of the update law."""
        _require_finite(v_c=v_c, w_c=w_c, v_c_dot=v_c_dot, w_c_dot=w_c_dot, v=v, w=w)
        e_v, e_w = v_c - v, w_c - w
        row_force, row_moment = self._regressor(v_c_dot + self.gains.k_p_v_1_s * e_v,
                                                w_c_dot + self.gains.k_p_w_1_s * e_w, v, w)
        p = self.estimate
        force = sum(y * q for y, q in zip(row_force, p))
        moment = sum(y * q for y, q in zip(row_moment, p))
        robot = self.initial
        r, turn = robot.wheel_radius_m, moment / robot.half_track_m
        tau_right, cut_right = _clip(r * (force + turn) / 2.0, self.torque_limit_N_m)
        tau_left, cut_left = _clip(r * (force - turn) / 2.0, self.torque_limit_N_m)
        right_speed, left_speed = body_to_wheels(robot, v, w)
        duty_right, sat_right = self._motor.duty_for_torque(tau_right, right_speed)
        duty_left, sat_left = self._motor.duty_for_torque(tau_left, left_speed)
        # p_hat += dt Gamma Y^T e, projected on the box.
        self.estimate = [min(max(q + dt_s * g * (yf * e_v + ym * e_w), low), high)
                         for q, g, yf, ym, low, high in zip(p, self.gamma, row_force, row_moment,
                                                            self._low, self._high)]
        return WheelCommand(tau_right, tau_left, duty_right, duty_left,
                            cut_right or cut_left or sat_right or sat_left)

    def parameters(self) -> Tuple[float, ...]:
        """Give the estimates in PARAMETERS order."""
        return tuple(self.estimate)
