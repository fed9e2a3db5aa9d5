"""Commands from a driver (teleop, Nav2) made into a reference the computed torque can follow.

A driver sends (v, w) at its own rate, in steps, with no acceleration. Fed as they come, a
step asks the computed torque for an infinite acceleration: the duty saturates, the wheels
slip through the gears' dead band one after the other, and the loop has no feedforward.
``CmdVelShaper`` turns the newest command into a profile that the motors can follow:

- the speeds are held to what the motors can sustain at (1 - margin) of the battery voltage
  (both scaled by one factor, so the curvature w / v is kept);
- the acceleration (v_dot, w_dot) rises and falls at a bounded jerk, and arrives at the
  command without overshoot (the rate is at most sqrt(2 jerk |error|), the braking curve);
- the wheel torques the model needs for that acceleration, at the profile's speeds, stay
  within what each motor gives at (1 - margin) of the battery voltage (and of its current
  limit): both accelerations are scaled by one factor, so the profile keeps its direction.

The profile's rate is the computed torque's feedforward. The margin is the share of the
voltage left to the feedback for what the model gets wrong (25 % by default).

``VelocityIntegral`` adds the integral of the velocity error (as an acceleration, so it
passes through the model like the proportional term): a base controller must not leave the
steady error that a wheel PID's integral would remove (friction or a dead band the model
does not know). It stops integrating while the wheels are saturated (anti-windup) and is
bounded by the standstill acceleration budget.

Pure: time enters as ``dt_s``.
"""

from collections import deque
from dataclasses import dataclass
import math
from typing import Deque, NamedTuple, Optional, Tuple

from wmr_control.core.computed_torque import ComputedTorqueController, DynamicGains
from wmr_control.core.limits import CommandLimits
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import body_to_wheels, RobotParams
from wmr_control.core.validation import check_non_negative, check_positive, check_range

#: Gains for drivers' commands (dynamic_controller's defaults): k_p [1/s] per axis, three
#: times the paper's (a driver's command has no outer loop to correct what the velocity
#: loop leaves), and k_i [1/s^2], its poles then at -3.8 and -26 1/s (measured in
#: bench/bench_base.py: no overshoot beyond 1 % on robots 25 % off the model).
BASE_GAINS = DynamicGains(30.0, 30.0)
BASE_K_I = (100.0, 100.0)


@dataclass(frozen=True)
class ShapingParams:
    """How steps are shaped.

    ``margin``: share of the battery voltage (and of the current limit) the profile leaves
    to the feedback, in [0, 1). ``jerk_time_s``: the acceleration reaches its standstill
    limit in this long (jerk = limit / jerk_time_s); 0: no jerk limit.
    """

    margin: float = 0.25
    jerk_time_s: float = 0.1

    def __post_init__(self):
        check_range('ShapingParams', 'margin', self.margin, 0.0, 1.0, high_open=True)
        check_non_negative('ShapingParams', 'jerk_time_s', self.jerk_time_s)


class ShapedCommand(NamedTuple):
    """One point of the profile.

    Speeds [m/s, rad/s], rates [m/s^2, rad/s^2], and whether the command itself had to be
    cut (a speed the motors cannot hold, or a user limit).
    """

    v_m_s: float
    w_rad_s: float
    v_dot_m_s2: float
    w_dot_rad_s2: float
    limited: bool


class MotorEnvelope:
    """What the motors give at (1 - margin) of the battery voltage, per wheel."""

    def __init__(self, robot: RobotParams, motor: MotorParams, margin: float):
        self.robot = robot
        self.motor = motor
        self.share = 1.0 - margin
        self._gain = motor.torque_per_volt_N_m_per_V
        self._emf = motor.wheel_back_emf_V_s_per_rad
        self.battery_V = motor.battery_voltage_V

    def torque_range_N_m(self, wheel_speed_rad_s: float) -> Tuple[float, float]:
        """(lowest, highest) wheel torque the profile may ask for at this wheel speed."""
        volts = self.share * self.motor.max_duty * self.battery_V
        back_emf = self._emf * wheel_speed_rad_s
        low = self._gain * (-volts - back_emf)
        high = self._gain * (volts - back_emf)
        cap = self.share * self.motor.max_torque_N_m
        return max(low, -cap), min(high, cap)

    @property
    def max_wheel_speed_rad_s(self) -> float:
        """Highest wheel speed the budget holds against the model's friction."""
        volts = self.share * self.motor.max_duty * self.battery_V
        robot = self.robot
        # Steady state: gain (V - emf s) = b s + c tanh(s / s0) ~ b s + c above s0.
        speed = ((self._gain * volts - robot.coulomb_friction_N_m)
                 / (self._gain * self._emf + robot.viscous_friction_N_m_s))
        return max(speed, 0.0)


class CmdVelShaper:
    """Newest (v, w) command -> a jerk- and torque-limited profile with its rate."""

    def __init__(self, robot: RobotParams, motor: MotorParams,
                 params: ShapingParams = ShapingParams(),
                 limits: CommandLimits = CommandLimits()):
        self.params = params
        self.limits = limits
        self.envelope = MotorEnvelope(robot, motor, params.margin)
        # The model's torques for an acceleration (with zero velocity error: no feedback).
        self._model = ComputedTorqueController(robot, motor, DynamicGains())
        self._jerk = self._standstill_jerks()
        self.reset()

    def set_battery_voltage(self, volts: float) -> None:
        """Size the budget with this measured battery voltage from now on."""
        self.envelope.battery_V = float(volts)

    def reset(self, v_m_s: float = 0.0, w_rad_s: float = 0.0) -> None:
        """Start the profile at (v, w) (the measured velocity), at rest in acceleration."""
        self.v_m_s, self.w_rad_s = float(v_m_s), float(w_rad_s)
        self.v_dot_m_s2 = self.w_dot_rad_s2 = 0.0

    def standstill_accelerations(self) -> Tuple[float, float]:
        """(v_dot, w_dot) the budget gives from standstill, each alone [m/s^2, rad/s^2]."""
        return (self._budget_scale(0.0, 0.0, 1.0, 0.0, math.inf),
                self._budget_scale(0.0, 0.0, 0.0, 1.0, math.inf))

    def _standstill_jerks(self) -> Tuple[float, float]:
        if self.params.jerk_time_s == 0.0:
            return math.inf, math.inf
        # A user acceleration limit below the motors' also sets the jerk (same ramp time).
        accel_v, accel_w = self.standstill_accelerations()
        if self.limits.max_accel_v_m_s2:
            accel_v = min(accel_v, self.limits.max_accel_v_m_s2)
        if self.limits.max_accel_w_rad_s2:
            accel_w = min(accel_w, self.limits.max_accel_w_rad_s2)
        return accel_v / self.params.jerk_time_s, accel_w / self.params.jerk_time_s

    def limit_speeds(self, v_m_s: float, w_rad_s: float) -> Tuple[float, float]:
        """Hold (v, w) to the user limits and the motors' speed, one factor for both."""
        scale = 1.0
        limits = self.limits
        if limits.max_v_m_s and abs(v_m_s) > limits.max_v_m_s:
            scale = min(scale, limits.max_v_m_s / abs(v_m_s))
        if limits.max_w_rad_s and abs(w_rad_s) > limits.max_w_rad_s:
            scale = min(scale, limits.max_w_rad_s / abs(w_rad_s))
        right, left = body_to_wheels(self.envelope.robot, v_m_s, w_rad_s)
        fastest = max(abs(right), abs(left))
        top = self.envelope.max_wheel_speed_rad_s
        if fastest > top:
            scale = min(scale, top / fastest)
        return v_m_s * scale, w_rad_s * scale

    def _budget_scale(self, v: float, w: float, v_dot: float, w_dot: float,
                      cap: float = 1.0) -> float:
        """Largest s in [0, cap] with the model's torques for s (v_dot, w_dot) in the budget.

        The torques are affine in s: tau(s) = tau(0) + s (tau(1) - tau(0)). With no
        acceleration asked (both zero) it is ``cap``.
        """
        if v_dot == 0.0 and w_dot == 0.0:
            return cap
        robot = self.envelope.robot
        base = self._model.torques(v, w, 0.0, 0.0, v, w)
        full = self._model.torques(v, w, v_dot, w_dot, v, w)
        scale = cap
        for speed, tau0, tau1 in zip(body_to_wheels(robot, v, w), base, full):
            low, high = self.envelope.torque_range_N_m(speed)
            slope = tau1 - tau0
            if slope > 0.0:
                scale = min(scale, (high - tau0) / slope)
            elif slope < 0.0:
                scale = min(scale, (low - tau0) / slope)
        return max(scale, 0.0)

    def step(self, v_command: float, w_command: float, dt_s: float) -> ShapedCommand:
        """Give the profile's point now and its rate over the next ``dt_s``; then move on.

        The point is where the profile is at this control instant (what the feedback
        compares the measurement with) and the rate is the one held until the next: the
        computed torque's feedforward for the period that starts.
        """
        v_target, w_target = self.limit_speeds(v_command, w_command)
        limited = (v_target, w_target) != (v_command, w_command)
        v_now, w_now = self.v_m_s, self.w_rad_s
        if dt_s <= 0.0:
            return ShapedCommand(v_now, w_now, self.v_dot_m_s2, self.w_dot_rad_s2, limited)
        limits = self.limits
        rate_v = _jerk_limited_rate(v_target - v_now, self.v_dot_m_s2, self._jerk[0],
                                    limits.max_accel_v_m_s2 or math.inf, dt_s)
        rate_w = _jerk_limited_rate(w_target - w_now, self.w_dot_rad_s2, self._jerk[1],
                                    limits.max_accel_w_rad_s2 or math.inf, dt_s)
        scale = self._budget_scale(v_now, w_now, rate_v, rate_w)
        rate_v *= scale
        rate_w *= scale
        self.v_m_s, self.v_dot_m_s2 = _advance(v_now, rate_v, v_target, dt_s)
        self.w_rad_s, self.w_dot_rad_s2 = _advance(w_now, rate_w, w_target, dt_s)
        # The rate that takes the profile to its next point (less than asked on arrival).
        return ShapedCommand(v_now, w_now, (self.v_m_s - v_now) / dt_s,
                             (self.w_rad_s - w_now) / dt_s, limited)


def _jerk_limited_rate(error: float, rate: float, jerk: float, max_rate: float,
                       dt_s: float) -> float:
    """Give the next rate towards ``error`` away: braking curve, jerk bound, no overshoot.

    The braking curve is the discrete one: a rate a that falls by jerk dt each period
    covers a^2 / (2 jerk) + a dt / 2 before it is zero, so a may be at most the root of
    that equal to |error|.
    """
    if error == 0.0 and rate == 0.0:
        return 0.0
    wanted = min(max_rate, abs(error) / dt_s)
    if math.isfinite(jerk):
        half_step = 0.5 * jerk * dt_s
        wanted = min(wanted, math.sqrt(half_step * half_step + 2.0 * jerk * abs(error))
                     - half_step)
    wanted = math.copysign(wanted, error)
    if math.isfinite(jerk):
        step = jerk * dt_s
        wanted = min(max(wanted, rate - step), rate + step)
    return wanted


def _advance(value: float, rate: float, target: float, dt_s: float) -> Tuple[float, float]:
    """Move ``value`` at ``rate`` for ``dt_s``; arrive at ``target`` instead of passing it."""
    moved = value + rate * dt_s
    if (target - value) * (target - moved) <= 0.0:
        return target, 0.0
    return moved, rate


class VelocityIntegral:
    """The integral of the velocity error, given as an acceleration [m/s^2, rad/s^2].

    ``k_i_v_1_s2``, ``k_i_w_1_s2``: gains [1/s^2] (0: off); ``bound``: the largest
    correction per axis (the standstill acceleration budget).
    """

    def __init__(self, k_i_v_1_s2: float, k_i_w_1_s2: float,
                 bound: Tuple[float, float] = (math.inf, math.inf)):
        check_non_negative('VelocityIntegral', 'k_i_v_1_s2', k_i_v_1_s2)
        check_non_negative('VelocityIntegral', 'k_i_w_1_s2', k_i_w_1_s2)
        self.gains = (k_i_v_1_s2, k_i_w_1_s2)
        self.bound = bound
        self.reset()

    def reset(self) -> None:
        """Forget the integral (after a stop, or when another controller took over)."""
        self.correction = (0.0, 0.0)

    def update(self, error_v: float, error_w: float, dt_s: float,
               saturated: bool) -> Tuple[float, float]:
        """Integrate the errors over ``dt_s`` unless the wheels were saturated; the correction."""
        if not saturated and dt_s > 0.0:
            self.correction = tuple(
                min(max(old + gain * error * dt_s, -bound), bound)
                for old, gain, error, bound in zip(self.correction, self.gains,
                                                   (error_v, error_w), self.bound))
        return self.correction


def counted_speed_lag_s(rate_hz: float) -> float:
    """Give how far a speed counted over one period of ``rate_hz`` lags the speed [s]: half it."""
    check_positive('counted_speed_lag_s', 'rate_hz', rate_hz)
    return 0.5 / rate_hz


class CmdVelReference:
    """What the computed torque follows under a driver: shaped command, rate, integral.

    ``step`` takes the newest command, the measured velocity and whether the previous wheel
    command saturated; it gives (v, w, v_dot, w_dot, limited) for the control law, the rates
    with the integral's correction added.

    ``measurement_lag_s``: how far behind the profile the measured velocity is [s]: half a
    period for speeds counted over the odometry's period, plus the link's latency before a
    wheel command acts. The velocity error (the law's and the integral's) compares the
    measurement with the profile that long ago, so that neither pushes against a lag that
    is only the measurement's: through the firmware (a serial step of latency, counts over
    10 ms) a 0.3 m/s step overshot by 7 to 12 %, the integral winding up during the rise.
    The rate (the feedforward) is the profile's now.
    """

    def __init__(self, shaper: CmdVelShaper, integral: Optional[VelocityIntegral] = None,
                 measurement_lag_s: float = 0.0):
        check_non_negative('CmdVelReference', 'measurement_lag_s', measurement_lag_s)
        self.shaper = shaper
        self.integral = integral or VelocityIntegral(0.0, 0.0)
        self.measurement_lag_s = measurement_lag_s
        self.active = False
        self._history: Deque[Tuple[float, float, float]] = deque()   # (t, v, w) of the profile

    def reset(self, v_m_s: float = 0.0, w_rad_s: float = 0.0) -> None:
        """Start again from the measured velocity (after a stop or a hand-over)."""
        self.shaper.reset(v_m_s, w_rad_s)
        self.integral.reset()
        self.active = False
        self._history.clear()

    def step(self, v_command: float, w_command: float, v_m_s: float, w_rad_s: float,
             dt_s: float, saturated: bool) -> ShapedCommand:
        """Give the reference for this control period."""
        if not self.active:
            self.reset(v_m_s, w_rad_s)
            self.active = True
        shaped = self.shaper.step(v_command, w_command, dt_s)
        v_ref, w_ref = self._lagged(shaped.v_m_s, shaped.w_rad_s, dt_s)
        correction = self.integral.update(v_ref - v_m_s, w_ref - w_rad_s, dt_s, saturated)
        return shaped._replace(v_m_s=v_ref, w_rad_s=w_ref,
                               v_dot_m_s2=shaped.v_dot_m_s2 + correction[0],
                               w_dot_rad_s2=shaped.w_dot_rad_s2 + correction[1])

    def _lagged(self, v_m_s: float, w_rad_s: float, dt_s: float) -> Tuple[float, float]:
        """Give the profile's (v, w) ``measurement_lag_s`` ago (interpolated; at rest before)."""
        lag = self.measurement_lag_s
        if lag == 0.0:
            return v_m_s, w_rad_s
        history = self._history
        now = history[-1][0] + dt_s if history else 0.0
        history.append((now, v_m_s, w_rad_s))
        wanted = now - lag
        while len(history) > 2 and history[1][0] <= wanted:
            history.popleft()
        (t0, v0, w0), (t1, v1, w1) = history[0], history[min(1, len(history) - 1)]
        if wanted <= t0 or t1 <= t0:
            return v0, w0
        share = min((wanted - t0) / (t1 - t0), 1.0)
        return v0 + share * (v1 - v0), w0 + share * (w1 - w0)
