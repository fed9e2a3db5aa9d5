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


# ---------------------------------------------------------------------------------------
# From duty and encoder counts: what a real robot measures.

DUTY_THETA = ('mass_per_gain', 'inertia_p_per_gain', 'mass_offset_per_gain',
              'damping_per_gain', 'coulomb_per_gain')


@dataclass(frozen=True)
class DutyFit:
    """What duty and counts identify, with 95 % intervals.

    theta = [m/G, J_p/G, m a/G, K + b/G, c/G] and the driver's dead band. G is the motor's
    wheel torque per volt, K its wheel back-EMF [V s/rad], b and c the viscous
    and Coulomb friction per wheel, J_p = I_c + m a^2. One scale is missing (every term can be
    multiplied by G), and K and b come only as K + b/G: see docs/MODEL.md.
    """

    theta: np.ndarray
    theta_ci95: np.ndarray
    deadband_duty: float
    deadband_ci95: float
    rms_residual: float
    condition: float
    windows: int
    # The estimator's bias found by re-identification (theta, then the dead band), already
    # taken out of the estimates; None if not checked.
    bias: np.ndarray = None

    def physical(self, mass_kg: float) -> Dict[str, float]:
        """Give the parameters for a measured mass: G from m/G, the rest from G."""
        check = self.theta[0]
        if not (mass_kg > 0.0 and math.isfinite(mass_kg)):
            raise IdentificationError(f'the mass must be a positive number of kg, got '
                                      f'{mass_kg!r}')
        gain = mass_kg / check
        j_p, m_a = self.theta[1] * gain, self.theta[2] * gain
        return {'torque_per_volt_N_m_per_V': gain, 'mass_kg': mass_kg,
                'inertia_kg_m2': j_p - m_a * m_a / mass_kg, 'com_offset_m': m_a / mass_kg,
                'damping_V_s_per_rad': float(self.theta[3]),
                'coulomb_friction_N_m': float(self.theta[4] * gain),
                'deadband_duty': self.deadband_duty}


def _g_per_interval(ts: np.ndarray) -> np.ndarray:
    """Give the integral of g = sin^2(pi s) over each interval of a window's times ``ts``."""
    span = ts[-1] - ts[0]
    s = (ts - ts[0]) / span
    return np.diff(span * (s / 2.0 - np.sin(2.0 * math.pi * s) / (4.0 * math.pi)))


def _window_rows(t, phi_r, phi_l, smooth_speed_r, smooth_speed_l, r, half_track,
                 coulomb_speed, start, size):
    """Give one window's two equations, times g = sin^2(pi s), integrated by parts.

    Accelerations and speeds act on g'' and g' times the wheel angles (exact to one count);
    only the speed products and the Coulomb sign use the interval-mean speeds.
    """
    ts = t[start:start + size + 1]
    span = ts[-1] - ts[0]
    s = (ts - ts[0]) / span
    g1 = (math.pi / span) * np.sin(2.0 * math.pi * s)             # g'
    g2 = (2.0 * math.pi ** 2 / span ** 2) * np.cos(2.0 * math.pi * s)  # g''
    g_interval = _g_per_interval(ts)
    speed_r, speed_l = smooth_speed_r[start:start + size], smooth_speed_l[start:start + size]
    v = r * (speed_r + speed_l) / 2.0
    w = r * (speed_r - speed_l) / (2.0 * half_track)
    sign_r, sign_l = np.tanh(speed_r / coulomb_speed), np.tanh(speed_l / coulomb_speed)
    angles_sum = phi_r[start:start + size + 1] + phi_l[start:start + size + 1]
    angles_diff = phi_r[start:start + size + 1] - phi_l[start:start + size + 1]

    def integral(values):
        return float(np.trapezoid(values, ts))
    force = [r / 2.0 * integral(g2 * angles_sum), 0.0, -float(g_interval @ (w * w)),
             -integral(g1 * angles_sum) / r, float(g_interval @ (sign_r + sign_l)) / r]
    moment = [0.0, r / (2.0 * half_track) * integral(g2 * angles_diff),
              float(g_interval @ (v * w)), -half_track * integral(g1 * angles_diff) / r,
              half_track * float(g_interval @ (sign_r - sign_l)) / r]
    return force, moment


def _centred_speed(t, angle, span):
    """Give each interval's speed from the angle change over ``span`` intervals either side."""
    n = angle.size - 1
    low = np.clip(np.arange(n) - span, 0, n)
    high = np.clip(np.arange(n) + 1 + span, 0, n)
    return (angle[high] - angle[low]) / (t[high] - t[low])


def _effective(duty, deadband, max_duty=1.0):
    """Give the duty the motor sees after the driver's dead band (as DcMotor.voltage_V)."""
    duty = np.clip(duty, -max_duty, max_duty)
    magnitude = np.abs(duty)
    scaled = max_duty * (magnitude - deadband) / (max_duty - deadband)
    return np.where(magnitude <= deadband, 0.0, np.sign(duty) * scaled)


def fit_from_counts(t_s, counts_right, counts_left, duty_right, duty_left, counts_per_rev: int,
                    wheel_radius_m: float, half_track_m: float, battery_voltage_V: float,
                    window_s: float = 0.6, coulomb_speed_rad_s: float = 0.05,
                    max_deadband: float = 0.2, bootstrap: int = 200, block_s: float = 3.0,
                    seed: int = 0, condition_limit: float = 1e5,
                    speed_span: int = 2, simulate=None) -> DutyFit:
    """Fit theta and the dead band from duty and encoder counts.

    ``t_s`` (N+1,) are the sample times (the firmware's clock), ``counts_*`` (N+1,) the
    encoder counts there, ``duty_*`` (N,) the duty held over each interval. Windows of
    ``window_s`` slide by a quarter window; the dead band is found by a profile search (the
    one that leaves the smallest residual); 95 % intervals come from resampling blocks of
    ``block_s`` of windows ``bootstrap`` times (the residuals are correlated in time, so
    single windows would give intervals far too narrow).

    The bootstrap sees noise, not bias, and at a real encoder's resolution the estimator has
    a bias of a few per mille to a few per cent (quantised speeds in the Coulomb sign and the
    speed products). ``simulate(theta, deadband, t_s, duty_right, duty_left) -> (counts_right,
    counts_left)``, when given, runs the identified model on the same duties at the same
    resolution; fitting that run shows the bias, which is taken out of the estimates and added
    to the intervals (half width = bootstrap half width + |bias|).
    """
    t = np.asarray(t_s, float)
    scale = 2.0 * math.pi / counts_per_rev
    phi_r = np.asarray(counts_right, float) * scale
    phi_l = np.asarray(counts_left, float) * scale
    u_r, u_l = np.asarray(duty_right, float), np.asarray(duty_left, float)
    if not (t.size == phi_r.size == phi_l.size == u_r.size + 1 == u_l.size + 1):
        raise IdentificationError('need N+1 times and counts and N duties')
    if np.any(np.diff(t) <= 0.0):
        raise IdentificationError('the sample times must increase')
    intervals = np.diff(t)
    dt = float(np.median(intervals))
    size = max(8, int(round(window_s / dt)))
    hop = max(1, size // 4)
    # A frame lost on the way leaves an interval of two, whose duty is one's: no window may
    # hold one (the telemetry's duty is the mean over the interval since the frame before).
    gap = np.concatenate([[0], np.cumsum(intervals > 1.5 * dt)])
    starts = [start for start in range(0, t.size - 1 - size, hop)
              if gap[start + size] == gap[start]]
    if len(starts) < 20:
        raise IdentificationError(f'{t.size} samples make {len(starts)} windows of '
                                  f'{window_s:g} s; record a longer run (20 windows at least)')
    # Speeds for the speed products and the Coulomb sign: the angle change over five
    # intervals around each one (one count is a 10 % speed step at 1600 counts per turn and
    # 100 Hz; over five intervals it is 2 %).
    speed_r = _centred_speed(t, phi_r, speed_span)
    speed_l = _centred_speed(t, phi_l, speed_span)
    regress = []
    for start in starts:
        regress.append(_window_rows(t, phi_r, phi_l, speed_r, speed_l, wheel_radius_m,
                                    half_track_m, coulomb_speed_rad_s, start, size))
    a = np.array([row for pair in regress for row in pair])
    window_of_row = np.repeat(np.arange(len(starts)), 2)

    # The duty side is linear in the effective duty: one matrix of the windows' weights
    # (the integral of g over each interval) gives it for any dead band at once.
    weights = np.zeros((len(starts), u_r.size))
    for row, start in enumerate(starts):
        weights[row, start:start + size] = _g_per_interval(t[start:start + size + 1])
    duty_scale = battery_voltage_V / wheel_radius_m
    cache: Dict[float, np.ndarray] = {}

    def targets(deadband):
        if deadband not in cache:
            e_r, e_l = _effective(u_r, deadband), _effective(u_l, deadband)
            y = np.empty(2 * len(starts))
            y[0::2] = duty_scale * (weights @ (e_r + e_l))
            y[1::2] = duty_scale * half_track_m * (weights @ (e_r - e_l))
            cache[deadband] = y
        return cache[deadband]

    column_scale = np.linalg.norm(a, axis=0)
    if np.any(column_scale == 0.0):
        missing = [n for n, s in zip(DUTY_THETA, column_scale) if s == 0.0]
        raise IdentificationError(f'too little excitation: the data say nothing about '
                                  f'{", ".join(missing)}')
    normalised = a / column_scale
    condition = float(np.linalg.cond(normalised))
    if condition > condition_limit:
        raise IdentificationError(f'too little excitation: the regressor is ill-conditioned '
                                  f'({condition:.3g}); drive the excitation (varying v and w, '
                                  'both signs, and some braking)')

    def solve(rows, deadband):
        y = targets(deadband)[rows]
        solution, *_ = np.linalg.lstsq(normalised[rows], y, rcond=None)
        residual = y - normalised[rows] @ solution
        return solution / column_scale, float(residual @ residual)

    def profile(rows):
        # A coarse grid, then a finer one around the best: the residual is smooth in it.
        grid = np.round(np.linspace(0.0, max_deadband, 41), 6)
        costs = [solve(rows, d)[1] for d in grid]
        best = float(grid[int(np.argmin(costs))])
        step = grid[1] - grid[0]
        fine = np.unique(np.round(np.clip(np.linspace(best - step, best + step, 21), 0.0,
                                          max_deadband), 6))
        costs = [solve(rows, d)[1] for d in fine]
        k = int(np.argmin(costs))
        deadband, cost = float(fine[k]), costs[k]
        if 0 < k < len(fine) - 1:
            # Then the vertex of the parabola through the best and its neighbours: a dead
            # band left on the grid (0.0005 apart) gave every bootstrap sample the same one,
            # and so intervals of zero width for it, too narrow for the Coulomb friction it
            # trades off against (bench/bench_calibrate.py: 2 of 120 out for that).
            curve = np.polyfit(fine[k - 1:k + 2], costs[k - 1:k + 2], 2)
            if curve[0] > 0.0:
                vertex = min(max(-curve[1] / (2.0 * curve[0]), fine[k - 1]), fine[k + 1])
                refined = solve(rows, vertex)
                if refined[1] <= cost:
                    return refined[0], float(vertex)
        return solve(rows, deadband)[0], deadband

    all_rows = np.arange(a.shape[0])
    theta, deadband = profile(all_rows)
    y = targets(deadband)
    rms = float(np.sqrt(np.mean((y - a @ theta) ** 2)))
    # Block bootstrap: resample contiguous blocks of windows, refit (dead band included).
    rng = np.random.default_rng(seed)
    per_block = max(1, int(round(block_s / (hop * dt))))
    blocks = [np.flatnonzero((window_of_row // per_block) == b)
              for b in range(int(window_of_row.max() // per_block) + 1)]
    samples = [np.append(theta, deadband)]
    for _ in range(bootstrap):
        chosen = rng.integers(len(blocks), size=len(blocks))
        rows = np.concatenate([blocks[b] for b in chosen])
        samples.append(np.append(*profile(rows)))
    samples = np.array(samples)
    low, high = np.percentile(samples, [2.5, 97.5], axis=0)
    estimate = np.append(theta, deadband)
    half_width = np.maximum(high - estimate, estimate - low)
    bias = None
    if simulate is not None:
        sim_right, sim_left = simulate(theta, deadband, t, u_r, u_l)
        again = fit_from_counts(t, sim_right, sim_left, u_r, u_l, counts_per_rev,
                                wheel_radius_m, half_track_m, battery_voltage_V, window_s,
                                coulomb_speed_rad_s, max_deadband, bootstrap=0,
                                condition_limit=math.inf, speed_span=speed_span)
        bias = np.append(again.theta, again.deadband_duty) - estimate
        estimate = estimate - bias
        estimate[5] = max(estimate[5], 0.0)            # a dead band is never negative
        half_width = half_width + np.abs(bias)
    return DutyFit(estimate[:5], half_width[:5], float(estimate[5]), float(half_width[5]), rms,
                   condition, len(starts), bias)


def to_params_from_duty(fit: DutyFit, robot_guess, motor_guess, mass_kg: float = None):
    """Turn a duty fit into (RobotParams, MotorParams, what was assumed).

    With ``mass_kg`` (weighed), the scale is known: G = m / theta1, and every parameter
    follows. Without it, G is taken from ``motor_guess`` and the result is scale-free: the
    masses, inertias and friction may all be off by one common factor, but a controller built
    on it computes the same duties (it needs only theta), so it tracks exactly as well.
    K and b are not told apart (only K + b/G is identified): b is set to 0 and K = theta4.
    The split of G and K into the motor's constants keeps motor_guess's resistance, gear
    ratio and efficiency: k_e = K / N, k_t = G R / (eta N) (k_t and k_e are not assumed
    equal).
    """
    theta = fit.theta
    if mass_kg is None:
        gain = motor_guess.torque_per_volt_N_m_per_V
        assumed = (f'the scale: G = {gain:.6g} N m/V from the motor guess (give the mass '
                   'to identify it)')
    else:
        gain = fit.physical(mass_kg)['torque_per_volt_N_m_per_V']
        assumed = f'the mass: {mass_kg:g} kg (weighed)'
    mass = theta[0] * gain
    j_p, m_a = theta[1] * gain, theta[2] * gain
    inertia = j_p - m_a * m_a / mass
    if not (mass > 0.0 and inertia > 0.0 and theta[3] > 0.0):
        raise IdentificationError(
            f'the fit is not physical (m/G {theta[0]:.4g}, inertia {inertia:.4g}, '
            f'damping {theta[3]:.4g}): too little excitation, or a model that does not fit')
    robot = dataclasses.replace(robot_guess, mass_kg=float(mass), inertia_kg_m2=float(inertia),
                                com_offset_m=float(m_a / mass), viscous_friction_N_m_s=0.0,
                                coulomb_friction_N_m=max(float(theta[4] * gain), 0.0))
    n, eta, resistance = (motor_guess.gear_ratio, motor_guess.gearbox_efficiency,
                          motor_guess.armature_resistance_ohm)
    motor = dataclasses.replace(
        motor_guess, torque_constant_N_m_per_A=float(gain * resistance / (eta * n)),
        back_emf_constant_V_s_per_rad=float(theta[3] / n),
        deadband_duty=float(fit.deadband_duty))
    return robot, motor, assumed
