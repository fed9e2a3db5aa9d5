"""The closed loop compiled with numba: the same equations as the Python simulators, faster.

One kernel, ``_run_robot``, runs one robot's whole closed loop (Kanayama, then computed
torque (c) or steady-state inversion (b), the motors, the plant's RK4 with every feature it
has: unequal true wheels, the driver's current limit, viscous and Coulomb friction, the dead
band, battery sag) over a reference sampled beforehand. ``run_one`` runs it for
``closed_loop.simulate(..., engine='numba')`` and ``run_many`` for ``simulate_batch(...,
engine='numba')``, robots spread over the cores. The Python modules stay the reference: the
tests hold both engines equal to 1e-9 (test_compiled.py), so a change to a law there that is
not made here fails.

What it does not run (``closed_loop.compiled_support`` says why): configurations a and d,
encoder odometry, command delay, period jitter and an external pose; ``simulate`` refuses
those with engine='numba' rather than run something else.

numba compiles the kernel on first use (a few seconds; cached next to this file after that).
"""

import itertools
import math
from typing import Optional, Sequence, Tuple

import numba
import numpy as np

from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import Trajectory
from wmr_control.errors import InvalidCommandError, InvalidParameterError

# Per-robot parameter rows, float64, their fields in these orders. The plant's (its true
# wheels; DcMotor and plant.py's PlantModel) ...
PLANT_NAMES = ('r_right', 'r_left', 'half_track', 'mass', 'com', 'inertia_p', 'viscous',
               'coulomb', 'coulomb_speed', 'gain', 'emf', 'max_torque', 'battery',
               'battery_resistance', 'resistance', 'deadband', 'max_duty')
(P_R_RIGHT, P_R_LEFT, P_HALF_TRACK, P_MASS, P_COM, P_INERTIA_P, P_VISCOUS, P_COULOMB,
 P_COULOMB_SPEED, P_GAIN, P_EMF, P_MAX_TORQUE, P_BATTERY, P_BATTERY_RESISTANCE,
 P_RESISTANCE, P_DEADBAND, P_MAX_DUTY) = range(len(PLANT_NAMES))
# ... and the controllers' model (what they believe), with the computed torque's own limit
# and the tracked point's offset ahead of P.
CONTROLLER_NAMES = ('radius', 'half_track', 'mass', 'com', 'inertia_p', 'viscous', 'coulomb',
                    'coulomb_speed', 'gain', 'emf', 'battery', 'deadband', 'max_duty',
                    'max_torque', 'torque_limit', 'offset')
(C_RADIUS, C_HALF_TRACK, C_MASS, C_COM, C_INERTIA_P, C_VISCOUS, C_COULOMB, C_COULOMB_SPEED,
 C_GAIN, C_EMF, C_BATTERY, C_DEADBAND, C_MAX_DUTY, C_MAX_TORQUE, C_TORQUE_LIMIT,
 C_OFFSET) = range(len(CONTROLLER_NAMES))


def _rows(names, values) -> np.ndarray:
    if set(values) != set(names):
        raise InvalidParameterError(f'parameter rows need exactly {names}, got {sorted(values)}')
    columns = np.broadcast_arrays(*(np.asarray(values[name], dtype=float) for name in names))
    return np.column_stack([np.atleast_1d(column) for column in columns])


def plant_rows(**values) -> np.ndarray:
    """Give plant parameter rows, shape (N, len(PLANT_NAMES)), from PLANT_NAMES' values.

    Each value an array of shape (N,) or a number (the same for every robot).
    """
    return _rows(PLANT_NAMES, values)


def controller_rows(**values) -> np.ndarray:
    """Give the controllers' rows, shape (N, len(CONTROLLER_NAMES)), as ``plant_rows``."""
    return _rows(CONTROLLER_NAMES, values)


#: Columns the kernel writes per step with a full log: closed_loop.LOG_COLUMNS less the
#: reference's six (t, x_ref ... w_ref), which the caller has.
FULL_LOG = 20
#: The batch's columns: e_x, e_y, e_theta, tau_right, tau_left, saturated,
#: tau_right_delivered, tau_left_delivered.
BATCH_LOG = 8

_TWO_PI = 2.0 * math.pi
# Let LLVM fuse a * b + c into one instruction (FMA): the RK4 stages are a chain of them,
# and fusing shortens it by a fifth. Only rounding changes (test_compiled.py holds 1e-9);
# no other fast-math flag, so a NaN or an infinity is still seen and refused.
_FUSED = {'contract'}


def plant_row(robot: RobotParams, motor: MotorParams,
              true_wheels: Optional[Tuple[float, float, float]] = None) -> np.ndarray:
    """Give a plant's parameter row; ``true_wheels`` = (r_right, r_left, half track) [m]."""
    r_right, r_left, half_track = true_wheels or (robot.right_wheel_radius_m,
                                                  robot.left_wheel_radius_m, robot.half_track_m)
    return plant_rows(
        r_right=r_right, r_left=r_left, half_track=half_track, mass=robot.mass_kg,
        com=robot.com_offset_m, inertia_p=robot.inertia_about_p_kg_m2,
        viscous=robot.viscous_friction_N_m_s, coulomb=robot.coulomb_friction_N_m,
        coulomb_speed=robot.coulomb_speed_rad_s, gain=motor.torque_per_volt_N_m_per_V,
        emf=motor.wheel_back_emf_V_s_per_rad, max_torque=motor.max_torque_N_m,
        battery=motor.battery_voltage_V, battery_resistance=motor.battery_resistance_ohm,
        resistance=motor.armature_resistance_ohm, deadband=motor.deadband_duty,
        max_duty=motor.max_duty)[0]


def controller_row(robot: RobotParams, motor: MotorParams, torque_limit_N_m: Optional[float],
                   offset_m: float) -> np.ndarray:
    """Give the controllers' parameter row (their model, the torque limit, the offset)."""
    return controller_rows(
        radius=robot.wheel_radius_m, half_track=robot.half_track_m, mass=robot.mass_kg,
        com=robot.com_offset_m, inertia_p=robot.inertia_about_p_kg_m2,
        viscous=robot.viscous_friction_N_m_s, coulomb=robot.coulomb_friction_N_m,
        coulomb_speed=robot.coulomb_speed_rad_s, gain=motor.torque_per_volt_N_m_per_V,
        emf=motor.wheel_back_emf_V_s_per_rad, battery=motor.battery_voltage_V,
        deadband=motor.deadband_duty, max_duty=motor.max_duty,
        max_torque=motor.max_torque_N_m,
        torque_limit=math.inf if torque_limit_N_m is None else torque_limit_N_m,
        offset=offset_m)[0]


def reference_table(trajectory: Trajectory, steps: int, dt_s: float) -> np.ndarray:
    """Sample the reference at k dt, shape (steps, 8): ReferenceSample's fields in order."""
    # fromiter: half the time of np.array over a list of tuples (this is most of a run).
    samples = map(trajectory.sample, (k * dt_s for k in range(steps)))
    return np.fromiter(itertools.chain.from_iterable(samples), float,
                       count=8 * steps).reshape(steps, 8)


@numba.njit(cache=True, fastmath=_FUSED)
def _wrap(angle):
    # wrap_angle: math.remainder(angle, 2 pi) (ties to even, as np.rint), -pi -> pi.
    wrapped = angle - _TWO_PI * np.rint(angle / _TWO_PI)
    return math.pi if wrapped == -math.pi else wrapped


@numba.njit(cache=True, fastmath=_FUSED)
def _friction(viscous, coulomb, coulomb_speed, speed):
    # dynamics.wheel_friction_N_m
    torque = viscous * speed
    if coulomb != 0.0:
        torque += coulomb * math.tanh(speed / coulomb_speed)
    return torque


@numba.njit(cache=True, fastmath=_FUSED)
def _voltage(duty, battery, deadband, max_duty):
    # DcMotor.voltage_V
    duty = min(max(duty, -max_duty), max_duty)
    magnitude = abs(duty)
    if magnitude <= deadband:
        return 0.0
    scaled = max_duty * (magnitude - deadband) / (max_duty - deadband)
    return math.copysign(scaled * battery, duty)


@numba.njit(cache=True, fastmath=_FUSED)
def _duty_for_torque(torque, speed, c):
    # DcMotor.duty_for_torque (the current limit, then duty_for_voltage), on the controllers'
    # model; returns (duty, saturated).
    limit = c[C_MAX_TORQUE]
    limited = min(max(torque, -limit), limit)
    voltage = limited / c[C_GAIN] + c[C_EMF] * speed
    if voltage == 0.0:
        return 0.0, limited != torque
    max_duty, deadband = c[C_MAX_DUTY], c[C_DEADBAND]
    scaled = abs(voltage) / c[C_BATTERY]
    saturated = scaled > max_duty
    scaled = min(scaled, max_duty)
    magnitude = deadband + scaled * (max_duty - deadband) / max_duty
    return math.copysign(magnitude, voltage), saturated or limited != torque


@numba.njit(cache=True, fastmath=_FUSED)
def _accelerations(plant, v, w, tau0_right, tau0_left):
    # plant.py's PlantModel.rates for held drive torques, its (v_dot, w_dot); the pose rates are
    # (v cos theta, v sin theta, w) and distance_dot is v. ``plant`` is _PlantConstants'
    # tuple: reciprocals, since divisions on the stages' chain would cost most of the time.
    (inv_r_right, inv_r_left, half_track, slope, limit, viscous, coulomb, inv_coulomb_speed,
     a, ma, inv_m, inv_inertia_p) = plant
    right_speed = (v + half_track * w) * inv_r_right
    left_speed = (v - half_track * w) * inv_r_left
    tau_right = min(max(tau0_right - slope * right_speed, -limit), limit) - viscous * right_speed
    tau_left = min(max(tau0_left - slope * left_speed, -limit), limit) - viscous * left_speed
    if coulomb != 0.0:
        tau_right -= coulomb * math.tanh(right_speed * inv_coulomb_speed)
        tau_left -= coulomb * math.tanh(left_speed * inv_coulomb_speed)
    force_right, force_left = tau_right * inv_r_right, tau_left * inv_r_left
    return (a * w * w + (force_right + force_left) * inv_m,
            (half_track * (force_right - force_left) - ma * v * w) * inv_inertia_p)


# 1 / n! for the Taylor series below.
_C2, _C4, _C6, _C8 = 1.0 / 2.0, 1.0 / 24.0, 1.0 / 720.0, 1.0 / 40320.0
_S3, _S5, _S7, _S9 = 1.0 / 6.0, 1.0 / 120.0, 1.0 / 5040.0, 1.0 / 362880.0


@numba.njit(cache=True, fastmath=_FUSED)
def _turned(cos_t, sin_t, theta, delta):
    # (cos, sin) of theta + delta from those of theta. An RK4 stage turns the heading by
    # h w, a few milliradians: there a Taylor series (to 3e-17 below 0.1 rad) replaces two
    # library calls.
    if abs(delta) >= 0.1:
        return math.cos(theta + delta), math.sin(theta + delta)
    d2 = delta * delta
    cos_d = 1.0 - d2 * (_C2 - d2 * (_C4 - d2 * (_C6 - d2 * _C8)))
    sin_d = delta * (1.0 - d2 * (_S3 - d2 * (_S5 - d2 * (_S7 - d2 * _S9))))
    return cos_t * cos_d - sin_t * sin_d, sin_t * cos_d + cos_t * sin_d


@numba.njit(cache=True, fastmath=_FUSED)
def _run_robot(p, c, reference, config_b, gains, start, dt, substeps, full, out):
    """Run one robot's loop into ``out``, shape (steps, FULL_LOG or BATCH_LOG).

    Return -1, or the step whose command was not finite (the caller raises).
    """
    k_x, k_y, k_theta, k_p_v, k_p_w = gains[0], gains[1], gains[2], gains[3], gains[4]
    x, y, theta, v, w, distance = start[0], start[1], start[2], 0.0, 0.0, 0.0
    battery = p[P_BATTERY]
    offset = c[C_OFFSET]
    r_m, l_m = c[C_RADIUS], c[C_HALF_TRACK]
    h = dt / substeps
    half, sixth = 0.5 * h, h / 6.0
    slope = p[P_GAIN] * p[P_EMF]
    mass, com = p[P_MASS], p[P_COM]
    plant = (1.0 / p[P_R_RIGHT], 1.0 / p[P_R_LEFT], p[P_HALF_TRACK], slope, p[P_MAX_TORQUE],
             p[P_VISCOUS], p[P_COULOMB], 1.0 / p[P_COULOMB_SPEED], com, mass * com, 1.0 / mass,
             1.0 / p[P_INERTIA_P])
    for k in range(reference.shape[0]):
        ref_x, ref_y, ref_theta = reference[k, 1], reference[k, 2], reference[k, 3]
        v_r, w_r, v_r_dot, w_r_dot = reference[k, 4], reference[k, 5], reference[k, 6], \
            reference[k, 7]
        # The tracked point's pose (offset_pose of the wrapped pose of P) and its error.
        heading = _wrap(theta)
        cos_t, sin_t = math.cos(heading), math.sin(heading)
        px, py = x, y
        if offset != 0.0:
            px, py = x + offset * cos_t, y + offset * sin_t
        dx, dy = ref_x - px, ref_y - py
        e_x, e_y = cos_t * dx + sin_t * dy, -sin_t * dx + cos_t * dy
        e_theta = _wrap(ref_theta - heading)
        sin_e, cos_e = math.sin(e_theta), math.cos(e_theta)
        # Kanayama (kanayama.py).
        v_c = v_r * cos_e + k_x * e_x
        # The heading gain takes the reference speed's sign (kanayama.heading_gain).
        k_heading = k_theta if v_r >= 0.0 else -k_theta
        w_c = w_r + v_r * (k_y * e_y + k_heading * sin_e)
        right_speed = (v + l_m * w) / r_m
        left_speed = (v - l_m * w) / r_m
        if not (math.isfinite(v_c) and math.isfinite(w_c) and math.isfinite(v)
                and math.isfinite(w)):
            return k
        if config_b:
            # SteadyStateInversion (computed_torque.py).
            right_cmd = (v_c + l_m * w_c) / r_m
            left_cmd = (v_c - l_m * w_c) / r_m
            duty_right, sat_right = _duty_for_torque(
                _friction(c[C_VISCOUS], c[C_COULOMB], c[C_COULOMB_SPEED], right_cmd),
                right_cmd, c)
            duty_left, sat_left = _duty_for_torque(
                _friction(c[C_VISCOUS], c[C_COULOMB], c[C_COULOMB_SPEED], left_cmd),
                left_cmd, c)
            limit = c[C_MAX_TORQUE]
            tau_right = min(max(c[C_GAIN] * (
                _voltage(duty_right, c[C_BATTERY], c[C_DEADBAND], c[C_MAX_DUTY])
                - c[C_EMF] * right_speed), -limit), limit)
            tau_left = min(max(c[C_GAIN] * (
                _voltage(duty_left, c[C_BATTERY], c[C_DEADBAND], c[C_MAX_DUTY])
                - c[C_EMF] * left_speed), -limit), limit)
            saturated = sat_right or sat_left
        else:
            # command_rate (kanayama.py), then ComputedTorqueController (computed_torque.py).
            e_x_dot = w * e_y - v + v_r * cos_e
            e_y_dot = -w * e_x - offset * w + v_r * sin_e
            e_theta_dot = w_r - w
            v_c_dot = v_r_dot * cos_e - v_r * sin_e * e_theta_dot + k_x * e_x_dot
            w_c_dot = (w_r_dot + v_r_dot * (k_y * e_y + k_heading * sin_e)
                       + v_r * (k_y * e_y_dot + k_heading * cos_e * e_theta_dot))
            if not (math.isfinite(v_c_dot) and math.isfinite(w_c_dot)):
                return k
            m, a = c[C_MASS], c[C_COM]
            accel_v = v_c_dot + k_p_v * (v_c - v)
            accel_w = w_c_dot + k_p_w * (w_c - w)
            force = m * accel_v - m * a * w * w
            moment = c[C_INERTIA_P] * accel_w + m * a * v * w
            turn = moment / l_m
            tau_right = r_m * (force + turn) / 2.0 + _friction(
                c[C_VISCOUS], c[C_COULOMB], c[C_COULOMB_SPEED], right_speed)
            tau_left = r_m * (force - turn) / 2.0 + _friction(
                c[C_VISCOUS], c[C_COULOMB], c[C_COULOMB_SPEED], left_speed)
            torque_limit = c[C_TORQUE_LIMIT]
            cut = False
            if abs(tau_right) > torque_limit:
                tau_right, cut = math.copysign(torque_limit, tau_right), True
            if abs(tau_left) > torque_limit:
                tau_left, cut = math.copysign(torque_limit, tau_left), True
            duty_right, sat_right = _duty_for_torque(tau_right, right_speed, c)
            duty_left, sat_left = _duty_for_torque(tau_left, left_speed, c)
            saturated = cut or sat_right or sat_left
        # The plant (plant.py's Plant.step): the duty held over the period, RK4 sub-steps.
        sag = battery / p[P_BATTERY]
        tau0_right = p[P_GAIN] * _voltage(duty_right, p[P_BATTERY], p[P_DEADBAND],
                                          p[P_MAX_DUTY]) * sag
        tau0_left = p[P_GAIN] * _voltage(duty_left, p[P_BATTERY], p[P_DEADBAND],
                                         p[P_MAX_DUTY]) * sag
        theta_before, distance_before = theta, distance
        true_x, true_y, true_v, true_w = px, py, v, w
        # cos and sin of the heading at each sub-step's start: the controller's at the first,
        # then turned by each sub-step's increment (no library call in this loop).
        cos_1, sin_1 = cos_t, sin_t
        for _ in range(substeps):
            # Classical RK4 over (x, y, theta, v, w, distance), as Plant.step's.
            a3, a4 = _accelerations(plant, v, w, tau0_right, tau0_left)
            v_2, w_2 = v + half * a3, w + half * a4
            cos_2, sin_2 = _turned(cos_1, sin_1, theta, half * w)
            b3, b4 = _accelerations(plant, v_2, w_2, tau0_right, tau0_left)
            v_3, w_3 = v + half * b3, w + half * b4
            cos_3, sin_3 = _turned(cos_1, sin_1, theta, half * w_2)
            c3, c4 = _accelerations(plant, v_3, w_3, tau0_right, tau0_left)
            v_4, w_4 = v + h * c3, w + h * c4
            cos_4, sin_4 = _turned(cos_1, sin_1, theta, h * w_3)
            d3, d4 = _accelerations(plant, v_4, w_4, tau0_right, tau0_left)
            x += sixth * (v * cos_1 + 2.0 * (v_2 * cos_2 + v_3 * cos_3) + v_4 * cos_4)
            y += sixth * (v * sin_1 + 2.0 * (v_2 * sin_2 + v_3 * sin_3) + v_4 * sin_4)
            turn = sixth * (w + 2.0 * (w_2 + w_3) + w_4)
            cos_1, sin_1 = _turned(cos_1, sin_1, theta, turn)
            theta += turn
            distance += sixth * (v + 2.0 * (v_2 + v_3) + v_4)
            v += sixth * (a3 + 2.0 * (b3 + c3) + d3)
            w += sixth * (a4 + 2.0 * (b4 + c4) + d4)
        along = (distance - distance_before) / dt
        turning = p[P_HALF_TRACK] * (theta - theta_before) / dt
        delivered_right = tau0_right - slope * (along + turning) / p[P_R_RIGHT]
        delivered_left = tau0_left - slope * (along - turning) / p[P_R_LEFT]
        if p[P_BATTERY_RESISTANCE] > 0.0:
            # The terminal voltage for the next period, from the currents at this one's end.
            wheel_right = (v + p[P_HALF_TRACK] * w) / p[P_R_RIGHT]
            wheel_left = (v - p[P_HALF_TRACK] * w) / p[P_R_LEFT]
            total = abs(_voltage(duty_right, p[P_BATTERY], p[P_DEADBAND], p[P_MAX_DUTY]) * sag
                        - p[P_EMF] * wheel_right) / p[P_RESISTANCE]
            total += abs(_voltage(duty_left, p[P_BATTERY], p[P_DEADBAND], p[P_MAX_DUTY]) * sag
                         - p[P_EMF] * wheel_left) / p[P_RESISTANCE]
            battery = max(p[P_BATTERY] - p[P_BATTERY_RESISTANCE] * total, 0.0)
        if full:
            row = out[k]
            row[0], row[1], row[2], row[3], row[4] = true_x, true_y, heading, true_v, true_w
            row[5], row[6], row[7], row[8], row[9] = v_c, w_c, e_x, e_y, e_theta
            row[10], row[11], row[12], row[13] = tau_right, tau_left, duty_right, duty_left
            row[14], row[15], row[16] = 1.0 if saturated else 0.0, delivered_right, \
                delivered_left
            row[17], row[18], row[19] = e_x, e_y, e_theta
        else:
            row = out[k]
            row[0], row[1], row[2], row[3], row[4] = e_x, e_y, e_theta, tau_right, tau_left
            row[5], row[6], row[7] = 1.0 if saturated else 0.0, delivered_right, delivered_left
    return -1


@numba.njit(cache=True, parallel=True, fastmath=_FUSED)
def _run_robots(plants, controllers, reference, config_b, gains, starts, dt, substeps, out,
                failed):
    for i in numba.prange(plants.shape[0]):
        failed[i] = _run_robot(plants[i], controllers[i], reference, config_b, gains,
                               starts[i], dt, substeps, False, out[i])


def _gains(kanayama, dynamic) -> np.ndarray:
    return np.array([kanayama.k_x_1_s, kanayama.k_y_1_m2, kanayama.k_theta_1_m,
                     dynamic.k_p_v_1_s, dynamic.k_p_w_1_s])


def _refuse_non_finite(step: int, dt_s: float, robot: str = '') -> None:
    raise InvalidCommandError(
        f"the controller's command became non-finite at t = {step * dt_s:g} s{robot}: the "
        'command is refused; check the controller upstream and the measurements it gets')


def run_one(plant: np.ndarray, controller: np.ndarray, reference: np.ndarray, config: str,
            kanayama, dynamic, start_p: Sequence[float], dt_s: float,
            substeps: int) -> np.ndarray:
    """Run one robot; give its full log, shape (steps, FULL_LOG)."""
    out = np.empty((reference.shape[0], FULL_LOG))
    failed = _run_robot(plant, controller, reference, config == 'b', _gains(kanayama, dynamic),
                        np.asarray(start_p, dtype=float), dt_s, substeps, True, out)
    if failed >= 0:
        _refuse_non_finite(failed, dt_s)
    return out


def run_many(plants: np.ndarray, controllers: np.ndarray, reference: np.ndarray, config: str,
             kanayama, dynamic, starts_p: np.ndarray, dt_s: float,
             substeps: int) -> np.ndarray:
    """Run N robots on all cores; give their batch logs, shape (N, steps, BATCH_LOG)."""
    n = plants.shape[0]
    out = np.empty((n, reference.shape[0], BATCH_LOG))
    failed = np.full(n, -1, dtype=np.int64)
    _run_robots(plants, controllers, reference, config == 'b', _gains(kanayama, dynamic),
                starts_p, dt_s, substeps, out, failed)
    bad = np.flatnonzero(failed >= 0)
    if bad.size:
        _refuse_non_finite(int(failed[bad[0]]), dt_s, f' (robot {int(bad[0])})')
    return out
