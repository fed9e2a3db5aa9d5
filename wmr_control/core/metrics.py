"""Tracking metrics of a run, from sampled signals (numpy only).

All integrals are rectangle sums over the control period: the signals are the values held
over each period, which is what the controller saw and applied. Torque metrics are of the
torques the motors delivered (what a torque sensor at the wheel would read), with the
commanded ones beside them: a motor at its duty or current limit delivers less than asked.
"""

import math
from typing import Any, Dict, List, Optional

import numpy as np

#: Position error under which the robot counts as on the track (the paper's 0.1 m).
CONVERGENCE_THRESHOLD_M = 0.1
#: Stamps within this of a window's end count as at its end (float sums of the period).
WINDOW_EDGE_S = 1e-9


def convergence_time_s(t_s: np.ndarray, position_error_m: np.ndarray,
                       threshold_m: float = CONVERGENCE_THRESHOLD_M) -> Optional[float]:
    """First time from which the position error stays under ``threshold_m``; None if never."""
    above = np.flatnonzero(position_error_m >= threshold_m)
    if above.size == 0:
        return float(t_s[0])
    last = above[-1]
    if last + 1 >= t_s.size:
        return None
    return float(t_s[last + 1])


def _finite_or_none(value: float) -> Optional[float]:
    return float(value) if math.isfinite(value) else None


def derived_settle_time_s(t_s: np.ndarray, position_error_m: np.ndarray,
                          threshold_m: float = CONVERGENCE_THRESHOLD_M) -> float:
    """Give the time from which the error stays within twice its steady level.

    The steady level is the largest error over the last quarter of the run, where the
    transient has died out if it ever does; the settle time is never before the
    convergence time. A run that never converges settles, by this rule, at its last quarter.
    """
    t_s = np.asarray(t_s, dtype=float)
    error = np.asarray(position_error_m, dtype=float)
    last_quarter = t_s >= t_s[0] + 0.75 * (t_s[-1] - t_s[0])
    level = float(np.max(error[last_quarter]))
    converged = convergence_time_s(t_s, error, threshold_m)
    if level >= threshold_m or converged is None:
        return float(t_s[np.flatnonzero(last_quarter)[0]])
    above = np.flatnonzero(error > 2.0 * level)
    settle = float(t_s[above[-1] + 1]) if above.size else float(t_s[0])
    return max(settle, converged)


def intervals_s(t_s: np.ndarray, flags: np.ndarray) -> List[List[float]]:
    """Give the [start, end) times of each run of True in ``flags`` (shape (N,))."""
    flags = np.asarray(flags, dtype=bool)
    if not flags.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate(([False], flags, [False])).astype(int)))
    t_s = np.asarray(t_s, dtype=float)
    period = float(t_s[-1] - t_s[-2]) if t_s.size > 1 else 0.0
    ends = np.append(t_s, t_s[-1] + period)
    return [[float(t_s[a]), float(ends[b])] for a, b in zip(edges[::2], edges[1::2])]


def _torque_metrics(torques_N_m: Optional[np.ndarray], dt: np.ndarray):
    if torques_N_m is None:
        return None, None
    torques = np.asarray(torques_N_m, dtype=float)
    return (_finite_or_none(np.sum(np.sum(torques ** 2, 1) * dt)),
            _finite_or_none(np.max(np.abs(torques))))


def tracking_metrics(t_s: np.ndarray, position_error_m: np.ndarray,
                     heading_error_rad: np.ndarray, torques_N_m: Optional[np.ndarray],
                     saturated: Optional[np.ndarray], settle_time_s: Optional[float] = None,
                     threshold_m: float = CONVERGENCE_THRESHOLD_M,
                     commanded_torques_N_m: Optional[np.ndarray] = None,
                     resolution_m: Optional[float] = None) -> Dict[str, Any]:
    """Compute the study's metrics: the whole run, the transient and the steady state.

    Shapes: ``t_s``, ``position_error_m``, ``heading_error_rad``, ``saturated``: (N,);
    ``torques_N_m``: (N, 2) right/left, the torques the motors delivered, or None where the
    plant has no torques (the ideal velocity plant): torque metrics are then None;
    ``commanded_torques_N_m``, the same as the controller asked, reported beside them.
    The steady state is t >= ``settle_time_s`` (None: ``derived_settle_time_s``), the
    transient before it; the unprefixed RMS and max errors are the steady state's, IAE and
    effort the whole run's. ``resolution_m``: the position one encoder count of wheel travel
    resolves; a steady RMS below it is flagged (``steady_below_resolution``).
    """
    t_s = np.asarray(t_s, dtype=float)
    if t_s.size < 2:
        raise ValueError('tracking_metrics needs at least 2 samples')
    dt = np.diff(t_s, append=t_s[-1] + (t_s[-1] - t_s[-2]))
    position_error_m = np.asarray(position_error_m, dtype=float)
    heading_error_rad = np.asarray(heading_error_rad, dtype=float)
    derived = settle_time_s is None
    if derived:
        settle_time_s = derived_settle_time_s(t_s, position_error_m, threshold_m)
    settled = t_s >= settle_time_s
    if not settled.any():
        raise ValueError(f'settle time {settle_time_s:g} s is past the end of the run '
                         f'({t_s[-1]:.3f} s); choose a shorter settle time')
    transient = ~settled

    def rms(values):
        return float(np.sqrt(np.mean(values ** 2))) if values.size else None

    def peak(values):
        return float(np.max(values)) if values.size else None

    steady_rms = rms(position_error_m[settled])
    metrics = {
        'rms_position_error_m': steady_rms,
        'max_position_error_m': peak(position_error_m[settled]),
        'rms_heading_error_rad': rms(heading_error_rad[settled]),
        'settle_time_s': float(settle_time_s),
        'settle_time_derived': derived,
        'transient_rms_position_error_m': rms(position_error_m[transient]),
        'transient_max_position_error_m': peak(position_error_m[transient]),
        'whole_rms_position_error_m': rms(position_error_m),
        'whole_max_position_error_m': peak(position_error_m),
        'convergence_time_s': convergence_time_s(t_s, position_error_m, threshold_m),
        'iae_position_m_s': float(np.sum(np.abs(position_error_m) * dt)),
        'resolution_m': resolution_m,
        'steady_below_resolution': (None if resolution_m is None
                                    else bool(steady_rms < resolution_m)),
    }
    effort, peak_torque = _torque_metrics(torques_N_m, dt)
    metrics['control_effort_N2m2s'], metrics['peak_torque_Nm'] = effort, peak_torque
    effort, peak_torque = _torque_metrics(commanded_torques_N_m, dt)
    metrics['commanded_control_effort_N2m2s'] = effort
    metrics['commanded_peak_torque_Nm'] = peak_torque
    metrics['saturation_fraction'] = None
    metrics['saturation_intervals_s'] = None
    metrics['worst_second_saturation_fraction'] = None
    if saturated is not None:
        flags = np.asarray(saturated, dtype=float) > 0.5
        metrics['saturation_fraction'] = float(np.mean(flags))
        metrics['saturation_intervals_s'] = intervals_s(t_s, flags)
        # From convergence on: the start onto a reference far from the robot (the paper's
        # initial error) is no host's doing. A run that never converges counts whole.
        converged = metrics['convergence_time_s']
        since = 0 if converged is None else int(np.searchsorted(t_s, converged))
        metrics['worst_second_saturation_fraction'] = worst_window_fraction(
            t_s[since:], flags[since:], 1.0)
    return metrics


def worst_window_fraction(t_s: np.ndarray, flags: np.ndarray, window_s: float) -> float:
    """Give the largest share of flagged samples in any ``window_s`` of the run.

    ``t_s`` (N,) increasing, ``flags`` (N,) bool. A window [t_k, t_k + window_s) starts at
    each sample and counts once a later sample has reached its end; a run that never spans
    a window is one window.
    """
    t_s = np.asarray(t_s, dtype=float)
    counted = np.concatenate(([0], np.cumsum(np.asarray(flags, dtype=bool))))
    starts = np.nonzero(t_s + window_s <= t_s[-1] + WINDOW_EDGE_S)[0]
    if starts.size == 0:
        return float(counted[-1] / t_s.size)
    ends = np.searchsorted(t_s, t_s[starts] + window_s - WINDOW_EDGE_S, side='left')
    return float(np.max((counted[ends] - counted[starts]) / (ends - starts)))


def true_pose_metrics(t_s: np.ndarray, true_errors: np.ndarray, settle_time_s: float,
                      resolution_m: Optional[float] = None) -> Dict[str, Any]:
    """Give the position and heading metrics of the true pose's errors, keys ``true_*``.

    ``true_errors``: (N, 3) e_x, e_y [m], e_theta [rad] of the true pose (a simulator's
    ground truth) against the reference, beside the odometry's own figures: what the robot
    did on the floor, named so that nobody takes one for the other.
    """
    return as_true(tracking_metrics(t_s, np.hypot(true_errors[:, 0], true_errors[:, 1]),
                                    true_errors[:, 2], None, None, settle_time_s,
                                    resolution_m=resolution_m))


def as_true(metrics: Dict[str, Any]) -> Dict[str, Any]:
    """Give the position and heading figures of ``metrics`` (the true pose's) as ``true_*``."""
    return {f'true_{key}': value for key, value in metrics.items()
            if 'position' in key or 'heading' in key}


def position_figure(metrics: Dict[str, Any], key: str) -> Any:
    """Give the true pose's figure ``key`` where the run has one, else the measured one.

    A run on encoder odometry reports both (the measured as ``key``, the truth as
    ``true_key``); a run on the true state the one.
    """
    return metrics.get(f'true_{key}', metrics[key])
