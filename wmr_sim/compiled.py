"""The closed loop compiled with numba: the same equations as the Python simulators, faster.

One kernel, ``_run_robot``, runs one robot's whole closed loop (Kanayama, then computed
torque (c), its adaptive form (d) or steady-state inversion (b), a command delay, the
motors, the plant's RK4 with every feature it has: unequal true wheels, the driver's current
limit, viscous and Coulomb friction, the dead band, battery sag) over a reference sampled
beforehand. ``run_one`` runs it for ``closed_loop.simulate(..., engine='numba')`` and
``run_many`` for ``simulate_batch(..., engine='numba')``, robots spread over the cores.
``wheel_angles_for_duties`` runs the plant alone, open loop, for identification. The Python
modules stay the reference: the tests hold both engines equal to 1e-9 (test_compiled.py), so
a change to a law there that is not made here fails.

What it does not run (``closed_loop.compiled_support`` says why): configuration a, encoder
odometry, period jitter, an external pose and wiring faults; ``simulate`` refuses those with
engine='numba' rather than run something else.

numba compiles the kernel on first use (a few seconds; cached next to this file after that).
"""

import itertools
import math
from typing import Optional, Sequence, Tuple

import numba
import numpy as np

from wmr_control.core.adaptive import AdaptiveComputedTorque
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import Trajectory
from wmr_control.core.validation import check_positive
from wmr_control.errors import InvalidCommandError, InvalidParameterError
from wmr_sim.plant import PlantParams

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


#: The kernel's configurations.
CONFIG_B, CONFIG_C, CONFIG_D = 0, 1, 2
CONFIGS = {'b': CONFIG_B, 'c': CONFIG_C, 'd': CONFIG_D}
# Configuration d's constants (learning_row): Gamma, the box's low and high corners, nu, the
# dead zone [N], the window [s], the time constant [s], the initial estimates; each of five
# in adaptive.PARAMETERS' order. And its window's state: periods, duration, start (v, w),
# the eight integrals of _Window.terms.
L_GAMMA, L_LOW, L_HIGH, L_NU, L_DEAD_ZONE, L_WINDOW_S, L_TIME_CONSTANT, L_ESTIMATE = (
    0, 5, 10, 15, 16, 17, 18, 19)
LEARNING_SIZE = 24
L_WINDOW = 12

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
    # (v cos theta, v sin theta, w) and distance_dot is v. ``plant``: _plant_constants(p).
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
def _plant_constants(p):
    # _accelerations' constants: reciprocals, since divisions on the stages' chain would cost
    # most of the time.
    mass, com = p[P_MASS], p[P_COM]
    return (1.0 / p[P_R_RIGHT], 1.0 / p[P_R_LEFT], p[P_HALF_TRACK], p[P_GAIN] * p[P_EMF],
            p[P_MAX_TORQUE], p[P_VISCOUS], p[P_COULOMB], 1.0 / p[P_COULOMB_SPEED], com,
            mass * com, 1.0 / mass, 1.0 / p[P_INERTIA_P])


@numba.njit(cache=True, fastmath=_FUSED)
def _advance(plant, x, y, theta, v, w, distance, cos_1, sin_1, tau0_right, tau0_left, h,
             substeps):
    # Plant.step's classical RK4 over (x, y, theta, v, w, distance), ``substeps`` of ``h``
    # with the drive held; (cos_1, sin_1) are the heading's, turned by each sub-step's
    # increment after that (no library call in this loop).
    half, sixth = 0.5 * h, h / 6.0
    for _ in range(substeps):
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
    return x, y, theta, v, w, distance


@numba.njit(cache=True, fastmath=_FUSED)
def _terminal_voltage(p, sag, duty_right, duty_left, v, w):
    # plant.terminal_voltage: the battery's for the next period, from the motors' currents
    # at this one's end (``sag``: this period's terminal voltage over the nominal).
    wheel_right = (v + p[P_HALF_TRACK] * w) / p[P_R_RIGHT]
    wheel_left = (v - p[P_HALF_TRACK] * w) / p[P_R_LEFT]
    total = abs(_voltage(duty_right, p[P_BATTERY], p[P_DEADBAND], p[P_MAX_DUTY]) * sag
                - p[P_EMF] * wheel_right) / p[P_RESISTANCE]
    total += abs(_voltage(duty_left, p[P_BATTERY], p[P_DEADBAND], p[P_MAX_DUTY]) * sag
                 - p[P_EMF] * wheel_left) / p[P_RESISTANCE]
    return max(p[P_BATTERY] - p[P_BATTERY_RESISTANCE] * total, 0.0)


@numba.njit(cache=True, fastmath=_FUSED)
def _model_torque(duty, speed, c):
    # DcMotor.torque_N_m on the controllers' model.
    torque = c[C_GAIN] * (_voltage(duty, c[C_BATTERY], c[C_DEADBAND], c[C_MAX_DUTY])
                          - c[C_EMF] * speed)
    return min(max(torque, -c[C_MAX_TORQUE]), c[C_MAX_TORQUE])


@numba.njit(cache=True, fastmath=_FUSED)
def _wheel_terms(c, v, w):
    # AdaptiveComputedTorque._wheel_terms: Y's columns 3 to 5, force row then moment row.
    r, half_track = c[C_RADIUS], c[C_HALF_TRACK]
    right, left = (v + half_track * w) / r, (v - half_track * w) / r
    s_r = math.tanh(right / c[C_COULOMB_SPEED])
    s_l = math.tanh(left / c[C_COULOMB_SPEED])
    return (-w * w, (right + left) / r, (s_r + s_l) / r,
            v * w, half_track * (right - left) / r, half_track * (s_r - s_l) / r)


@numba.njit(cache=True, fastmath=_FUSED)
def _friction_unknown(speed0, speed1, coulomb_speed):
    # AdaptiveComputedTorque._friction_unknown
    return min(abs(speed0), abs(speed1)) < 3.0 * coulomb_speed or (speed0 > 0.0) != (
        speed1 > 0.0)


@numba.njit(cache=True, fastmath=_FUSED)
def _learn(c, learning, estimate, previous, window, v, w, dt):
    # AdaptiveComputedTorque._learn (speeds at the periods' ends) and _update, in place on
    # ``estimate`` and ``window``.
    r, half_track = c[C_RADIUS], c[C_HALF_TRACK]
    v0, w0, duty_right, duty_left = previous[0], previous[1], previous[2], previous[3]
    right0, left0 = (v0 + half_track * w0) / r, (v0 - half_track * w0) / r
    right1, left1 = (v + half_track * w) / r, (v - half_track * w) / r
    speed = c[C_COULOMB_SPEED]
    if previous[4] != 0.0 or _friction_unknown(right0, right1, speed) or _friction_unknown(
            left0, left1, speed):
        window[:] = 0.0
        return
    # _period_means: Y's terms at both ends, the model motor's torques at the mean speeds.
    v_mean, w_mean = (v0 + v) / 2.0, (w0 + w) / 2.0
    right, left = (v_mean + half_track * w_mean) / r, (v_mean - half_track * w_mean) / r
    tau_right = _model_torque(duty_right, right, c)
    tau_left = _model_torque(duty_left, left, c)
    before = _wheel_terms(c, v0, w0)
    after = _wheel_terms(c, v, w)
    if window[0] == 0.0:
        window[2], window[3] = v0, w0
    window[0] += 1.0
    window[1] += dt
    for i in range(3):
        window[4 + i] = window[4 + i] + dt * ((before[i] + after[i]) / 2.0)
        window[7 + i] = window[7 + i] + dt * ((before[3 + i] + after[3 + i])
                                              / (2.0 * half_track))
    window[10] = window[10] + dt * ((tau_right + tau_left) / r)
    window[11] = window[11] + dt * ((tau_right - tau_left) / r)
    if window[1] + 1e-12 < learning[L_WINDOW_S]:
        return
    duration = window[1]
    row0 = np.empty(5)
    row1 = np.empty(5)
    row0[0], row0[1] = (v - window[2]) / duration, 0.0
    row1[0], row1[1] = 0.0, ((w - window[3]) / half_track) / duration
    for i in range(3):
        row0[2 + i] = window[4 + i] / duration
        row1[2 + i] = window[7 + i] / duration
    error0, error1 = 0.0, 0.0
    for i in range(5):
        error0 += row0[i] * estimate[i]
        error1 += row1[i] * estimate[i]
    error0 -= window[10] / duration
    error1 -= window[11] / duration
    window[:] = 0.0
    size = math.hypot(error0, error1)
    dead_zone = learning[L_DEAD_ZONE]
    if size <= dead_zone:
        return
    shrink = 1.0 - dead_zone / size
    error0, error1 = shrink * error0, shrink * error1
    s00, s11, s01 = 0.0, 0.0, 0.0
    for i in range(5):
        g = learning[L_GAMMA + i]
        s00 += g * row0[i] * row0[i]
        s11 += g * row1[i] * row1[i]
        s01 += g * row0[i] * row1[i]
    s00 += learning[L_NU]
    s11 += learning[L_NU]
    det = s00 * s11 - s01 * s01
    z0 = (s11 * error0 - s01 * error1) / det
    z1 = (s00 * error1 - s01 * error0) / det
    mu = min(1.0, duration / learning[L_TIME_CONSTANT])
    for i in range(5):
        moved = estimate[i] - mu * learning[L_GAMMA + i] * (row0[i] * z0 + row1[i] * z1)
        estimate[i] = min(max(moved, learning[L_LOW + i]), learning[L_HIGH + i])


@numba.njit(cache=True, fastmath=_FUSED)
def _run_robot(p, c, reference, config, gains, start, dt, substeps, delay, learning, full,
               out, estimates):
    """Run one robot's loop into ``out``, shape (steps, FULL_LOG or BATCH_LOG).

    ``config``: CONFIG_B, CONFIG_C or CONFIG_D; ``delay``: the periods a duty waits before
    the motors get it; ``learning``: configuration d's constants (learning_row), its
    estimates after each period written to ``estimates``, shape (steps, 5).
    Return -1, or the step whose command was not finite (the caller raises).
    """
    k_x, k_y, k_theta, k_p_v, k_p_w = gains[0], gains[1], gains[2], gains[3], gains[4]
    # Configuration d (adaptive.py's AdaptiveComputedTorque): the estimates, the previous
    # period's (v, w, duties, saturated), the window's integrals (_Window).
    estimate = learning[L_ESTIMATE:L_ESTIMATE + 5].copy()
    previous = np.zeros(5)
    has_previous = False
    window = np.zeros(L_WINDOW)
    pending = np.zeros((max(delay, 1), 2))      # the duties on their way to the motors
    next_pending = 0
    x, y, theta, v, w, distance = start[0], start[1], start[2], 0.0, 0.0, 0.0
    battery = p[P_BATTERY]
    offset = c[C_OFFSET]
    r_m, l_m = c[C_RADIUS], c[C_HALF_TRACK]
    h = dt / substeps
    slope = p[P_GAIN] * p[P_EMF]
    plant = _plant_constants(p)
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
        if config == CONFIG_B:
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
            accel_v = v_c_dot + k_p_v * (v_c - v)
            accel_w = w_c_dot + k_p_w * (w_c - w)
            if config == CONFIG_C:
                m, a = c[C_MASS], c[C_COM]
                force = m * accel_v - m * a * w * w
                moment = c[C_INERTIA_P] * accel_w + m * a * v * w
                turn = moment / l_m
                tau_right = r_m * (force + turn) / 2.0 + _friction(
                    c[C_VISCOUS], c[C_COULOMB], c[C_COULOMB_SPEED], right_speed)
                tau_left = r_m * (force - turn) / 2.0 + _friction(
                    c[C_VISCOUS], c[C_COULOMB], c[C_COULOMB_SPEED], left_speed)
            else:
                # AdaptiveComputedTorque.command: learn from the period that ended (none
                # on the first command), then the computed torque with the estimates.
                if has_previous and k > 0:
                    _learn(c, learning, estimate, previous, window, v, w, dt)
                f3, f4, f5, m3, m4, m5 = _wheel_terms(c, v, w)
                force = (estimate[0] * accel_v + estimate[2] * f3 + estimate[3] * f4
                         + estimate[4] * f5)
                moment = (estimate[1] * accel_w + estimate[2] * m3 + estimate[3] * m4
                          + estimate[4] * m5)
                turn = moment / l_m
                tau_right = r_m * (force + turn) / 2.0
                tau_left = r_m * (force - turn) / 2.0
            torque_limit = c[C_TORQUE_LIMIT]
            cut = False
            if abs(tau_right) > torque_limit:
                tau_right, cut = math.copysign(torque_limit, tau_right), True
            if abs(tau_left) > torque_limit:
                tau_left, cut = math.copysign(torque_limit, tau_left), True
            duty_right, sat_right = _duty_for_torque(tau_right, right_speed, c)
            duty_left, sat_left = _duty_for_torque(tau_left, left_speed, c)
            saturated = cut or sat_right or sat_left
            if config == CONFIG_D:
                previous[0], previous[1], previous[2], previous[3] = v, w, duty_right, \
                    duty_left
                previous[4] = 1.0 if saturated else 0.0
                has_previous = True
                estimates[k, :] = estimate
        applied_right, applied_left = duty_right, duty_left
        if delay > 0:
            applied_right, applied_left = pending[next_pending, 0], pending[next_pending, 1]
            pending[next_pending, 0], pending[next_pending, 1] = duty_right, duty_left
            next_pending = (next_pending + 1) % delay
        # The plant (plant.py's Plant.step): the duty held over the period, RK4 sub-steps.
        sag = battery / p[P_BATTERY]
        tau0_right = p[P_GAIN] * _voltage(applied_right, p[P_BATTERY], p[P_DEADBAND],
                                          p[P_MAX_DUTY]) * sag
        tau0_left = p[P_GAIN] * _voltage(applied_left, p[P_BATTERY], p[P_DEADBAND],
                                         p[P_MAX_DUTY]) * sag
        theta_before, distance_before = theta, distance
        true_x, true_y, true_v, true_w = px, py, v, w
        x, y, theta, v, w, distance = _advance(plant, x, y, theta, v, w, distance, cos_t, sin_t,
                                               tau0_right, tau0_left, h, substeps)
        along = (distance - distance_before) / dt
        turning = p[P_HALF_TRACK] * (theta - theta_before) / dt
        delivered_right = tau0_right - slope * (along + turning) / p[P_R_RIGHT]
        delivered_left = tau0_left - slope * (along - turning) / p[P_R_LEFT]
        if p[P_BATTERY_RESISTANCE] > 0.0:
            battery = _terminal_voltage(p, sag, applied_right, applied_left, v, w)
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
def _run_robots(plants, controllers, reference, config, gains, starts, dt, substeps, out,
                failed):
    learning = np.zeros(LEARNING_SIZE)      # b and c: nothing learnt, nothing delayed
    estimates = np.empty((1, 5))
    for i in numba.prange(plants.shape[0]):
        failed[i] = _run_robot(plants[i], controllers[i], reference, config, gains,
                               starts[i], dt, substeps, 0, learning, False, out[i], estimates)


def _gains(kanayama, dynamic) -> np.ndarray:
    return np.array([kanayama.k_x_1_s, kanayama.k_y_1_m2, kanayama.k_theta_1_m,
                     dynamic.k_p_v_1_s, dynamic.k_p_w_1_s])


def _refuse_non_finite(step: int, dt_s: float, robot: str = '') -> None:
    raise InvalidCommandError(
        f"the controller's command became non-finite at t = {step * dt_s:g} s{robot}: the "
        'command is refused; check the controller upstream and the measurements it gets')


def learning_row(adaptive: AdaptiveComputedTorque) -> np.ndarray:
    """Give configuration d's constants, shape (LEARNING_SIZE,), from its Python controller."""
    constants = adaptive.learning_constants()
    row = np.concatenate([constants['gamma'], constants['low'], constants['high'],
                          [constants['nu'], constants['dead_zone_N'], constants['window_s'],
                           constants['time_constant_s']], constants['estimate']])
    assert row.size == LEARNING_SIZE
    return row


def run_one(plant: np.ndarray, controller: np.ndarray, reference: np.ndarray, config: str,
            kanayama, dynamic, start_p: Sequence[float], dt_s: float, substeps: int,
            delay_steps: int = 0,
            learning: Optional[np.ndarray] = None) -> Tuple[np.ndarray, Optional[np.ndarray]]:
    """Run one robot; give its full log, shape (steps, FULL_LOG), and d's estimates.

    ``learning``: learning_row's, for configuration d (its estimates after each period,
    shape (steps, 5), are given then; else None).
    """
    if config not in CONFIGS:
        raise InvalidParameterError(f'the compiled loop runs configurations {tuple(CONFIGS)}, '
                                    f'got {config!r}')
    if (config == 'd') != (learning is not None):
        raise InvalidParameterError('configuration d needs its learning_row, b and c none')
    steps = reference.shape[0]
    out = np.empty((steps, FULL_LOG))
    estimates = np.empty((steps if config == 'd' else 1, 5))
    failed = _run_robot(plant, controller, reference, CONFIGS[config],
                        _gains(kanayama, dynamic), np.asarray(start_p, dtype=float), dt_s,
                        substeps, int(delay_steps),
                        np.zeros(LEARNING_SIZE) if learning is None else learning, True, out,
                        estimates)
    if failed >= 0:
        _refuse_non_finite(failed, dt_s)
    return out, estimates if config == 'd' else None


def run_many(plants: np.ndarray, controllers: np.ndarray, reference: np.ndarray, config: str,
             kanayama, dynamic, starts_p: np.ndarray, dt_s: float,
             substeps: int) -> np.ndarray:
    """Run N robots on all cores; give their batch logs, shape (N, steps, BATCH_LOG)."""
    n = plants.shape[0]
    out = np.empty((n, reference.shape[0], BATCH_LOG))
    failed = np.full(n, -1, dtype=np.int64)
    if config not in ('b', 'c'):
        raise InvalidParameterError(f'the compiled batch runs configurations b and c, got '
                                    f'{config!r}')
    _run_robots(plants, controllers, reference, CONFIGS[config], _gains(kanayama, dynamic),
                starts_p, dt_s, substeps, out, failed)
    bad = np.flatnonzero(failed >= 0)
    if bad.size:
        _refuse_non_finite(int(failed[bad[0]]), dt_s, f' (robot {int(bad[0])})')
    return out


@numba.njit(cache=True, fastmath=_FUSED)
def _wheel_angles(p, t, duty_right, duty_left, max_substep, out):
    # plant.counts_for_duties' plant, open loop: at rest at t[0], each duty held over its
    # interval; ``out[k]`` = the true (right, left) wheel angles at t[k].
    x, y, theta, v, w, distance = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    battery = p[P_BATTERY]
    plant = _plant_constants(p)
    out[0, 0], out[0, 1] = 0.0, 0.0
    for k in range(duty_right.shape[0]):
        dt = t[k + 1] - t[k]
        substeps = max(1, int(math.ceil(dt / max_substep - 1e-9)))
        sag = battery / p[P_BATTERY]
        tau0_right = p[P_GAIN] * _voltage(duty_right[k], p[P_BATTERY], p[P_DEADBAND],
                                          p[P_MAX_DUTY]) * sag
        tau0_left = p[P_GAIN] * _voltage(duty_left[k], p[P_BATTERY], p[P_DEADBAND],
                                         p[P_MAX_DUTY]) * sag
        x, y, theta, v, w, distance = _advance(plant, x, y, theta, v, w, distance,
                                               math.cos(theta), math.sin(theta), tau0_right,
                                               tau0_left, dt / substeps, substeps)
        if p[P_BATTERY_RESISTANCE] > 0.0:
            battery = _terminal_voltage(p, sag, duty_right[k], duty_left[k], v, w)
        out[k + 1, 0] = (distance + p[P_HALF_TRACK] * theta) / p[P_R_RIGHT]
        out[k + 1, 1] = (distance - p[P_HALF_TRACK] * theta) / p[P_R_LEFT]


def wheel_angles_for_duties(params: PlantParams, t_s: Sequence[float],
                            duty_right: Sequence[float], duty_left: Sequence[float],
                            max_substep_s: float = 1e-3) -> np.ndarray:
    """Give the true (right, left) wheel angles [rad], shape (N+1, 2), of a driven robot.

    As plant.counts_for_duties (at rest at t_s[0], the duty held over each of the N
    intervals of ``t_s``), compiled: the same angles to 1e-9 rad.
    """
    check_positive('wheel_angles_for_duties', 'max_substep_s', max_substep_s)
    if params.actuation != 'duty':
        raise InvalidParameterError('wheel_angles_for_duties drives the motors by duty: give '
                                    f"PlantParams(actuation='duty'), not {params.actuation!r}")
    t = np.asarray(t_s, dtype=float)
    right = np.asarray(duty_right, dtype=float)
    left = np.asarray(duty_left, dtype=float)
    if not (t.ndim == right.ndim == left.ndim == 1 and right.size == left.size == t.size - 1):
        raise InvalidParameterError(
            f'wheel_angles_for_duties needs N+1 times and N duties per wheel, got {t.shape}, '
            f'{right.shape} and {left.shape}')
    if not (np.all(np.isfinite(right)) and np.all(np.isfinite(left))):
        raise InvalidCommandError('wheel_angles_for_duties: every duty must be finite')
    if not np.all(np.diff(t) > 0.0):
        raise InvalidParameterError('wheel_angles_for_duties: the times must increase')
    out = np.empty((t.size, 2))
    _wheel_angles(plant_row(params.robot, params.motor, params.truth.of(params.robot)), t,
                  right, left, max_substep_s, out)
    return out


def counts_for_duties(params: PlantParams, t_s: Sequence[float], duty_right: Sequence[float],
                      duty_left: Sequence[float], counts_per_rev: int,
                      max_substep_s: float = 1e-3) -> Tuple[np.ndarray, np.ndarray]:
    """Give plant.counts_for_duties' encoder counts (right, left), compiled."""
    check_positive('counts_for_duties', 'counts_per_rev', counts_per_rev)
    angles = wheel_angles_for_duties(params, t_s, duty_right, duty_left, max_substep_s)
    counts = np.floor(angles * (counts_per_rev / (2.0 * math.pi))).astype(np.int64)
    return counts[:, 0], counts[:, 1]
