"""A base driven by cmd_vel, simulated with no ROS: driver -> base controller -> plant.

A *driver* is what a ROS user puts on cmd_vel: a teleop's key sequence, a velocity step,
Nav2-like pure pursuit along a path. It sends (v, w) at its own rate (``driver_rate_hz``)
and the base controller answers at the odometry rate (``control_rate_hz``) on the newest
command, as dynamic_controller does with a held command. The odometry is that of the
encoders (speeds = counts over the last period, what serial_bridge reports) or the truth.

The plant is sampled every ``max_substep_s`` (1 ms): rise time and overshoot are measured on
what the plant did, not on what was asked of it. The feedback supervisor
(core/supervisor.py) watches the encoders at each control period, as the robot's nodes do,
and holds the motors at zero from a fault on (``BaseRun.fault``).

A *base controller* is a callable ``(v_cmd, w_cmd, v_meas, w_meas, dt_s) -> (duty_right,
duty_left, saturated)``; ``ModelBase`` is this package's (shaped reference, integral,
computed torque), the one dynamic_controller wires.
"""

from dataclasses import dataclass
import math
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np

from wmr_control.core.computed_torque import ComputedTorqueController, DynamicGains
from wmr_control.core.limits import CommandLimits
from wmr_control.core.motor import MotorParams
from wmr_control.core.odometry import EncoderOdometry
from wmr_control.core.robot import Pose, RobotParams, wrap_angle
from wmr_control.core.shaping import (BASE_GAINS, BASE_K_I, CmdVelReference, CmdVelShaper,
                                      counted_speed_lag_s, ShapingParams, VelocityIntegral)
from wmr_control.core.supervisor import FeedbackSupervisor, WheelFault
from wmr_control.core.validation import check_positive
from wmr_control.errors import InvalidParameterError
from wmr_sim.plant import EncoderParams, Plant, PlantParams, WiringFault

#: A driver: (t_s, pose_p of the robot) -> (v [m/s], w [rad/s]).
Driver = Callable[[float, Pose], Tuple[float, float]]
BaseController = Callable[[float, float, float, float, float], Tuple[float, float, bool]]

#: The lag of encoder speeds counted over a 100 Hz period [s].
ENCODER_LAG_S = counted_speed_lag_s(100.0)

#: Columns of BaseRun.samples (one row per plant sample).
COLUMNS = ('t', 'v_cmd', 'w_cmd', 'v', 'w', 'right_speed', 'left_speed', 'duty_right',
           'duty_left', 'saturated', 'x', 'y', 'theta')


class ModelBase:
    """The package's base controller: shaped reference + integral + computed torque.

    ``measurement_lag_s``: how far the measured velocity lags (CmdVelReference): half the
    control period for encoder speeds (``ENCODER_LAG_S`` at 100 Hz), as dynamic_controller
    takes it with ``odom_speeds: period_mean``.
    """

    def __init__(self, robot: RobotParams, motor: MotorParams,
                 gains: DynamicGains = BASE_GAINS, k_i: Tuple[float, float] = BASE_K_I,
                 shaping: ShapingParams = ShapingParams(),
                 limits: CommandLimits = CommandLimits(), measurement_lag_s: float = 0.0):
        self.model = (robot, motor)       # what it believes (the supervisor's model too)
        shaper = CmdVelShaper(robot, motor, shaping, limits)
        self.reference = CmdVelReference(
            shaper, VelocityIntegral(k_i[0], k_i[1], shaper.standstill_accelerations()),
            measurement_lag_s)
        self.law = ComputedTorqueController(robot, motor, gains)
        self.saturated = False
        self.limited = 0

    def __call__(self, v_cmd: float, w_cmd: float, v: float, w: float,
                 dt_s: float) -> Tuple[float, float, bool]:
        """Duties (right, left) and whether they saturated, for one control period."""
        ref = self.reference.step(v_cmd, w_cmd, v, w, dt_s, self.saturated)
        self.limited += int(ref.limited)
        command = self.law.command(ref.v_m_s, ref.w_rad_s, ref.v_dot_m_s2, ref.w_dot_rad_s2,
                                   v, w)
        self.saturated = command.saturated
        return command.duty_right, command.duty_left, command.saturated


@dataclass
class BaseRun:
    """What one run did: ``samples`` (N, len(COLUMNS)) at the plant's sample period."""

    samples: np.ndarray
    control_period_s: float
    fault: Optional[WheelFault] = None     # what the supervisor found, if anything

    def column(self, name: str) -> np.ndarray:
        """One column of ``samples`` by name."""
        return self.samples[:, COLUMNS.index(name)]


def run_base(plant_params: PlantParams, controller: BaseController, driver: Driver,
             duration_s: float, control_rate_hz: float = 100.0, driver_rate_hz: float = 10.0,
             measurement: str = 'encoders', encoder: EncoderParams = EncoderParams(),
             nominal_robot: Optional[RobotParams] = None, max_substep_s: float = 1e-3,
             start_pose_p: Pose = (0.0, 0.0, 0.0), seed: int = 0,
             faults: Sequence[WiringFault] = (), supervisor: bool = True) -> BaseRun:
    """Drive the plant with ``driver`` through ``controller`` for ``duration_s`` seconds.

    The odometry uses ``nominal_robot``'s geometry (the robot's own parameters; default:
    the plant's); the supervisor the controller's ``model`` (robot, motor) where it has one,
    as the robot's nodes share one params file. The control period must be a whole number
    of plant samples.
    """
    check_positive('run_base', 'duration_s', duration_s)
    check_positive('run_base', 'control_rate_hz', control_rate_hz)
    check_positive('run_base', 'driver_rate_hz', driver_rate_hz)
    if measurement not in ('encoders', 'truth'):
        raise InvalidParameterError(
            f"run_base: measurement must be 'encoders' or 'truth', got {measurement!r}")
    ticks_per_period = round(1.0 / (control_rate_hz * max_substep_s))
    if ticks_per_period < 1 or abs(ticks_per_period * max_substep_s * control_rate_hz - 1) > 1e-9:
        raise InvalidParameterError(
            f'run_base: the control period 1/{control_rate_hz:g} s must be a whole number of '
            f'plant samples of {max_substep_s:g} s')
    period = ticks_per_period * max_substep_s
    plant = Plant(plant_params, start_pose_p, encoder, max_substep_s=max_substep_s, seed=seed,
                  faults=faults)
    odometry = EncoderOdometry(nominal_robot or plant_params.robot, encoder.counts_per_rev,
                               start_pose_p)
    odometry.reset(start_pose_p, plant.encoder_ticks())
    model = getattr(controller, 'model', (nominal_robot or plant_params.robot,
                                          plant_params.motor))
    watch = FeedbackSupervisor(model[0], model[1], encoder.counts_per_rev) \
        if supervisor else None
    per_count = 2.0 * math.pi / encoder.counts_per_rev
    driver_period = 1.0 / driver_rate_hz
    next_driver_t = 0.0
    command = (0.0, 0.0)
    duties = (0.0, 0.0, False)
    rows: List[Sequence[float]] = []
    steps = int(round(duration_s / max_substep_s))
    for k in range(steps):
        t = k * max_substep_s
        if t >= next_driver_t - 1e-12:
            command = driver(t, plant.pose_p)
            next_driver_t += driver_period
        if k % ticks_per_period == 0:
            ticks = plant.encoder_ticks() if k and (measurement == 'encoders' or watch) \
                else None
            if measurement == 'encoders':
                if k:
                    odometry.update(ticks, period)
                v_meas, w_meas = odometry.v, odometry.w
            else:
                v_meas, w_meas = plant.body_velocity
            if watch is not None and ticks is not None and watch.fault is None:
                watch.update(t, duties[:2], (ticks[0] * per_count, ticks[1] * per_count))
            duties = controller(command[0], command[1], v_meas, w_meas, period)
            if watch is not None and watch.fault is not None:
                duties = (0.0, 0.0, False)         # latched: the motors stay at zero
        plant.step(max_substep_s, duties[0], duties[1])
        v, w = plant.body_velocity
        right, left = plant.wheel_speeds_rad_s
        x, y, theta = plant.pose_p
        rows.append((t + max_substep_s, command[0], command[1], v, w, right, left,
                     duties[0], duties[1], float(duties[2]), x, y, theta))
    return BaseRun(np.array(rows), period, watch.fault if watch is not None else None)


# Drivers -----------------------------------------------------------------------------------

def step_driver(v_m_s: float, w_rad_s: float, at_s: float = 0.0) -> Driver:
    """Step the velocity: zero until ``at_s``, then (v, w)."""
    def drive(t: float, pose: Pose) -> Tuple[float, float]:
        return (v_m_s, w_rad_s) if t >= at_s else (0.0, 0.0)
    return drive


def teleop_driver(keys: Sequence[Tuple[float, float, float]]) -> Driver:
    """Drive a key sequence: (seconds held, v, w) after one another, then zero (keys released)."""
    ends = np.cumsum([key[0] for key in keys])

    def drive(t: float, pose: Pose) -> Tuple[float, float]:
        index = int(np.searchsorted(ends, t, side='right'))
        return (0.0, 0.0) if index >= len(keys) else (keys[index][1], keys[index][2])
    return drive


def pure_pursuit_driver(waypoints: Sequence[Tuple[float, float]], speed_m_s: float,
                        lookahead_m: float = 0.3, max_w_rad_s: float = 1.5) -> Driver:
    """Follow the polyline as Nav2 does: pure pursuit, constant speed, stop at the end.

    The goal point is the first point of the path ``lookahead_m`` ahead of the point of the
    path nearest the robot; w = 2 v sin(alpha) / lookahead (alpha: bearing of the goal),
    clipped to ``max_w_rad_s``, as Nav2's pure pursuit controllers do.
    """
    path = _densify(np.asarray(waypoints, dtype=float), 0.01)
    progress = {'index': 0}

    def drive(t: float, pose: Pose) -> Tuple[float, float]:
        x, y, theta = pose
        start = progress['index']
        window = path[start:start + 200]
        nearest = start + int(np.argmin(np.hypot(window[:, 0] - x, window[:, 1] - y)))
        progress['index'] = nearest
        if math.hypot(path[-1, 0] - x, path[-1, 1] - y) < 0.05:
            return 0.0, 0.0
        ahead = nearest + int(round(lookahead_m / 0.01))
        goal = path[min(ahead, len(path) - 1)]
        alpha = wrap_angle(math.atan2(goal[1] - y, goal[0] - x) - theta)
        w = 2.0 * speed_m_s * math.sin(alpha) / lookahead_m
        return speed_m_s, min(max(w, -max_w_rad_s), max_w_rad_s)
    return drive


def _densify(points: np.ndarray, spacing_m: float) -> np.ndarray:
    dense = [points[0]]
    for a, b in zip(points[:-1], points[1:]):
        count = max(1, int(math.ceil(np.hypot(*(b - a)) / spacing_m)))
        for k in range(1, count + 1):
            dense.append(a + (b - a) * k / count)
    return np.array(dense)


# Measures ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class StepResponse:
    """A step's response on one axis.

    Overshoot [fraction of the step], 10-90 % rise time [s], final value (mean of the last
    ``tail_s``) and its error [fraction of the step].
    """

    overshoot: float
    rise_time_s: float
    final: float
    final_error: float


def step_response(t: np.ndarray, value: np.ndarray, target: float, at_s: float = 0.0,
                  tail_s: float = 0.5) -> StepResponse:
    """Overshoot, rise time and final value of ``value`` for a step to ``target`` at ``at_s``."""
    after = t >= at_s
    t, value = t[after] - at_s, value[after] / target
    above_10 = np.nonzero(value >= 0.1)[0]
    above_90 = np.nonzero(value >= 0.9)[0]
    rise = (t[above_90[0]] - t[above_10[0]]) if len(above_90) else math.inf
    final = float(np.mean(value[t >= t[-1] - tail_s]))
    return StepResponse(max(float(np.max(value)) - 1.0, 0.0), float(rise), final * target,
                        final - 1.0)


def shaped_rise_time(shaper: CmdVelShaper, v_m_s: float, w_rad_s: float,
                     dt_s: float = 1e-3, duration_s: float = 3.0) -> float:
    """10-90 % rise time [s] of the shaper's own profile for a step from rest to (v, w).

    What the motor limits allow: the profile is the fastest the budget admits.
    """
    shaper.reset()
    times, values = [], []
    axis = 0 if v_m_s else 1
    target = v_m_s or w_rad_s
    for k in range(int(round(duration_s / dt_s))):
        point = shaper.step(v_m_s, w_rad_s, dt_s)
        times.append((k + 1) * dt_s)
        values.append(point[axis])
    return step_response(np.array(times), np.array(values), target).rise_time_s


def velocity_rms(run: BaseRun, half_track_m: float, from_s: float = 0.0) -> float:
    """RMS of the velocity error against the command [m/s]: v's and half-track times w's.

    Both are speeds of the wheels' contact points, so they add: sqrt(mean(e_v^2 + (L e_w)^2)).
    """
    keep = run.column('t') >= from_s
    e_v = (run.column('v_cmd') - run.column('v'))[keep]
    e_w = (run.column('w_cmd') - run.column('w'))[keep] * half_track_m
    return float(np.sqrt(np.mean(e_v ** 2 + e_w ** 2)))


def reversals_against(run: BaseRun, robot: RobotParams, noise_rad_s: float = 0.2) -> int:
    """Count the times a wheel reversed into a direction its command did not ask for.

    A reversal is the wheel's true speed passing from beyond +noise to beyond -noise (or
    back); it is against the command when the commanded wheel speed then is not of the new
    sign (zero counts as against: a stop that overshoots backwards).
    """
    count = 0
    v_cmd, w_cmd = run.column('v_cmd'), run.column('w_cmd')
    commanded = ((v_cmd + robot.half_track_m * w_cmd) / robot.wheel_radius_m,
                 (v_cmd - robot.half_track_m * w_cmd) / robot.wheel_radius_m)
    for wanted, speed in zip(commanded, (run.column('right_speed'), run.column('left_speed'))):
        sign = 0
        for k in np.nonzero(np.abs(speed) > noise_rad_s)[0]:
            now = 1 if speed[k] > 0 else -1
            if sign and now != sign and not wanted[k] * now > 0:
                count += 1
            sign = now
    return count


def commands_ending_saturated(run: BaseRun) -> int:
    """Count the driver's commands whose last control period was saturated."""
    v_cmd, w_cmd = run.column('v_cmd'), run.column('w_cmd')
    ends = np.nonzero((np.diff(v_cmd) != 0.0) | (np.diff(w_cmd) != 0.0))[0]
    ends = np.append(ends, len(v_cmd) - 1)
    return int(np.sum(run.column('saturated')[ends] > 0))
