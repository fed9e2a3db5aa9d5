"""A planner's path timed by path_timing: against the optimum and a constant speed.

    python -m bench.bench_path [--levels 300] [--figure docs/figures/path_profile.png]

Paths: about 10 m of straights, 90 degree corners and a half-circle arc (waypoints every
10 cm on the arc, as a planner sends it), and a random one the tests are not tuned to. For
each: the time of the package's profile against the minimum time found by dynamic
programming over a grid of arc length and speed (an independent, global search under the
same limits), the tracking of the timed path in the closed loop (configuration c, the
default robot, truth and encoder odometry), and a constant-speed timing at the same peak
speed (what a naive parameterisation does) and at the speed the tightest corner allows.
"""

import argparse
import math
import sys
import time
from typing import Dict, List, Sequence, Tuple

import numpy as np

from wmr_control.core.motor import MotorParams
from wmr_control.core.path_timing import (constant_speed, SampledPath, SmoothPath,
                                          time_optimal, timed_path, TimedPath, TimingModel)
from wmr_control.core.robot import RobotParams
from wmr_sim.closed_loop import LoopConfig, simulate

ROBOT, MOTOR = RobotParams(), MotorParams()


def _arc(center, radius, start_rad, end_rad, count):
    return [(center[0] + radius * math.cos(a), center[1] + radius * math.sin(a))
            for a in np.linspace(start_rad, end_rad, count)]


#: About 10 m of straights, 90 degree corners and a half-circle arc (waypoints every 10 cm).
TEN_METRES = ([(0.0, 0.0), (2.5, 0.0), (2.5, 1.5)]
              + _arc((2.0, 1.5), 0.5, 0.0, math.pi, 16)[1:]
              + [(1.5, 0.5), (0.0, 0.5), (0.0, 2.5), (0.4, 2.5)])


def hidden_path(seed: int = 20261217, count: int = 7) -> List[Tuple[float, float]]:
    """Give a path the tests are not tuned to: random turns and lengths."""
    rng = np.random.default_rng(seed)
    points, heading = [(0.0, 0.0)], 0.0
    for _ in range(count):
        heading += rng.uniform(-2.2, 2.2)
        length = rng.uniform(0.8, 2.5)
        points.append((points[-1][0] + length * math.cos(heading),
                       points[-1][1] + length * math.sin(heading)))
    return points


PATHS = {'ten_metres': TEN_METRES, 'hidden': hidden_path()}


def backing_into_a_bay() -> List[Tuple[float, float, float]]:
    """Give Nav2 Smac's kind of plan that reverses: poses (x, y, heading) every 5 cm.

    1.5 m forward along x, a cusp, then backing round a 1 m arc into a bay at (0.5, -1.0),
    facing +y.
    """
    poses = [(0.05 * k, 0.0, 0.0) for k in range(31)]
    for k in range(1, 32):
        phi = 0.5 * math.pi * k / 31
        poses.append((1.5 - math.sin(phi), -1.0 + math.cos(phi), phi))
    return poses


def optimal_time_by_dynamic_programming(path: SampledPath, model: TimingModel, every: int = 4,
                                        levels: int = 300) -> float:
    """Give the minimum time over a grid of (s, v), each transition checked at both ends.

    Stations every ``every`` samples, ``levels`` speeds from 0 to the wheel-speed limit; a
    transition's acceleration must lie within the bounds at both of its ends.
    """
    stations = np.arange(0, len(path.s_m), every)
    if stations[-1] != len(path.s_m) - 1:
        stations = np.append(stations, len(path.s_m) - 1)
    speeds = np.linspace(0.0, model.max_wheel_speed_rad_s * model.robot.wheel_radius_m,
                         levels)
    low = np.empty((len(stations), levels))
    high = np.empty_like(low)
    for i, k in enumerate(stations):
        for j, v in enumerate(speeds):
            low[i, j], high[i, j] = model.bounds(path.kappa_1_m[k], path.kappa_s_1_m2[k], v)
    best = np.full(levels, np.inf)
    best[0] = 0.0
    for i in range(len(stations) - 1):
        step = path.s_m[stations[i + 1]] - path.s_m[stations[i]]
        accel = (speeds[None, :] ** 2 - speeds[:, None] ** 2) / (2 * step)
        feasible = ((accel >= low[i][:, None]) & (accel <= high[i][:, None])
                    & (accel >= low[i + 1][None, :]) & (accel <= high[i + 1][None, :]))
        with np.errstate(divide='ignore'):
            duration = 2 * step / (speeds[:, None] + speeds[None, :])
        best = np.where(feasible, best[:, None] + duration, np.inf).min(axis=0)
    return float(best[0])


def tracking(trajectory: TimedPath, measurement: str) -> Tuple[float, float]:
    """Give (RMS position error [m], saturated share) of configuration c along it."""
    log = simulate(trajectory, LoopConfig(config='c', duration_s=trajectory.duration_s + 1.0,
                                          settle_time_s=1.0, measurement=measurement))
    errors = np.hypot(log.column('e_x'), log.column('e_y'))
    return float(np.sqrt(np.mean(errors ** 2))), float(np.mean(log.column('saturated')))


def measure(names: Sequence[str], levels: int) -> List[Dict[str, float]]:
    """Measure every path: one row each."""
    rows = []
    model = TimingModel(ROBOT, MOTOR)
    for name in names:
        path = SmoothPath.from_waypoints(PATHS[name])
        profile = time_optimal(path, model)
        timed = TimedPath(path, profile)
        optimum = optimal_time_by_dynamic_programming(path, model, levels=levels)
        rms_truth, saturated_truth = tracking(timed, 'truth')
        rms_encoders, saturated_encoders = tracking(timed, 'encoders')
        peak = float(profile.v_m_s.max())
        rms_naive, saturated_naive = tracking(TimedPath(path, constant_speed(path, peak)),
                                              'truth')
        corner = min(model.max_speed(k, ks) for k, ks in zip(path.kappa_1_m,
                                                             path.kappa_s_1_m2))
        rows.append(dict(path=name, length_m=path.length_m, time_s=profile.duration_s,
                         optimum_s=optimum, rms_truth_m=rms_truth,
                         rms_encoders_m=rms_encoders,
                         saturated=max(saturated_truth, saturated_encoders), peak_m_s=peak,
                         naive_time_s=path.length_m / peak, naive_rms_m=rms_naive,
                         naive_saturated=saturated_naive,
                         corner_speed_m_s=corner, corner_time_s=path.length_m / corner))
    return rows


def table(rows: List[Dict[str, float]]) -> str:
    """Format the rows as docs/BENCHMARKS.md's table."""
    lines = ['| path | length [m] | time [s] | optimum (DP) [s] | time / optimum | RMS truth / '
             'encoders [mm] | saturated | constant at the peak: time [s], RMS [mm], saturated '
             '| constant at the tightest corner: speed [m/s], time [s] |',
             '|---|---|---|---|---|---|---|---|---|']
    for row in rows:
        lines.append(
            f"| {row['path']} | {row['length_m']:.2f} | {row['time_s']:.2f} | "
            f"{row['optimum_s']:.2f} | {row['time_s'] / row['optimum_s']:.3f} | "
            f"{row['rms_truth_m'] * 1e3:.2f} / {row['rms_encoders_m'] * 1e3:.2f} | "
            f"{row['saturated']:.1%} | {row['naive_time_s']:.2f}, "
            f"{row['naive_rms_m'] * 1e3:.0f}, {row['naive_saturated']:.0%} | "
            f"{row['corner_speed_m_s']:.3f}, {row['corner_time_s']:.1f} |")
    return '\n'.join(lines)


def reversing_plan_line() -> str:
    """Describe backing_into_a_bay as timed_plan times it, and its tracking: one line.

    Its pieces in order (forward, turn on the spot, backing) with their times, then the
    whole, and configuration c's RMS error with the true state and from encoders at 100 Hz,
    the share of steps saturated, and the heading it ends at.
    """
    from wmr_control.core.path_timing import timed_plan
    from wmr_control.core.trajectories import TurnInPlace
    plan = timed_plan(backing_into_a_bay(), ROBOT, MOTOR)
    pieces = []
    for piece in plan.pieces:
        if isinstance(piece, TurnInPlace):
            start, end = piece.sample(0.0), piece.sample(piece.duration_s)
            turn = abs(math.remainder(end.theta_rad - start.theta_rad, 2.0 * math.pi))
            pieces.append(f'turn {turn:.3f} rad {piece.duration_s:.2f} s')
        else:
            sense = 'backing' if piece.sample(0.5 * piece.duration_s).v_m_s < 0 else 'forward'
            pieces.append(f'{sense} {piece.duration_s:.2f} s')
    results = []
    for measurement in ('truth', 'encoders'):
        log = simulate(plan, LoopConfig(config='c', duration_s=plan.duration_s + 1.0,
                                        settle_time_s=1.0, measurement=measurement))
        errors = np.hypot(log.column('e_x'), log.column('e_y'))
        results.append((float(np.sqrt(np.mean(errors ** 2))),
                        float(np.mean(log.column('saturated'))),
                        float(log.column('theta')[-1])))
    (truth, saturated_truth, heading), (encoders, saturated_encoders, _) = results
    return (f"reversing plan (backing_into_a_bay): {', '.join(pieces)}; {plan.length_m:.2f} m "
            f'in {plan.duration_s:.2f} s, up to {plan.peak_speed_m_s:.2f} m/s; RMS truth / '
            f'encoders {truth * 1e3:.2f} / {encoders * 1e3:.2f} mm, saturated '
            f'{max(saturated_truth, saturated_encoders):.1%}, ends facing '
            f'{math.degrees(heading):.2f} degrees (the goal 90)')


def profile_figure(path_file: str) -> None:
    """Plot the ten-metre path's speed profile against its limits."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    model = TimingModel(ROBOT, MOTOR)
    path = SmoothPath.from_waypoints(TEN_METRES)
    profile = time_optimal(path, model)
    curve = [model.max_speed(k, ks) for k, ks in zip(path.kappa_1_m, path.kappa_s_1_m2)]
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    top.plot(path.s_m, curve, color='0.6', label='limit: wheel speed and torque at 75 % '
             f'of the battery, grip {model.max_accel_m_s2:g} m/s$^2$ across the path')
    top.plot(path.s_m, profile.v_m_s, label=f'time-optimal profile ({profile.duration_s:.1f} s)')
    top.set(ylabel='v [m/s]', ylim=(0, 1.25),
            title='The ten-metre path: speed along it, and its limit')
    top.legend(loc='upper center', fontsize='small', ncol=1)
    bottom.plot(path.s_m, path.kappa_1_m)
    bottom.set(xlabel='s [m]', ylabel='curvature [1/m]')
    figure.tight_layout()
    figure.savefig(path_file, dpi=110)


def timing_cost(names: Sequence[str], repeats: int) -> Dict[str, float]:
    """Give the fastest of ``repeats`` wall times [s] of timing each path (smoothing too)."""
    costs = {}
    for name in names:
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            timed_path(PATHS[name], ROBOT, MOTOR)
            times.append(time.perf_counter() - start)
        costs[name] = min(times)
    return costs


def main(argv=None) -> int:
    """Measure and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--paths', nargs='+', choices=sorted(PATHS), default=sorted(PATHS))
    parser.add_argument('--levels', type=int, default=300,
                        help='speeds of the dynamic-programming grid')
    parser.add_argument('--figure', help='write the speed-profile figure here (PNG)')
    parser.add_argument('--repeats', type=int, default=5,
                        help='timings of each path for its cost (the fastest is shown)')
    args = parser.parse_args(argv)
    print(table(measure(args.paths, args.levels)))
    print(reversing_plan_line())
    costs = timing_cost(args.paths, args.repeats)
    print('timing a path (timed_path: smoothing and profile, fastest of '
          f'{args.repeats}): ' + ', '.join(f'{name} {cost * 1e3:.0f} ms'
                                           for name, cost in costs.items()))
    if args.figure:
        profile_figure(args.figure)
    return 0


if __name__ == '__main__':
    sys.exit(main())
