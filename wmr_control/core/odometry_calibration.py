"""Odometry calibration: the wheel diameter ratio and the effective track, from measured ends.

A robot's odometry counts each wheel with a nominal radius and track; real tyres differ by a
fraction of a percent and the effective track (where they touch the floor) is not the measured
one, so a straight line curves and a square does not close. UMBmark (Borenstein and Feng,
1995) drives a square clockwise and counter-clockwise and measures where the robot really
ended: unequal diameters curve both directions alike, a wrong track over- or under-turns each
the other way, so the two directions separate the two errors.

Here each run is its encoder counts from a known start and its end position as measured on
the floor (a tape measure, motion capture). Replaying the counts with a candidate geometry
(diameter ratio E_d = D_right / D_left, half track L) gives the end the odometry would have
computed with it; ``fit_geometry`` finds the geometry whose replays land where the robot was
measured, over all runs at once (Gauss-Newton, two unknowns, two coordinates a run). Unlike
UMBmark's closed-form corrections it needs no particular path (rounded corners, any speed)
and no small-angle approximation. The mean wheel radius is not observable on a closed path
(a scale error moves no end): it stays the nominal one (measure it on a straight line).
"""

from dataclasses import dataclass, replace
import math
from typing import Optional, Sequence, Tuple

import numpy as np

from wmr_control.core.pose_fusion import compose, IDENTITY, transform_between
from wmr_control.core.robot import Pose, RobotParams
from wmr_control.errors import InvalidParameterError

#: Student t quantiles (two-sided 95 %) by degrees of freedom, for the stated intervals.
_T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306,
        9: 2.262, 10: 2.228, 12: 2.179, 14: 2.145, 16: 2.120, 18: 2.101, 20: 2.086}


@dataclass(frozen=True)
class OdometryRun:
    """One calibration run: its encoder counts and where the robot really ended.

    ``counts``: shape (N, 2), the (right, left) counts read along the run, from its start
    (any spacing: each step is one arc). ``measured_end_xy_m``: the end position of P in the
    frame the start pose is given in, as measured.
    """

    counts: np.ndarray
    start_pose: Pose
    measured_end_xy_m: Tuple[float, float]


@dataclass(frozen=True)
class GeometryFit:
    """The fitted geometry, with 95 % intervals from the scatter of the runs (None: too few)."""

    wheel_diameter_ratio: float
    half_track_m: float
    ratio_interval: float
    half_track_interval_m: float
    residual_rms_m: float
    runs: int

    def robot(self, nominal: RobotParams) -> RobotParams:
        """Give ``nominal`` with the fitted ratio and half track."""
        return replace(nominal, wheel_diameter_ratio=self.wheel_diameter_ratio,
                       half_track_m=self.half_track_m)


def replay(counts: np.ndarray, counts_per_rev: int, robot: RobotParams,
           start_pose: Pose) -> Pose:
    """Give the end pose the odometry computes from ``counts`` with ``robot``'s geometry.

    The same midpoint integration as core.odometry.EncoderOdometry, on arrays.
    """
    counts = np.asarray(counts, dtype=float)
    if counts.ndim != 2 or counts.shape[1] != 2 or len(counts) < 2:
        raise InvalidParameterError(f'counts must be (N >= 2, 2) right, left; got shape '
                                    f'{counts.shape}')
    steps = np.diff(counts, axis=0) * (2.0 * math.pi / counts_per_rev)
    right = steps[:, 0] * robot.right_wheel_radius_m
    left = steps[:, 1] * robot.left_wheel_radius_m
    distance = (right + left) / 2.0
    rotation = (right - left) / (2.0 * robot.half_track_m)
    theta = start_pose[2] + np.concatenate(([0.0], np.cumsum(rotation)))
    heading = theta[:-1] + rotation / 2.0
    return (start_pose[0] + float(np.sum(distance * np.cos(heading))),
            start_pose[1] + float(np.sum(distance * np.sin(heading))),
            float(theta[-1]))


def _residuals(parameters: np.ndarray, runs: Sequence[OdometryRun], counts_per_rev: int,
               nominal: RobotParams) -> np.ndarray:
    robot = replace(nominal, wheel_diameter_ratio=float(parameters[0]),
                    half_track_m=float(parameters[1]))
    rows = []
    for run in runs:
        x, y, _ = replay(run.counts, counts_per_rev, robot, run.start_pose)
        rows += [x - run.measured_end_xy_m[0], y - run.measured_end_xy_m[1]]
    return np.array(rows)


def fit_geometry(runs: Sequence[OdometryRun], counts_per_rev: int, nominal: RobotParams,
                 measurement_std_m: float = 0.0) -> GeometryFit:
    """Fit the diameter ratio and half track whose odometry ends where the runs ended.

    At least two runs, in both directions of turning (a single direction cannot tell a
    diameter error from a track error). The intervals are 95 % ones from the residuals'
    scatter (t quantile over 2 runs - 2 degrees of freedom), never below what the
    measurement resolves: ``measurement_std_m`` per coordinate (a tape read to 1 mm:
    0.001 / sqrt(12)), since repeated runs rounded alike scatter less than they err.
    """
    if not (math.isfinite(measurement_std_m) and measurement_std_m >= 0.0):
        raise InvalidParameterError(f'measurement_std_m must be >= 0, got {measurement_std_m!r}')
    if len(runs) < 2:
        raise InvalidParameterError(f'odometry calibration needs at least 2 runs (clockwise '
                                    f'and counter-clockwise), got {len(runs)}')
    parameters = np.array([nominal.wheel_diameter_ratio, nominal.half_track_m])
    scale = np.array([1e-6, 1e-6 * nominal.half_track_m])
    for _ in range(20):
        residuals = _residuals(parameters, runs, counts_per_rev, nominal)
        jacobian = np.column_stack([
            (_residuals(parameters + step, runs, counts_per_rev, nominal)
             - _residuals(parameters - step, runs, counts_per_rev, nominal)) / (2.0 * step[i])
            for i, step in enumerate(np.diag(scale))])
        update, *_ = np.linalg.lstsq(jacobian, -residuals, rcond=None)
        parameters = parameters + update
        if np.all(np.abs(update) < scale):
            break
    residuals = _residuals(parameters, runs, counts_per_rev, nominal)
    if not (0.5 < parameters[0] < 2.0 and parameters[1] > 0.0):
        raise InvalidParameterError(
            f'the odometry fit went astray (ratio {parameters[0]:.4g}, half track '
            f'{parameters[1]:.4g} m): check the measured end positions (metres, in the '
            "start's frame) and that the runs turn both ways")
    dof = residuals.size - 2
    ratio_interval = half_track_interval = math.nan
    if dof > 0:
        variance = max(float(residuals @ residuals) / dof, measurement_std_m ** 2)
        covariance = variance * np.linalg.inv(jacobian.T @ jacobian)
        # The table's quantile at or below dof: never narrower than the true one.
        quantile = _T95[max(k for k in _T95 if k <= dof)]
        ratio_interval = quantile * math.sqrt(covariance[0, 0])
        half_track_interval = quantile * math.sqrt(covariance[1, 1])
    return GeometryFit(float(parameters[0]), float(parameters[1]), ratio_interval,
                       half_track_interval, float(np.sqrt(np.mean(residuals ** 2))), len(runs))


def umbmark_error_m(clockwise_errors_xy: Sequence[Tuple[float, float]],
                    counter_clockwise_errors_xy: Sequence[Tuple[float, float]]) -> float:
    """Give UMBmark's measure of systematic odometry error, E_max,syst [m].

    Each error is a run's true end less its odometry's end; the measure is the larger
    distance of the two directions' centres of gravity from zero.
    """
    centres = [np.mean(np.asarray(errors, dtype=float).reshape(-1, 2), axis=0)
               for errors in (clockwise_errors_xy, counter_clockwise_errors_xy)]
    return float(max(np.hypot(*centre) for centre in centres))


def end_in_start_frame(start_pose: Pose, end_pose: Pose) -> Tuple[float, float]:
    """Give where a run ended in the frame of where it started [m]: x along, y to the left.

    What a tape measure from the start mark gives, from two poses in any one frame (a motion
    capture's, a localizer's map): the end's offset, turned by the start heading.
    """
    # transform_between(start, origin) is the start's inverse: it takes the frame to the start.
    x, y, _ = compose(transform_between(start_pose, IDENTITY), end_pose)
    return x, y


def counts_moved_at_end(times_s: np.ndarray, counts: np.ndarray,
                        window_s: float) -> Optional[np.ndarray]:
    """Give how far each wheel turned over the last ``window_s`` of a run [counts], (2,).

    ``times_s`` (N,) and ``counts`` (N, 2), as read from a run's bag; the net change from the
    last sample at least ``window_s`` before the end to the end. None if the run is shorter.
    A run's counts that still change there end before the robot stopped: an end measured
    where it came to rest is not the end they count to.
    """
    times_s = np.asarray(times_s, dtype=float)
    counts = np.asarray(counts, dtype=float)
    before = np.flatnonzero(times_s <= times_s[-1] - window_s)
    if before.size == 0:
        return None
    return np.abs(counts[-1] - counts[before[-1]])
