"""Reduced dynamics of the differential-drive robot (paper eq. 38, corrected in paper-notes).

    M v_dot + V v + F = B tau,   v = [v, w], tau = [tau_right, tau_left]
    M = diag(m, I_c + m a^2),  V = [[0, -m a w], [m a w, 0]],  B = (1/R) [[1, 1], [L, -L]]

so that  m v_dot - m a w^2 = (tau_r + tau_l) / R  and
(I_c + m a^2) w_dot + m a v w = L (tau_r - tau_l) / R.  Friction F enters as a torque that
opposes each wheel's rotation.
"""

import math
from typing import Tuple

import numpy as np

from wmr_control.core.robot import RobotParams


def wheel_friction_N_m(params: RobotParams, wheel_speed_rad_s: float) -> float:
    """Friction torque that opposes a wheel turning at ``wheel_speed_rad_s`` (>= 0 sense)."""
    torque = params.viscous_friction_N_m_s * wheel_speed_rad_s
    if params.coulomb_friction_N_m:
        torque += params.coulomb_friction_N_m * math.tanh(
            wheel_speed_rad_s / params.coulomb_speed_rad_s)
    return torque


def mass_matrix(params: RobotParams) -> np.ndarray:
    """M-bar, shape (2, 2): diag(m, I_c + m a^2)."""
    return np.diag([params.mass_kg, params.inertia_about_p_kg_m2])


def coriolis_matrix(params: RobotParams, w_rad_s: float) -> np.ndarray:
    """V-bar(w), shape (2, 2): [[0, -m a w], [m a w, 0]]."""
    mass_a_w = params.mass_kg * params.com_offset_m * w_rad_s
    return np.array([[0.0, -mass_a_w], [mass_a_w, 0.0]])


def input_matrix(params: RobotParams) -> np.ndarray:
    """B-bar, shape (2, 2): (1/R) [[1, 1], [L, -L]], mapping (tau_r, tau_l) to (force, moment)."""
    r = params.wheel_radius_m
    half_track = params.half_track_m
    return np.array([[1.0, 1.0], [half_track, -half_track]]) / r


def body_acceleration(params: RobotParams, v_m_s: float, w_rad_s: float,
                      tau_right_N_m: float, tau_left_N_m: float) -> Tuple[float, float]:
    """(v_dot [m/s^2], w_dot [rad/s^2]) for net wheel torques, friction already subtracted.

    Scalar form of eq. 38 solved for the accelerations; it is the plant's hot path, so it uses
    floats, not matrices (``mass_matrix`` etc. give the same in matrix form, and the tests
    check that the two agree).
    """
    m = params.mass_kg
    a = params.com_offset_m
    r = params.wheel_radius_m
    v_dot = a * w_rad_s * w_rad_s + (tau_right_N_m + tau_left_N_m) / (m * r)
    w_dot = (params.half_track_m * (tau_right_N_m - tau_left_N_m) / r
             - m * a * v_m_s * w_rad_s) / params.inertia_about_p_kg_m2
    return v_dot, w_dot


# The full (unreduced) model in the coordinates of the centre of mass, q = [x_c, y_c, theta]
# (paper section 2.2). The reduced matrices above are S^T M S, S^T M S_dot and S^T B; the
# tests check that.

def constraint_matrix(theta_rad: float, com_offset_m: float) -> np.ndarray:
    """A(q), shape (1, 3): no sideways slip of the wheels, A(q) q_dot = 0."""
    return np.array([[-math.sin(theta_rad), math.cos(theta_rad), -com_offset_m]])


def velocity_map(theta_rad: float, com_offset_m: float) -> np.ndarray:
    """S(q), shape (3, 2): q_dot = S(q) [v, w] (eq. 34); its columns span A's null space."""
    cos_t, sin_t = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[cos_t, -com_offset_m * sin_t],
                     [sin_t, com_offset_m * cos_t],
                     [0.0, 1.0]])


def velocity_map_rate(theta_rad: float, w_rad_s: float, com_offset_m: float) -> np.ndarray:
    """dS/dt, shape (3, 2), at heading rate ``w_rad_s``."""
    cos_t, sin_t = math.cos(theta_rad), math.sin(theta_rad)
    return w_rad_s * np.array([[-sin_t, -com_offset_m * cos_t],
                               [cos_t, -com_offset_m * sin_t],
                               [0.0, 0.0]])


def full_mass_matrix(params: RobotParams) -> np.ndarray:
    """M(q), shape (3, 3), in centre-of-mass coordinates: diag(m, m, I_c)."""
    return np.diag([params.mass_kg, params.mass_kg, params.inertia_kg_m2])


def full_input_matrix(params: RobotParams, theta_rad: float) -> np.ndarray:
    """B(q), shape (3, 2): wheel torques (right, left) -> generalised forces."""
    cos_t, sin_t = math.cos(theta_rad), math.sin(theta_rad)
    half_track = params.half_track_m
    return np.array([[cos_t, cos_t], [sin_t, sin_t],
                     [half_track, -half_track]]) / params.wheel_radius_m
