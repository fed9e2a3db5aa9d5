"""Least-squares identification of the robot's dynamic parameters from sampled signals.

Rigid body (the reduced model of dynamics.py with wheel friction), linear in
p = [m, J_p = I_c + m a^2, m a, b, c]:

    (tau_r + tau_l) / R   = m v_dot - (m a) w^2 + b (phi_r + phi_l) / R + c (s_r + s_l) / R
    L (tau_r - tau_l) / R = J_p w_dot + (m a) v w + b L (phi_r - phi_l) / R
                            + c L (s_r - s_l) / R

with tau the wheels' drive torques, phi their speeds, s = tanh(phi / coulomb_speed). The
signals are smoothed alike by a Savitzky-Golay filter (a local quadratic fitted over a window,
taken at its centre: it removes quantisation noise without lag); each control interval then
gives one equation, the speed change over it against the drive torque recorded at its end
(the duty is constant within the interval) with the speeds at its middle. Confidence intervals:
95 % from the residual variance and (A^T A)^-1. A fit whose relative interval is wide, or
whose regressor is ill-conditioned, is refused as too little excitation.

Torque must be known (sim_plant's joint_states effort has it). With duty only, the scale is
not identifiable (docs/MODEL.md): every parameter can be multiplied by the motor's gain.
"""

import dataclasses
from dataclasses import dataclass
import math
from typing import Dict, Sequence

import numpy as np

from wmr_control.errors import IdentificationError

RIGID_BODY = ('mass_kg', 'inertia_about_p_kg_m2', 'mass_times_offset_kg_m',
              'viscous_friction_N_m_s', 'coulomb_friction_N_m')


@dataclass(frozen=True)
class Fit:
    """Estimates with 95 % confidence half-widths, and how good the fit is."""

    names: Sequence[str]
    values: np.ndarray
    ci95: np.ndarray
    rms_residual: float
    condition: float
    samples: int

    def as_dict(self) -> Dict[str, Dict[str, float]]:
        """{name: {value, ci95}}."""
        return {name: {'value': float(value), 'ci95': float(ci)}
                for name, value, ci in zip(self.names, self.values, self.ci95)}


def savitzky_golay(window: int):
    """(smoothing, derivative-per-sample) weights of a centred quadratic fit over ``window``."""
    if window < 5 or window % 2 == 0:
        raise IdentificationError(f'the filter window must be odd and >= 5, got {window}')
    half = window // 2
    offsets = np.arange(-half, half + 1, dtype=float)
    vandermonde = np.vander(offsets, 3, increasing=True)
    pseudo_inverse = np.linalg.pinv(vandermonde)
    return pseudo_inverse[0], pseudo_inverse[1]


def _filter(signal: np.ndarray, weights: np.ndarray) -> np.ndarray:
    # 'valid' convolution: the window never runs past the data (no edge artefacts).
    return np.convolve(signal, weights[::-1], mode='valid')


def _solve(names, rows, target, relative_ci_limit, condition_limit) -> Fit:
    a = np.asarray(rows, dtype=float)
    y = np.asarray(target, dtype=float)
    scale = np.linalg.norm(a, axis=0)
    if np.any(scale == 0.0):
        missing = [n for n, s in zip(names, scale) if s == 0.0]
        raise IdentificationError(f'too little excitation: the data say nothing about '
                                  f'{", ".join(missing)}')
    normalised = a / scale
    condition = float(np.linalg.cond(normalised))
    solution, *_ = np.linalg.lstsq(normalised, y, rcond=None)
    values = solution / scale
    residual = y - a @ values
    dof = max(1, a.shape[0] - a.shape[1])
    sigma2 = float(residual @ residual) / dof
    covariance = sigma2 * np.linalg.inv(normalised.T @ normalised) / np.outer(scale, scale)
    ci95 = 1.96 * np.sqrt(np.diag(covariance))
    fit = Fit(tuple(names), values, ci95, math.sqrt(sigma2), condition, a.shape[0])
    poor = [name for name, value, ci in zip(names, values, ci95)
            if ci > relative_ci_limit * max(abs(value), 1e-12)]
    if condition > condition_limit or poor:
        raise IdentificationError(
            'too little excitation: ' + (f'the regressor is ill-conditioned ({condition:.3g})'
                                         if condition > condition_limit else
                                         f'wide confidence intervals for {", ".join(poor)}')
            + '; drive the excitation trajectory (varying v and w, both signs)')
    return fit


def fit_rigid_body(dt_s: float, right_speed, left_speed, right_torque, left_torque,
                   wheel_radius_m: float, half_track_m: float, coulomb_speed_rad_s: float = 0.05,
                   window: int = 11, relative_ci_limit: float = 0.1,
                   condition_limit: float = 1e4, fit_friction: bool = True) -> Fit:
    """Fit m, J_p, m a (and b, c) from wheel speeds [rad/s] and drive torques [N m].

    Inputs are arrays of shape (N,) sampled every ``dt_s``; torques are those acting on the
    wheels (before friction) at the same instants as the speeds.
    """
    phi_r, phi_l = np.asarray(right_speed, float), np.asarray(left_speed, float)
    tau_r, tau_l = np.asarray(right_torque, float), np.asarray(left_torque, float)
    if not (phi_r.size == phi_l.size == tau_r.size == tau_l.size) or phi_r.size < 3 * window:
        raise IdentificationError(f'need four signals of the same length, at least {3 * window} '
                                  'samples')
    # Smooth every signal alike, then take each control interval as one equation: the speed
    # change over it against the torque recorded at its end (the duty is constant within an
    # interval, so that torque is the interval's to within the back-EMF change), with the
    # speeds at its middle.
    smooth, _ = savitzky_golay(window)
    r, half_track = wheel_radius_m, half_track_m
    phi_r, phi_l = _filter(phi_r, smooth), _filter(phi_l, smooth)
    tau_r, tau_l = _filter(tau_r, smooth), _filter(tau_l, smooth)
    v = r * (phi_r + phi_l) / 2.0
    w = r * (phi_r - phi_l) / (2.0 * half_track)
    v_dot, w_dot = np.diff(v) / dt_s, np.diff(w) / dt_s

    def middle(signal):
        return (signal[1:] + signal[:-1]) / 2.0
    v_s, w_s = middle(v), middle(w)
    phi_r_s, phi_l_s = middle(phi_r), middle(phi_l)
    s_r = np.tanh(phi_r_s / coulomb_speed_rad_s)
    s_l = np.tanh(phi_l_s / coulomb_speed_rad_s)
    force = (tau_r[1:] + tau_l[1:]) / r
    moment = half_track * (tau_r[1:] - tau_l[1:]) / r
    zeros = np.zeros_like(v_dot)
    rows_force = [v_dot, zeros, -w_s * w_s, (phi_r_s + phi_l_s) / r, (s_r + s_l) / r]
    rows_moment = [zeros, w_dot, v_s * w_s, half_track * (phi_r_s - phi_l_s) / r,
                   half_track * (s_r - s_l) / r]
    names = list(RIGID_BODY)
    if not fit_friction:
        rows_force, rows_moment, names = rows_force[:3], rows_moment[:3], names[:3]
    rows = np.vstack([np.column_stack(rows_force), np.column_stack(rows_moment)])
    return _solve(names, rows, np.concatenate([force, moment]), relative_ci_limit,
                  condition_limit)


def fit_motor(duty, wheel_speed, torque, battery_voltage_V: float,
              relative_ci_limit: float = 0.1, condition_limit: float = 1e4) -> Fit:
    """Fit the torque per volt G and the wheel back-EMF K of tau = G (V_batt u - K phi).

    ``duty`` must already be the effective duty (dead band and saturation applied).
    """
    u = np.asarray(duty, float)
    phi = np.asarray(wheel_speed, float)
    tau = np.asarray(torque, float)
    fit = _solve(('torque_per_volt', 'torque_per_volt_times_emf'),
                 np.column_stack([battery_voltage_V * u, -phi]), tau, relative_ci_limit,
                 condition_limit)
    gain, damping = fit.values
    ci_gain, ci_damping = fit.ci95
    emf = damping / gain
    ci_emf = abs(emf) * math.hypot(ci_gain / gain, ci_damping / damping)
    return Fit(('torque_per_volt_N_m_per_V', 'wheel_back_emf_V_s_per_rad'),
               np.array([gain, emf]), np.array([ci_gain, ci_emf]), fit.rms_residual,
               fit.condition, fit.samples)


def to_params(body: Fit, drive: Fit, robot_guess, motor_guess):
    """Turn the fits into the (RobotParams, MotorParams) controllers and params files use.

    Geometry comes from ``robot_guess`` (measured with a ruler); the motor's gear ratio and
    gearbox efficiency from ``motor_guess`` (only G and K are identified: k_e = K / N, k_t = k_e,
    R_a = eta K / G).
    """
    m, j_p, m_a, b, c = body.values
    robot = dataclasses.replace(robot_guess, mass_kg=float(m),
                                inertia_kg_m2=float(j_p - m_a * m_a / m),
                                com_offset_m=float(m_a / m),
                                viscous_friction_N_m_s=max(float(b), 0.0),
                                coulomb_friction_N_m=max(float(c), 0.0))
    gain, emf = drive.values
    k_motor = float(emf / motor_guess.gear_ratio)
    motor = dataclasses.replace(
        motor_guess, armature_resistance_ohm=float(motor_guess.gearbox_efficiency * emf / gain),
        torque_constant_N_m_per_A=k_motor, back_emf_constant_V_s_per_rad=k_motor)
    return robot, motor
