"""The simulated robot: rigid body (eq. 38) driven by two DC motors, with encoders.

State vector ``x``, shape (6,): ``[x_m, y_m, theta_rad, v_m_s, w_rad_s, distance_m]`` where
(x, y, theta) is the pose of the axle midpoint P (theta not wrapped), (v, w) the body
velocities and ``distance_m`` the signed path length of P. The wheel angles follow from
it: phi_right = (distance + L theta) / r, phi_left = (distance - L theta) / r.

Input ``u``, shape (2,), right then left: PWM duty in [-1, 1] (``actuation='duty'``, the
motors of ``MotorParams`` between duty and torque) or wheel torque in N m
(``actuation='torque'``, an ideal torque source, for checking control laws on the exact
model). The input is held over each step (zero-order hold) and the step is integrated by
classical RK4 in sub-steps of at most ``max_substep_s``.

``derivative(t, x, u, params)`` is the model in python-control's f(t, x, u, params) form;
``Plant`` steps the same function.

The plant moves on its true wheels (``PlantParams.truth``: a right and left wheel radius and
an effective track that may differ from ``robot``'s), and its encoders count their true
angles; whoever turns counts into a pose (the odometry) knows only the nominal ``robot``, as
on a real robot. Where both wheels are equal the expressions are those of eq. 38 with one r.
"""

from dataclasses import dataclass, field
import math
from typing import Callable, Dict, Optional, Sequence, Tuple

import numpy as np

from wmr_control.core.motor import DcMotor, MotorParams
from wmr_control.core.robot import offset_pose, Pose, RobotParams, wrap_angle
from wmr_control.core.validation import check_non_negative, check_positive
from wmr_control.errors import InvalidCommandError, InvalidParameterError

ACTUATIONS = ('duty', 'torque')
#: The wiring faults a simulated robot can be given (WiringFault.kind).
WIRING_FAULTS = ('motor_reversed', 'encoder_reversed', 'encoder_dead', 'motors_swapped',
                 'encoders_swapped', 'counts_doubled')
#: Those that concern one wheel (the swaps take both).
ONE_WHEEL_FAULTS = ('motor_reversed', 'encoder_reversed', 'encoder_dead', 'counts_doubled')


@dataclass(frozen=True)
class EncoderParams:
    """Quadrature encoders on the wheels.

    Default: the 64 CPR motor encoder (both edges of both channels) of the Pololu 37D behind
    its 50:1 gearbox, 3200 counts per wheel turn. ``angle_noise_std_rad`` adds Gaussian noise
    to the wheel angle before quantisation.
    """

    counts_per_rev: int = 3200
    angle_noise_std_rad: float = 0.0

    def __post_init__(self):
        if isinstance(self.counts_per_rev, bool) or not isinstance(self.counts_per_rev, int) \
                or self.counts_per_rev <= 0:
            raise InvalidParameterError(
                f'EncoderParams.counts_per_rev must be a positive integer, '
                f'got {self.counts_per_rev!r}')
        check_non_negative('EncoderParams', 'angle_noise_std_rad', self.angle_noise_std_rad)


@dataclass(frozen=True)
class TrueGeometry:
    """The simulated robot's true wheels and track, where they differ from its RobotParams.

    Tyres differ by a fraction of a percent and the effective track (where they touch the
    floor) is not the measured one; an odometry that counts with the nominal values drifts
    (UMBmark's systematic errors). 0 for a field: the nominal value.
    """

    right_wheel_radius_m: float = 0.0
    left_wheel_radius_m: float = 0.0
    half_track_m: float = 0.0

    def __post_init__(self):
        for name in ('right_wheel_radius_m', 'left_wheel_radius_m', 'half_track_m'):
            check_non_negative('TrueGeometry', name, getattr(self, name))

    def of(self, robot: RobotParams) -> Tuple[float, float, float]:
        """Give (right radius [m], left radius [m], half track [m]) of ``robot``'s wheels."""
        return (self.right_wheel_radius_m or robot.right_wheel_radius_m,
                self.left_wheel_radius_m or robot.left_wheel_radius_m,
                self.half_track_m or robot.half_track_m)


@dataclass(frozen=True)
class PlantParams:
    """Everything the plant model needs: the nominal robot, its motors and its true wheels."""

    robot: RobotParams = field(default_factory=RobotParams)
    motor: MotorParams = field(default_factory=MotorParams)
    actuation: str = 'duty'
    truth: TrueGeometry = field(default_factory=TrueGeometry)

    def __post_init__(self):
        if self.actuation not in ACTUATIONS:
            raise InvalidParameterError(
                f'PlantParams.actuation must be one of {ACTUATIONS}, got {self.actuation!r}')


@dataclass(frozen=True)
class WiringFault:
    """A robot as users really wire it: one fault, from ``from_s`` of the plant's time on.

    ``motor_reversed``: that motor's leads swapped (it turns against its duty);
    ``encoder_reversed``: its encoder's A and B swapped (it counts backwards);
    ``encoder_dead``: its counts stop (unplugged, broken); ``counts_doubled``: it gives
    twice the counts per turn configured (x4 decoding where x2 was set); ``motors_swapped``
    and ``encoders_swapped``: left and right exchanged (``wheel`` is ignored).
    """

    kind: str
    wheel: str = 'left'
    from_s: float = 0.0

    def __post_init__(self):
        if self.kind not in WIRING_FAULTS:
            raise InvalidParameterError(f'WiringFault.kind must be one of {WIRING_FAULTS}, '
                                        f'got {self.kind!r}')
        if self.wheel not in ('right', 'left'):
            raise InvalidParameterError("WiringFault.wheel must be 'right' or 'left', got "
                                        f'{self.wheel!r}')
        check_non_negative('WiringFault', 'from_s', self.from_s)


class PlantModel:
    """PlantParams flattened into floats: the model's drive and rates, for the integrators."""

    def __init__(self, params: PlantParams):
        robot, motor = params.robot, params.motor
        self.motor = DcMotor(motor)
        self.by_duty = params.actuation == 'duty'
        # The true wheels: the plant moves on these (its encoders count their angles).
        self.r_right, self.r_left, self.half_track = params.truth.of(robot)
        self.equal_wheels = self.r_right == self.r_left
        self.m = robot.mass_kg
        self.a = robot.com_offset_m
        self.inertia_p = robot.inertia_about_p_kg_m2
        self.viscous = robot.viscous_friction_N_m_s
        self.coulomb = robot.coulomb_friction_N_m
        self.coulomb_speed = robot.coulomb_speed_rad_s
        self.gain = motor.torque_per_volt_N_m_per_V
        self.emf = motor.wheel_back_emf_V_s_per_rad
        # The driver's current limit holds the motor torque within +-max_torque.
        self.max_torque = motor.max_torque_N_m if self.by_duty else math.inf
        self.limited = math.isfinite(self.max_torque)
        self.battery_V = motor.battery_voltage_V
        self.battery_resistance = motor.battery_resistance_ohm if self.by_duty else 0.0
        self.resistance = motor.armature_resistance_ohm

    def drive(self, u_right: float, u_left: float, coast_right: bool = False,
              coast_left: bool = False,
              battery_V: Optional[float] = None) -> Tuple[float, float, float, float]:
        """Constant part of the wheel torques over a step, and the back-EMF slopes.

        Returns (tau0_right, tau0_left, slope_right, slope_left): wheel torque = tau0 -
        slope * phi_dot. A coasting motor (its bridge open) carries no current: 0 and 0.
        """
        if self.by_duty:
            motor = self.motor
            slope = self.gain * self.emf
            # A sagging battery gives the same duty less voltage (battery_V held over a step).
            sag = 1.0 if battery_V is None else battery_V / self.battery_V
            return (0.0 if coast_right else self.gain * motor.voltage_V(u_right) * sag,
                    0.0 if coast_left else self.gain * motor.voltage_V(u_left) * sag,
                    0.0 if coast_right else slope, 0.0 if coast_left else slope)
        return u_right, u_left, 0.0, 0.0

    def wheel_speeds(self, v: float, w: float) -> Tuple[float, float]:
        """(right, left) true wheel speeds [rad/s] at body velocities (v, w)."""
        return ((v + self.half_track * w) / self.r_right,
                (v - self.half_track * w) / self.r_left)

    def rates(self, x, tau0_right, tau0_left, slope_right, slope_left):
        """dx/dt for held drive torques; x = (x, y, theta, v, w, distance)."""
        theta, v, w = x[2], x[3], x[4]
        r_right, r_left = self.r_right, self.r_left
        right_speed = (v + self.half_track * w) / r_right
        left_speed = (v - self.half_track * w) / r_left
        if self.limited:
            limit = self.max_torque
            tau_right = min(max(tau0_right - slope_right * right_speed, -limit), limit) \
                - self.viscous * right_speed
            tau_left = min(max(tau0_left - slope_left * left_speed, -limit), limit) \
                - self.viscous * left_speed
        else:
            tau_right = tau0_right - (slope_right + self.viscous) * right_speed
            tau_left = tau0_left - (slope_left + self.viscous) * left_speed
        if self.coulomb:
            tau_right -= self.coulomb * math.tanh(right_speed / self.coulomb_speed)
            tau_left -= self.coulomb * math.tanh(left_speed / self.coulomb_speed)
        m, a = self.m, self.a
        if self.equal_wheels:
            v_dot = a * w * w + (tau_right + tau_left) / (m * r_right)
            w_dot = (self.half_track * (tau_right - tau_left) / r_right
                     - m * a * v * w) / self.inertia_p
        else:
            # Each wheel pushes with its torque over its own radius.
            force_right, force_left = tau_right / r_right, tau_left / r_left
            v_dot = a * w * w + (force_right + force_left) / m
            w_dot = (self.half_track * (force_right - force_left) - m * a * v * w) \
                / self.inertia_p
        return (v * math.cos(theta), v * math.sin(theta), w, v_dot, w_dot, v)


def derivative(t: float, x: Sequence[float], u: Sequence[float],
               params: PlantParams) -> np.ndarray:
    """Give dx/dt, shape (6,): the model as f(t, x, u, params), for tests and other solvers."""
    return np.array(rate_function(params)(t, x, u))


RateFunction = Callable[[float, Sequence[float], Sequence[float]], Tuple[float, ...]]


def mean_drive_torques(model: 'PlantModel', drive: Tuple[float, float, float, float],
                       x_before: Sequence[float], x_after: Sequence[float],
                       dt_s: float) -> Tuple[float, float]:
    """Give the (right, left) drive torques [N m] averaged over a step, as a sensor reports.

    Exact: the back-EMF term is linear in the wheel speed, whose mean over the step is the
    wheel's angle change over ``dt_s`` (from the distance and heading states).
    """
    tau0_right, tau0_left, slope_right, slope_left = drive
    along = (x_after[5] - x_before[5]) / dt_s
    turn = model.half_track * (x_after[2] - x_before[2]) / dt_s
    return (tau0_right - slope_right * (along + turn) / model.r_right,
            tau0_left - slope_left * (along - turn) / model.r_left)


def terminal_voltage(model: 'PlantModel', battery_V: float, duties: Tuple[float, float],
                     wheel_speeds_rad_s: Tuple[float, float],
                     coasting: Tuple[bool, bool] = (False, False)) -> float:
    """Give the battery's terminal voltage [V] for the next step, right then left inputs.

    From the motors' currents at this step's end, the duties applied at ``battery_V``
    (I = (V u - K phi') / R per motor; none while coasting).
    """
    total = 0.0
    for u, speed, coast in zip(duties, wheel_speeds_rad_s, coasting):
        if not coast:
            applied = model.motor.voltage_V(u) * battery_V / model.battery_V
            total += abs(applied - model.emf * speed) / model.resistance
    return max(model.battery_V - model.battery_resistance * total, 0.0)


def rate_function(params: PlantParams) -> RateFunction:
    """Give f(t, x, u) -> dx/dt with the parameters bound once (for external integrators)."""
    model = PlantModel(params)

    def rates(t: float, x: Sequence[float], u: Sequence[float]) -> Tuple[float, ...]:
        return model.rates(x, *model.drive(u[0], u[1]))
    return rates


class Plant:
    """One simulated robot, stepped by ``step(dt_s, u_right, u_left)``."""

    def __init__(self, params: PlantParams = PlantParams(), start_pose_p: Pose = (0.0, 0.0, 0.0),
                 encoder: EncoderParams = EncoderParams(), max_substep_s: float = 1e-3,
                 seed: Optional[int] = None, faults: Sequence[WiringFault] = ()):
        check_positive('Plant', 'max_substep_s', max_substep_s)
        self.params = params
        self.faults = tuple(faults)
        self._pivots: Dict[int, Tuple[int, int]] = {}   # the counts where a fault began
        self.encoder = encoder
        self.max_substep_s = max_substep_s
        self._model = PlantModel(params)
        self._rng = np.random.default_rng(seed)
        self.t_s = 0.0
        self._start_theta = float(start_pose_p[2])
        self.x = (float(start_pose_p[0]), float(start_pose_p[1]), float(start_pose_p[2]),
                  0.0, 0.0, 0.0)
        self.last_drive_torques_N_m = (0.0, 0.0)
        self.battery_V = params.motor.battery_voltage_V   # at the battery's terminals

    def step(self, dt_s: float, u_right: float, u_left: float, coast_right: bool = False,
             coast_left: bool = False) -> None:
        """Advance ``dt_s`` seconds with the input held; a non-finite input raises.

        ``coast_right``/``coast_left``: that motor's driver leaves its bridge open (coasting
        at zero duty): no current, so no motor torque; friction still acts.
        """
        if not (math.isfinite(u_right) and math.isfinite(u_left)):
            raise InvalidCommandError(
                f'plant input must be finite, got right={u_right!r}, left={u_left!r}')
        if not dt_s > 0.0:
            raise InvalidParameterError(f'Plant.step: dt_s must be > 0, got {dt_s!r}')
        if self.faults:
            u_right, u_left, coast_right, coast_left = self._miswired(
                u_right, u_left, coast_right, coast_left)
        model = self._model
        sagging = model.battery_resistance > 0.0
        tau0_right, tau0_left, slope_right, slope_left = model.drive(
            u_right, u_left, coast_right, coast_left, self.battery_V if sagging else None)
        substeps = max(1, int(math.ceil(dt_s / self.max_substep_s - 1e-9)))
        h = dt_s / substeps
        rates = model.rates
        x = self.x
        half = 0.5 * h
        sixth = h / 6.0
        for _ in range(substeps):
            # Classical RK4, unrolled over the six states: this is the simulator's hot loop.
            x0, x1, x2, x3, x4, x5 = x
            a = rates(x, tau0_right, tau0_left, slope_right, slope_left)
            b = rates((x0 + half * a[0], x1 + half * a[1], x2 + half * a[2],
                       x3 + half * a[3], x4 + half * a[4], x5 + half * a[5]),
                      tau0_right, tau0_left, slope_right, slope_left)
            c = rates((x0 + half * b[0], x1 + half * b[1], x2 + half * b[2],
                       x3 + half * b[3], x4 + half * b[4], x5 + half * b[5]),
                      tau0_right, tau0_left, slope_right, slope_left)
            d = rates((x0 + h * c[0], x1 + h * c[1], x2 + h * c[2],
                       x3 + h * c[3], x4 + h * c[4], x5 + h * c[5]),
                      tau0_right, tau0_left, slope_right, slope_left)
            x = (x0 + sixth * (a[0] + 2.0 * (b[0] + c[0]) + d[0]),
                 x1 + sixth * (a[1] + 2.0 * (b[1] + c[1]) + d[1]),
                 x2 + sixth * (a[2] + 2.0 * (b[2] + c[2]) + d[2]),
                 x3 + sixth * (a[3] + 2.0 * (b[3] + c[3]) + d[3]),
                 x4 + sixth * (a[4] + 2.0 * (b[4] + c[4]) + d[4]),
                 x5 + sixth * (a[5] + 2.0 * (b[5] + c[5]) + d[5]))
        self.last_drive_torques_N_m = mean_drive_torques(
            model, (tau0_right, tau0_left, slope_right, slope_left), self.x, x, dt_s)
        self.x = x
        self.t_s += dt_s
        if sagging:
            self.battery_V = terminal_voltage(model, self.battery_V, (u_right, u_left),
                                              self.wheel_speeds_rad_s, (coast_right, coast_left))

    def _miswired(self, u_right, u_left, coast_right, coast_left):
        """Give the inputs as the motors of a miswired robot receive them."""
        for fault in self.faults:
            if self.t_s < fault.from_s:
                continue
            if fault.kind == 'motors_swapped':
                u_right, u_left = u_left, u_right
                coast_right, coast_left = coast_left, coast_right
            elif fault.kind == 'motor_reversed':
                if fault.wheel == 'right':
                    u_right = -u_right
                else:
                    u_left = -u_left
        return u_right, u_left, coast_right, coast_left

    @property
    def pose_p(self) -> Pose:
        """Pose of the axle midpoint P, heading wrapped to (-pi, pi]."""
        return (self.x[0], self.x[1], wrap_angle(self.x[2]))

    def pose_of(self, offset_m: float) -> Pose:
        """Pose of the point ``offset_m`` ahead of P (``com_offset_m`` gives C)."""
        return offset_pose(self.pose_p, offset_m)

    @property
    def body_velocity(self) -> Tuple[float, float]:
        """(v [m/s], w [rad/s])."""
        return self.x[3], self.x[4]

    @property
    def wheel_speeds_rad_s(self) -> Tuple[float, float]:
        """(right, left) true wheel speeds."""
        return self._model.wheel_speeds(self.x[3], self.x[4])

    @property
    def wheel_angles_rad(self) -> Tuple[float, float]:
        """(right, left) true wheel angles since the start (what the encoders count)."""
        model = self._model
        distance, theta = self.x[5], self.x[2] - self._start_theta
        return ((distance + model.half_track * theta) / model.r_right,
                (distance - model.half_track * theta) / model.r_left)

    def encoder_ticks(self) -> Tuple[int, int]:
        """(right, left) encoder counts: the wheel angles, noisy if configured, quantised."""
        scale = self.encoder.counts_per_rev / (2.0 * math.pi)
        right, left = self.wheel_angles_rad
        noise = self.encoder.angle_noise_std_rad
        if noise:
            right += self._rng.normal(0.0, noise)
            left += self._rng.normal(0.0, noise)
        counts = [math.floor(right * scale), math.floor(left * scale)]
        for index, fault in enumerate(self.faults):
            if self.t_s < fault.from_s or fault.kind in ('motor_reversed', 'motors_swapped'):
                continue
            pivot = self._pivots.setdefault(index, (counts[0], counts[1]))
            if fault.kind == 'encoders_swapped':
                counts.reverse()
                continue
            side = 0 if fault.wheel == 'right' else 1
            moved = counts[side] - pivot[side]
            counts[side] = pivot[side] + {'encoder_reversed': -moved, 'encoder_dead': 0,
                                          'counts_doubled': 2 * moved}[fault.kind]
        return counts[0], counts[1]


def counts_for_duties(params: PlantParams, t_s: Sequence[float], duty_right: Sequence[float],
                      duty_left: Sequence[float], counts_per_rev: int,
                      max_substep_s: float = 1e-3) -> Tuple[np.ndarray, np.ndarray]:
    """Give the encoder counts (right, left), shape (N+1,) each, of a driven robot.

    It starts at rest at t_s[0], and the duty is held over each interval of ``t_s`` (N+1
    times, N duties).
    """
    plant = Plant(params, max_substep_s=max_substep_s)
    scale = counts_per_rev / (2.0 * math.pi)
    right, left = [0], [0]
    for k, (u_right, u_left) in enumerate(zip(duty_right, duty_left)):
        plant.step(float(t_s[k + 1] - t_s[k]), float(u_right), float(u_left))
        angle_right, angle_left = plant.wheel_angles_rad
        right.append(math.floor(angle_right * scale))
        left.append(math.floor(angle_left * scale))
    return np.array(right), np.array(left)
