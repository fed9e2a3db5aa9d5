"""Any of the package's trajectories by its name, as the tracker, the study and the nodes take it.

Apart from trajectories.py because ``path:FILE`` is timed by path_timing, which builds on
trajectories.py: the catalogue depends on both, neither on it.
"""

import math
from typing import Optional

from wmr_control.core.motor import MotorParams
from wmr_control.core.path_timing import read_plan, timed_plan
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import (Circle, CsvWaypoints, Cut, Excitation, FigureEight,
                                           Square, Trajectory, UmbmarkSquare)
from wmr_control.errors import TrajectoryError

TRAJECTORY_NAMES = ('square', 'figure8', 'circle', 'excitation', 'umbmark_cw:SIDE',
                    'umbmark_ccw:SIDE', 'csv:FILE', 'path:FILE')


def make_trajectory(spec: str, time_scale: float = 1.0, duration_s: Optional[float] = None,
                    robot=None, motor=None) -> Trajectory:
    """Build a trajectory from its name (TRAJECTORY_NAMES).

    ``umbmark_cw:SIDE`` and ``umbmark_ccw:SIDE``: UMBmark's square of SIDE metres.
    ``path:FILE`` (untimed waypoints x,y, or poses x,y,theta: a plan that may reverse) is
    timed to be the fastest the motors of ``robot`` and ``motor`` (the controllers' model;
    default: the defaults) follow.
    """
    if spec == 'square':
        return Square() if duration_s is None else Cut(Square(), duration_s)
    if spec == 'figure8':
        return FigureEight(time_scale=time_scale, duration_s=duration_s)
    if spec == 'circle':
        return Circle(duration_s=duration_s)
    if spec == 'excitation':
        return Excitation() if duration_s is None else Excitation(duration_s=duration_s)
    if spec.startswith(('umbmark_cw:', 'umbmark_ccw:')):
        name, _, side = spec.partition(':')
        try:
            side_m = float(side)
        except ValueError:
            raise TrajectoryError(f'{spec!r}: give the side in metres, e.g. {name}:2.0') \
                from None
        if not (math.isfinite(side_m) and side_m > 0.0):
            raise TrajectoryError(f'{spec!r}: the side must be a positive number of metres')
        square = UmbmarkSquare(side_m, clockwise=name == 'umbmark_cw')
        return square if duration_s is None else Cut(square, duration_s)
    if spec.startswith('csv:') and len(spec) > 4:
        waypoints = CsvWaypoints.from_csv(spec[4:])
        return waypoints if duration_s is None else Cut(waypoints, duration_s)
    if spec.startswith('path:') and len(spec) > 5:
        timed = timed_plan(read_plan(spec[5:]), robot or RobotParams(), motor or MotorParams(),
                           source=spec[5:])
        return timed if duration_s is None else Cut(timed, duration_s)
    raise TrajectoryError(f'unknown trajectory {spec!r}; choose one of '
                          f'{", ".join(TRAJECTORY_NAMES)}')
