"""calibrate's odometry step: UMBmark's squares driven, their true ends taken, the geometry fitted.

Each run drives ``umbmark_cw:SIDE`` or ``umbmark_ccw:SIDE`` with the tracker (configuration c,
following the robot's own encoder odometry, as on the floor) and records it, held at rest
past the square's end until the robot stands; its encoder counts come from the bag's
wheel_telemetry. Where the robot really ended comes from the
simulator's ground_truth (``--backend sim``) or, on a robot, from the user: a tape measure
from the start mark, typed in millimetres at the prompt (or piped in, a line a run), or
from an external pose source (``--external-pose TOPIC``: motion capture, a localizer), its
pose before the run and after, the end taken in the start's frame. The
wheel diameter ratio and the effective half track are then fitted to every run at once
(core/odometry_calibration.py), and the squares are driven again with them to show the true
end error before and after (UMBmark's E_max,syst).
"""

from dataclasses import dataclass
import math
from pathlib import Path
import sys
from typing import Callable, Dict, List, Optional, Sequence, TextIO, Tuple

import numpy as np

from wmr_control.cli.analyze import read_run
from wmr_control.cli.identify import read_telemetry
from wmr_control.core.odometry_calibration import (counts_moved_at_end, end_in_start_frame,
                                                   fit_geometry, GeometryFit, OdometryRun,
                                                   replay, umbmark_error_m)
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import UmbmarkSquare
from wmr_control.errors import InvalidParameterError, MeasurementError
from wmr_control.ros.params import ROBOT_SPECS

#: What the odometry counts with, and what this step calibrates (the first stays nominal).
GEOMETRY = ('robot.wheel_radius', 'robot.half_track', 'robot.wheel_diameter_ratio')
START_POSE = (0.0, 0.0, 0.0)     # UMBmark's squares start at their first corner, along +x
DIRECTIONS = ('cw', 'ccw')
RunTracker = Callable[[List[str], str], None]
#: Each square is run this long past its end, its reference at rest on the start mark, so
#: that its recording goes on until the robot stands, as the end measured on the floor is
#: where it stands. (Stopped at the square's end, a run through the firmware on a busy host
#: ended its counts with the wheels still turning: the fit's residual 1 mm, on ends typed to
#: the millimetre.)
REST_HOLD_S = 2.0
#: Over the last STILL_WINDOW_S of a run's recording, each wheel's net travel may be at
#: most STILL_TRAVEL_M: more, and the run is refused. A robot held at rest may hunt about it
#: (through the firmware on a busy host, 7 counts of 1600 a turn, 1.4 mm, back and forth);
#: a run that ended still turning, before the hold, did 2 and 4 counts every 10 ms (20 and
#: 40 mm in 0.5 s).
STILL_WINDOW_S = 0.5
STILL_TRAVEL_M = 0.005


@dataclass(frozen=True)
class Squares:
    """A set of UMBmark runs: the fit's input and the systematic error they show [m]."""

    runs: List[OdometryRun]
    umbmark_m: float
    counts_per_rev: int


def odometry_sections(hidden: Dict, robot: RobotParams) -> Dict:
    """Give sim_plant's section for a run whose odometry counts with ``robot``'s geometry.

    The simulated robot's wheels are pinned as truth.* (its own, or those its nominal
    geometry gives), so that a calibrated geometry changes what the odometry counts with and
    never the wheels the robot rolls on.
    """
    hidden_robot = RobotParams(**{spec.field: float(hidden[spec.name]) for spec in ROBOT_SPECS
                                  if spec.name in hidden})
    truth = {'truth.right_wheel_radius': hidden.get('truth.right_wheel_radius') or
             hidden_robot.right_wheel_radius_m,
             'truth.left_wheel_radius': hidden.get('truth.left_wheel_radius') or
             hidden_robot.left_wheel_radius_m,
             'truth.half_track': hidden.get('truth.half_track') or hidden_robot.half_track_m}
    return {**hidden, **truth, **geometry_values(robot)}


def geometry_values(robot: RobotParams) -> Dict[str, float]:
    """Give the odometry's geometry as parameters (what the params file gets)."""
    return {spec.name: float(getattr(robot, spec.field)) for spec in ROBOT_SPECS
            if spec.name in GEOMETRY}


def ask_end_position(label: str, stdin: TextIO = sys.stdin,
                     stdout: TextIO = sys.stdout) -> Tuple[float, float]:
    """Ask where P ended [m], typed as 'x y' in millimetres from the start mark."""
    stdout.write(f'calibrate: {label} done. Where did the robot end? Measure its axle '
                 'midpoint from the start mark, x along the first side, y to the left, in mm '
                 '(e.g. "-12 31"): ')
    stdout.flush()
    line = stdin.readline()
    if not line:
        raise InvalidParameterError("calibrate --odometry on a robot reads each run's "
                                    'measured end position from stdin (a line "x y" in mm); '
                                    'none came')
    try:
        x_mm, y_mm = (float(value) for value in line.replace(',', ' ').split())
    except ValueError:
        raise InvalidParameterError(f'the end position must be two numbers "x y" in mm, got '
                                    f'{line.strip()!r}') from None
    if not (math.isfinite(x_mm) and math.isfinite(y_mm)) or max(abs(x_mm), abs(y_mm)) > 1e4:
        raise InvalidParameterError(f'the end position {line.strip()!r} is not a position '
                                    'within 10 m of the start mark in mm')
    return x_mm * 1e-3, y_mm * 1e-3


def wait_for_placement(label: str, stdin: TextIO = sys.stdin, stdout: TextIO = sys.stdout,
                       start_mark: bool = True):
    """Let the user put the robot back on the start mark before a run on the floor.

    With no ``start_mark`` (the ends come from a pose source) the robot starts where it
    stands: the user only confirms that the floor around it is clear.
    """
    where = ('put the robot on the start mark, heading along the first side' if start_mark
             else 'the robot drives the square from where it stands, first side ahead')
    stdout.write(f'calibrate: {label}: {where} (clear 1 m around the square); Enter to '
                 'drive: ')
    stdout.flush()
    if not stdin.readline():
        raise InvalidParameterError('calibrate --odometry on a robot waits on stdin for the '
                                    'robot to be placed before each run; stdin ended')


def drive_squares(run_tracker: RunTracker, arguments: Sequence[str], side_m: float,
                  runs_per_direction: int, robot: RobotParams, folder: Path, simulated: bool,
                  what: str, stdin: TextIO = sys.stdin, stdout: TextIO = sys.stdout,
                  poses=None) -> Squares:
    """Drive the squares; give the runs (counts, true end) and UMBmark's error of ``robot``.

    ``arguments``: the tracker's back end and params file; ``robot``: the geometry the
    odometry of these runs counts with (to replay it); ``poses``: an external pose source
    (nodes/pose_listener.ExternalPoses) for the ends, else they are typed in.
    """
    runs, errors = [], {direction: [] for direction in DIRECTIONS}
    counts_per_rev = 0
    for direction in DIRECTIONS:
        for index in range(runs_per_direction):
            label = f'{what} square {direction} {index + 1}/{runs_per_direction}'
            bag = folder / f'{what}_{direction}_{index + 1}'
            start: Optional[Tuple[float, float, float]] = None
            if not simulated:
                wait_for_placement(label, stdin, stdout, start_mark=poses is None)
                if poses is not None:
                    start = poses.take(f'the start of {label}')
            run_tracker(list(arguments) + [
                '-p', f'trajectory:=umbmark_{direction}:{side_m!r}', '-p', f'record:={bag}',
                '-p', f'duration:={UmbmarkSquare(side_m).duration_s + REST_HOLD_S!r}',
                '-p', 'settle_time:=0.0'], label)
            times, counts, _, counts_per_rev = read_telemetry(bag)
            check_at_rest(label, bag, times, counts, counts_per_rev, robot)
            if simulated:
                truth = read_run(bag).truth
                end = truth[max(truth)][:2]
            elif start is not None:
                end = end_in_start_frame(start, poses.take(f'the end of {label}'))
                stdout.write(f'calibrate: {label} done: ended at {end[0] * 1e3:.1f} '
                             f'{end[1] * 1e3:.1f} mm from its start ({poses.topic})\n')
                stdout.flush()
            else:
                end = ask_end_position(label, stdin, stdout)
            believed = replay(counts, counts_per_rev, robot, START_POSE)
            errors[direction].append((end[0] - believed[0], end[1] - believed[1]))
            runs.append(OdometryRun(counts, START_POSE, tuple(end)))
    return Squares(runs, umbmark_error_m(errors['cw'], errors['ccw']), counts_per_rev)


def check_at_rest(label: str, bag: Path, times_s: np.ndarray, counts: np.ndarray,
                  counts_per_rev: int, robot: RobotParams) -> None:
    """Refuse a run whose recorded counts end before the wheels stopped (MeasurementError).

    ``times_s`` (N,) and ``counts`` (N, 2) right/left, as read from the run's bag; each
    wheel's travel from its counts with ``robot``'s radius for it.
    """
    moved = counts_moved_at_end(times_s, counts, STILL_WINDOW_S)
    if moved is not None:
        per_count = 2.0 * math.pi / counts_per_rev
        travel = (moved[0] * per_count * robot.right_wheel_radius_m,
                  moved[1] * per_count * robot.left_wheel_radius_m)
        if max(travel) <= STILL_TRAVEL_M:
            return
    turned = ('its recording is shorter than that' if moved is None else
              f'right {travel[0] * 1e3:.1f} mm, left {travel[1] * 1e3:.1f} mm')
    raise MeasurementError(
        f'{label}: the wheels had not stopped in the last {STILL_WINDOW_S:g} s of {bag} '
        f'({turned}; at most {STILL_TRAVEL_M * 1e3:g} mm), though the square was held at '
        f'rest {REST_HOLD_S:g} s past its end: its counts would not end where the robot did. '
        'Check that the robot stands still on its own (a slope, a wheel off the floor, '
        'a motor driven with no command), then run calibrate again')


def fit(squares: Squares, nominal: RobotParams, tape_m: float) -> GeometryFit:
    """Fit the geometry to the squares (ends read to ``tape_m``; 0: exact)."""
    return fit_geometry(squares.runs, squares.counts_per_rev, nominal,
                        measurement_std_m=tape_m / math.sqrt(12.0))


def report_lines(geometry: GeometryFit, before: Squares, after: Squares) -> List[str]:
    """Say what the odometry step found and what it changed."""
    return [
        f'odometry ({geometry.runs} UMBmark runs): wheel diameter ratio (right/left) '
        f'{geometry.wheel_diameter_ratio:.5f} +/- {geometry.ratio_interval:.2g}, half track '
        f'{geometry.half_track_m:.5f} +/- {geometry.half_track_interval_m:.2g} m (95 %)',
        f'UMBmark systematic error (true end - odometry end) [mm]: '
        f'{before.umbmark_m * 1e3:.2f} nominal, {after.umbmark_m * 1e3:.2f} calibrated '
        f'({before.umbmark_m / max(after.umbmark_m, 1e-12):.0f}-fold)']


def summary(geometry: GeometryFit, before: Squares, after: Squares) -> Dict[str, float]:
    """Give what OUT/odometry.json holds: the fit and UMBmark's error before and after [m]."""
    return {'wheel_diameter_ratio': geometry.wheel_diameter_ratio,
            'wheel_diameter_ratio_ci95': geometry.ratio_interval,
            'half_track_m': geometry.half_track_m,
            'half_track_ci95_m': geometry.half_track_interval_m,
            'residual_rms_m': geometry.residual_rms_m, 'runs': geometry.runs,
            'umbmark_nominal_m': before.umbmark_m, 'umbmark_calibrated_m': after.umbmark_m}
