"""Tracking metrics of a run, from sampled signals (numpy only).

All integrals are rectangle sums over the control period: the signals are the values held
over each period, which is what the controller saw and applied.
"""

import math
from typing import Dict, Optional

import numpy as np

#: Position error under which the robot counts as on the track (the paper's 0.1 m).
CONVERGENCE_THRESHOLD_M = 0.1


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


def tracking_metrics(t_s: np.ndarray, position_error_m: np.ndarray,
                     heading_error_rad: np.ndarray, torques_N_m: Optional[np.ndarray],
                     saturated: Optional[np.ndarray], settle_time_s: float,
                     threshold_m: float = CONVERGENCE_THRESHOLD_M) -> Dict[str, Optional[float]]:
    """Compute the study's metrics.

    Shapes: ``t_s``, ``position_error_m``, ``heading_error_rad``, ``saturated``: (N,);
    ``torques_N_m``: (N, 2) right/left, or None where the plant has no torques (the ideal
    velocity plant): torque metrics are then None. RMS and max errors are taken over
    t >= ``settle_time_s``; IAE and effort over the whole run.
    """
    t_s = np.asarray(t_s, dtype=float)
    if t_s.size < 2:
        raise ValueError('tracking_metrics needs at least 2 samples')
    dt = np.diff(t_s, append=t_s[-1] + (t_s[-1] - t_s[-2]))
    position_error_m = np.asarray(position_error_m, dtype=float)
    heading_error_rad = np.asarray(heading_error_rad, dtype=float)
    settled = t_s >= settle_time_s
    if not settled.any():
        raise ValueError(f'settle time {settle_time_s:g} s is past the end of the run '
                         f'({t_s[-1]:.3f} s); choose a shorter settle time')
    metrics = {
        'rms_position_error_m': float(np.sqrt(np.mean(position_error_m[settled] ** 2))),
        'max_position_error_m': float(np.max(position_error_m[settled])),
        'convergence_time_s': convergence_time_s(t_s, position_error_m, threshold_m),
        'rms_heading_error_rad': float(np.sqrt(np.mean(heading_error_rad[settled] ** 2))),
        'iae_position_m_s': float(np.sum(np.abs(position_error_m) * dt)),
        'control_effort_N2m2s': None,
        'peak_torque_Nm': None,
        'saturation_fraction': None,
    }
    if torques_N_m is not None:
        torques = np.asarray(torques_N_m, dtype=float)
        metrics['control_effort_N2m2s'] = _finite_or_none(np.sum(np.sum(torques ** 2, 1) * dt))
        metrics['peak_torque_Nm'] = _finite_or_none(np.max(np.abs(torques)))
    if saturated is not None:
        metrics['saturation_fraction'] = float(np.mean(np.asarray(saturated, dtype=bool)))
    return metrics
