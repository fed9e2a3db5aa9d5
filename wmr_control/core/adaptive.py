"""Adaptive computed torque (configuration d): the dynamic model's parameters learnt on line.

The reduced model (eq. 38 with wheel friction) is linear in the parameters
p = [m, J_p, m a, b, c] (J_p = I_c + m a^2; b, c: per-wheel viscous and Coulomb friction):

    M v_dot + V v + F = Y(v_dot, v) p = u = (force, moment) of the wheel torques,
    Y(alpha, v) = [[alpha_v, 0,       -w^2,  (phi_r + phi_l)/R,   (s_r + s_l)/R      ],
                   [0,       alpha_w,  v w,  L (phi_r - phi_l)/R, L (s_r - s_l)/R    ]]

with phi the wheel speeds and s = tanh(phi / coulomb_speed) the smooth sign. The control law
is the computed torque with the estimates, u = Y(alpha, v) p_hat, alpha = v_c_dot +
K_p (v_c - v): certainty equivalence.

The estimates learn from what the robot did, not from the tracking error. Integrated over a
window [t0, t1] the model reads W p = U: W's first two columns are the speed changes
v(t1) - v(t0), w(t1) - w(t0), the others the integrals of Y's columns, and U the integral of
the force and moment the motors gave for the duty that was applied (the model motor at the
wheel's mean speed over each period, exact for a back-EMF linear in speed). No derivative of
a measurement is taken. The prediction error of a window is eps = W p_hat - U = W p~, and
the update is the projection algorithm (normalised gradient):

    p_hat += -mu Gamma W^T (W Gamma W^T + nu I)^-1 eps,   mu = min(1, window / time_constant)

then clipped to a box of physical values (``ParameterBounds``). For the exact model
(eps = W p~) this gives p~+ = (I - mu P) p~ with P a Gamma^-1-orthogonal projection:
||p~||_Gamma^-1 never grows, whatever the control rate (no step can overshoot), and the
clip to a box containing p cannot make it grow either. It shrinks along each direction the
motion excites; p_hat converges to p only under persistent excitation (docs/MODEL.md).

Two guards keep the data honest: a window in which a wheel was saturated or torque-limited
is dropped (the plant did not get what the model computes), and an error within the dead
zone (what the sensors cannot resolve) moves nothing.
"""

from dataclasses import dataclass, replace
import math
from typing import Dict, List, Optional, Tuple

from wmr_control.core.computed_torque import _clip, _require_finite, DynamicGains, WheelCommand
from wmr_control.core.motor import DcMotor, MotorParams
from wmr_control.core.robot import body_to_wheels, RobotParams
from wmr_control.core.validation import check_non_negative, check_positive
from wmr_control.errors import InvalidParameterError

PARAMETERS = ('mass_kg', 'inertia_about_p_kg_m2', 'mass_times_offset_kg_m',
              'viscous_friction_N_m_s', 'coulomb_friction_N_m')


@dataclass(frozen=True)
class AdaptationGains:
    """How fast the estimates move, and when they do not.

    ``time_constant_s``: each window closes min(1, window / time_constant) of the gap its
    prediction error shows. ``window_s``: the prediction error is integrated over this long
    (at least one control period; longer averages out encoder quantisation).
    ``dead_zone_N``: no update while the window's mean prediction error (force, and moment
    over the half track) is below this [N]; see ``encoder_dead_zone_N``.
    """

    time_constant_s: float = 2.0
    window_s: float = 0.1
    dead_zone_N: float = 0.0

    def __post_init__(self):
        check_positive('AdaptationGains', 'time_constant_s', self.time_constant_s)
        check_positive('AdaptationGains', 'window_s', self.window_s)
        check_non_negative('AdaptationGains', 'dead_zone_N', self.dead_zone_N)


def encoder_dead_zone_N(robot: RobotParams, counts_per_rev: int, period_s: float,
                        window_s: float, noise_rad: float = 0.0) -> float:
    """Give the dead zone [N] that encoder speeds leave in a window's prediction error.

    A wheel speed measured over one period is off by up to one count plus three standard
    deviations of the angle noise at each end: (2 pi / counts_per_rev + 3 sqrt(2) noise) /
    period_s. A window's speed change carries two such errors, read as a force m dv / window.
    """
    check_positive('encoder_dead_zone_N', 'counts_per_rev', counts_per_rev)
    check_positive('encoder_dead_zone_N', 'period_s', period_s)
    check_positive('encoder_dead_zone_N', 'window_s', window_s)
    check_non_negative('encoder_dead_zone_N', 'noise_rad', noise_rad)
    angle = 2.0 * math.pi / counts_per_rev + 3.0 * math.sqrt(2.0) * noise_rad
    speed_error = angle * robot.wheel_radius_m / period_s
    return 2.0 * robot.mass_kg * speed_error / max(window_s, period_s)


@dataclass(frozen=True)
class SpeedResolution:
    """What measured speeds resolve.

    Encoder counts per wheel turn, the period they are counted over [s] (the odometry's),
    and the wheel-angle noise std [rad].
    """

    counts_per_rev: int
    period_s: float
    noise_rad: float = 0.0

    def __post_init__(self):
        check_positive('SpeedResolution', 'counts_per_rev', self.counts_per_rev)
        check_positive('SpeedResolution', 'period_s', self.period_s)
        check_non_negative('SpeedResolution', 'noise_rad', self.noise_rad)


@dataclass(frozen=True)
class ParameterBounds:
    """The box the estimates are projected on: what a real robot of this kind can be.

    Mass and inertia within a factor range of the nominal model (a robot whose mass is not
    known to a factor of two has not been weighed); the CoM within ``max_com_offset_m`` of
    the axle (None: the half track, the robot's own size); each wheel's friction no more
    than the motor can overcome: Coulomb at most ``friction_share`` of the stall torque,
    viscous at most that share of it at the no-load speed (None: from the motor).
    """

    low_factor: float = 0.5
    high_factor: float = 2.0
    max_com_offset_m: Optional[float] = None
    max_viscous_N_m_s: Optional[float] = None
    max_coulomb_N_m: Optional[float] = None
    friction_share: float = 0.5

    def __post_init__(self):
        check_positive('ParameterBounds', 'low_factor', self.low_factor)
        check_positive('ParameterBounds', 'high_factor', self.high_factor)
        if self.low_factor > 1.0 or self.high_factor < 1.0:
            raise InvalidParameterError(
                f'ParameterBounds needs low_factor <= 1 <= high_factor (the nominal model is '
                f'inside the box), got {self.low_factor!r} and {self.high_factor!r}')
        for name in ('max_com_offset_m', 'max_viscous_N_m_s', 'max_coulomb_N_m'):
            if getattr(self, name) is not None:
                check_non_negative('ParameterBounds', name, getattr(self, name))
        check_positive('ParameterBounds', 'friction_share', self.friction_share)

    def box(self, nominal: RobotParams, motor: MotorParams):
        """Give (low, high), each in PARAMETERS order, for this nominal robot and motor."""
        offset = nominal.half_track_m if self.max_com_offset_m is None else self.max_com_offset_m
        coulomb = (self.friction_share * motor.stall_torque_N_m if self.max_coulomb_N_m is None
                   else self.max_coulomb_N_m)
        viscous = (self.friction_share * motor.stall_torque_N_m / motor.no_load_speed_rad_s
                   if self.max_viscous_N_m_s is None else self.max_viscous_N_m_s)
        high_mass = nominal.mass_kg * self.high_factor
        low = (nominal.mass_kg * self.low_factor, nominal.inertia_about_p_kg_m2 * self.low_factor,
               -high_mass * offset, 0.0, 0.0)
        high = (high_mass, nominal.inertia_about_p_kg_m2 * self.high_factor, high_mass * offset,
                max(viscous, nominal.viscous_friction_N_m_s),
                max(coulomb, nominal.coulomb_friction_N_m))
        return low, high


class AdaptiveComputedTorque:
    """Computed torque whose model parameters follow the projection algorithm above."""

    def __init__(self, initial: RobotParams, motor: MotorParams,
                 gains: DynamicGains = DynamicGains(),
                 adaptation: AdaptationGains = AdaptationGains(),
                 bounds: ParameterBounds = ParameterBounds(), torque_limit_N_m=None,
                 speeds_are_period_means: bool = False,
                 resolution: Optional[SpeedResolution] = None):
        self.initial = initial
        if resolution is not None:
            # What the encoders cannot resolve must not move the estimates: the dead zone
            # is sized here, from the resolution, for every caller alike.
            adaptation = replace(adaptation, dead_zone_N=max(
                adaptation.dead_zone_N, encoder_dead_zone_N(
                    initial, resolution.counts_per_rev, resolution.period_s,
                    adaptation.window_s, resolution.noise_rad)))
        # Encoder odometry gives each period's mean speed (counts over the period), not the
        # speed at its end: the learning pairs periods accordingly (see _learn).
        self.speeds_are_period_means = speeds_are_period_means
        self._last_period = None   # period means of the previous period (period-mean mode)
        self.gains = gains
        self.adaptation = adaptation
        self.torque_limit_N_m = torque_limit_N_m
        self._motor = DcMotor(motor)
        self.estimate = [initial.mass_kg, initial.inertia_about_p_kg_m2,
                         initial.mass_kg * initial.com_offset_m, initial.viscous_friction_N_m_s,
                         initial.coulomb_friction_N_m]
        self._low, self._high = bounds.box(initial, motor)
        # Gamma: the parameters' own scales (the box's widths), so that each moves in
        # proportion to how little it is known.
        self._gamma = [(high - low) ** 2 for low, high in zip(self._low, self._high)]
        self._nu = max(adaptation.dead_zone_N, 1e-3) ** 2
        self._previous = None      # (v, w, duty_right, duty_left, saturated) of the last call
        self._window = _Window()
        self.frozen_steps = 0      # periods dropped because a wheel was saturated or limited
        self.updates = 0           # windows that moved the estimates
        self.standstill_steps = 0   # periods dropped: a wheel near standstill or reversing

    def set_battery_voltage(self, volts: float) -> None:
        """Map torque to duty with this measured battery voltage from now on."""
        self._motor.battery_voltage_V = volts

    def estimated_robot(self) -> RobotParams:
        """Give the current estimates as RobotParams (I_c and a recovered from J_p, m a)."""
        m, j_p, m_a, b, c = self.estimate
        a = m_a / m
        return replace(self.initial, mass_kg=m, inertia_kg_m2=max(j_p - m * a * a, 1e-9),
                       com_offset_m=a, viscous_friction_N_m_s=b, coulomb_friction_N_m=c)

    def _wheel_terms(self, v: float, w: float):
        """Give Y's velocity columns (3 to 5) at (v, w), force row then moment row."""
        robot = self.initial
        right, left = body_to_wheels(robot, v, w)
        speed = robot.coulomb_speed_rad_s
        s_r, s_l = math.tanh(right / speed), math.tanh(left / speed)
        r, half_track = robot.wheel_radius_m, robot.half_track_m
        return ((-w * w, (right + left) / r, (s_r + s_l) / r),
                (v * w, half_track * (right - left) / r, half_track * (s_r - s_l) / r))

    def command(self, v_c: float, w_c: float, v_c_dot: float, w_c_dot: float, v: float,
                w: float, dt_s: float) -> WheelCommand:
        """Learn from the period that ended (``dt_s`` long; 0: none), then command."""
        _require_finite(v_c=v_c, w_c=w_c, v_c_dot=v_c_dot, w_c_dot=w_c_dot, v=v, w=w)
        if self._previous is not None and dt_s > 0.0:
            self._learn(v, w, dt_s)
        e_v, e_w = v_c - v, w_c - w
        alpha_v = v_c_dot + self.gains.k_p_v_1_s * e_v
        alpha_w = w_c_dot + self.gains.k_p_w_1_s * e_w
        (f3, f4, f5), (m3, m4, m5) = self._wheel_terms(v, w)
        m, j_p, m_a, b, c = self.estimate
        force = m * alpha_v + m_a * f3 + b * f4 + c * f5
        moment = j_p * alpha_w + m_a * m3 + b * m4 + c * m5
        robot = self.initial
        r, turn = robot.wheel_radius_m, moment / robot.half_track_m
        tau_right, cut_right = _clip(r * (force + turn) / 2.0, self.torque_limit_N_m)
        tau_left, cut_left = _clip(r * (force - turn) / 2.0, self.torque_limit_N_m)
        right_speed, left_speed = body_to_wheels(robot, v, w)
        duty_right, sat_right = self._motor.duty_for_torque(tau_right, right_speed)
        duty_left, sat_left = self._motor.duty_for_torque(tau_left, left_speed)
        saturated = cut_right or cut_left or sat_right or sat_left
        self._previous = (v, w, duty_right, duty_left, saturated)
        return WheelCommand(tau_right, tau_left, duty_right, duty_left, saturated)

    def _learn(self, v: float, w: float, dt_s: float) -> None:
        v0, w0, duty_right, duty_left, saturated = self._previous
        robot = self.initial
        right0, left0 = body_to_wheels(robot, v0, w0)
        right1, left1 = body_to_wheels(robot, v, w)
        unknown = self._friction_unknown(right0, right1) or self._friction_unknown(left0, left1)
        if saturated or unknown:
            # The plant did not get the model's torque, or a wheel's friction passed through
            # its sign within the period: this period, and the window it belongs to, say
            # nothing reliable about the parameters.
            self.frozen_steps += saturated
            self.standstill_steps += unknown and not saturated
            self._window = _Window()
            self._last_period = None
            return
        if self.speeds_are_period_means:
            # (v, w) is the mean over the period that ended: its wheel speeds, torques and
            # Y terms are the period's own. The change of two consecutive means is the
            # acceleration weighted by a triangle over both periods, so the other terms are
            # weighted alike: the mean of the two periods' means.
            period = self._period_means(v, w, v, w, duty_right, duty_left)
            last, self._last_period = self._last_period, period
            if last is None:
                return
            start, terms = (last[0], last[1]), [(a + b) / 2.0 for a, b in zip(last[2], period[2])]
        else:
            # Speeds at the period's ends: trapezoids.
            period = self._period_means(v0, w0, v, w, duty_right, duty_left)
            start, terms = (v0, w0), period[2]
        window = self._window
        if window.periods == 0:
            window.start = start
        window.add(dt_s, terms)
        if window.duration_s + 1e-12 >= self.adaptation.window_s:
            self._update(window, v, w)
            self._window = _Window()

    def _period_means(self, v0: float, w0: float, v1: float, w1: float, duty_right: float,
                      duty_left: float):
        """Give (v, w, [Y's force terms, moment terms / L, force, moment / L]) of a period.

        The terms are means over the period from its end speeds (v0, w0) and (v1, w1); the
        torques are the model motor's for the held duty at the wheel's mean speed (exact:
        back-EMF is linear in speed).
        """
        robot = self.initial
        r, half_track = robot.wheel_radius_m, robot.half_track_m
        right, left = body_to_wheels(robot, (v0 + v1) / 2.0, (w0 + w1) / 2.0)
        tau_right = self._motor.torque_N_m(duty_right, right)
        tau_left = self._motor.torque_N_m(duty_left, left)
        before, after = self._wheel_terms(v0, w0), self._wheel_terms(v1, w1)
        terms = ([(a + b) / 2.0 for a, b in zip(before[0], after[0])]
                 + [(a + b) / (2.0 * half_track) for a, b in zip(before[1], after[1])]
                 + [(tau_right + tau_left) / r, (tau_right - tau_left) / r])
        return v1, w1, terms

    def _friction_unknown(self, speed0: float, speed1: float) -> bool:
        """Tell whether a wheel's Coulomb friction is unknown over the period.

        The smooth sign changes over a few coulomb_speed: a wheel that starts, ends or
        passes within three of them of standstill has a friction integral its end speeds
        do not give (between, it is +-1 to 0.5 %).
        """
        width = 3.0 * self.initial.coulomb_speed_rad_s
        return min(abs(speed0), abs(speed1)) < width or (speed0 > 0.0) != (speed1 > 0.0)

    def _update(self, window: '_Window', v: float, w: float) -> None:
        half_track = self.initial.half_track_m
        terms = window.terms
        rows = ([v - window.start[0], 0.0] + terms[0:3],
                [0.0, (w - window.start[1]) / half_track] + terms[3:6])
        p = self.estimate
        duration = window.duration_s
        # Per second of window, so that the dead zone and nu are in newtons.
        rows = [[x / duration for x in row] for row in rows]
        error = [sum(y * q for y, q in zip(rows[0], p)) - terms[6] / duration,
                 sum(y * q for y, q in zip(rows[1], p)) - terms[7] / duration]
        size = math.hypot(*error)
        dead_zone = self.adaptation.dead_zone_N
        if size <= dead_zone:
            return
        shrink = 1.0 - dead_zone / size
        error = [shrink * e for e in error]
        gamma = self._gamma
        # S = W Gamma W^T + nu I (2 x 2), then p -= mu Gamma W^T S^-1 eps.
        s00 = sum(g * y * y for g, y in zip(gamma, rows[0])) + self._nu
        s11 = sum(g * y * y for g, y in zip(gamma, rows[1])) + self._nu
        s01 = sum(g * a * b for g, a, b in zip(gamma, rows[0], rows[1]))
        det = s00 * s11 - s01 * s01
        z0 = (s11 * error[0] - s01 * error[1]) / det
        z1 = (s00 * error[1] - s01 * error[0]) / det
        mu = min(1.0, duration / self.adaptation.time_constant_s)
        self.estimate = [min(max(q - mu * g * (y0 * z0 + y1 * z1), low), high)
                         for q, g, y0, y1, low, high in zip(p, gamma, rows[0], rows[1],
                                                            self._low, self._high)]
        self.updates += 1

    def parameters(self) -> Tuple[float, ...]:
        """Give the estimates in PARAMETERS order."""
        return tuple(self.estimate)

    def learning_constants(self) -> Dict[str, object]:
        """Give what the learning uses, for the compiled loop (wmr_sim/compiled.py).

        ``gamma``, ``low``, ``high`` (the box) and ``estimate`` in PARAMETERS order; ``nu``
        [N^2], ``dead_zone_N``, ``window_s``, ``time_constant_s``.
        """
        return {'gamma': list(self._gamma), 'low': list(self._low), 'high': list(self._high),
                'nu': self._nu, 'dead_zone_N': self.adaptation.dead_zone_N,
                'window_s': self.adaptation.window_s,
                'time_constant_s': self.adaptation.time_constant_s,
                'estimate': list(self.estimate)}


class _Window:
    """Integrals over the current learning window.

    ``terms``: Y's three force terms, its three moment terms over L, the force and the
    moment over L, each integrated over the window.
    """

    def __init__(self):
        self.periods = 0
        self.duration_s = 0.0
        self.start: Tuple[float, float] = (0.0, 0.0)
        self.terms: List[float] = [0.0] * 8

    def add(self, dt_s: float, terms: List[float]) -> None:
        self.periods += 1
        self.duration_s += dt_s
        self.terms = [a + dt_s * b for a, b in zip(self.terms, terms)]
