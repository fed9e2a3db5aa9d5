"""A planner's untimed path made into the fastest trajectory the motors follow.

Checked against an independent method (dynamic programming over a grid of arc length and
speed, the global minimum-time search under the same limits: bench/bench_path.py's, with
its paths), and in the closed loop.
"""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from bench.bench_path import optimal_time_by_dynamic_programming, PATHS, TEN_METRES
from wmr_control.core.motor import MotorParams
from wmr_control.core.path_timing import (constant_speed, read_waypoints, SmoothPath,
                                          time_optimal, timed_path, TimedPath, TimingModel)
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import make_trajectory
from wmr_control.errors import TrajectoryError
from wmr_sim.closed_loop import LoopConfig, simulate

ROBOT, MOTOR = RobotParams(), MotorParams()


@pytest.fixture(scope='module', params=sorted(PATHS))
def planned(request):
    """Give (name, sampled path, model, profile) for each test path."""
    path = SmoothPath.from_waypoints(PATHS[request.param], corner_m=0.3)
    model = TimingModel(ROBOT, MOTOR)
    return request.param, path, model, time_optimal(path, model)


def test_the_ten_metre_path_is_ten_metres():
    assert 9.5 < SmoothPath.from_waypoints(TEN_METRES).length_m < 10.5


def test_corners_are_rounded_with_continuous_curvature_and_stay_near_the_polyline():
    path = SmoothPath.from_waypoints([(0, 0), (2, 0), (2, 2)], corner_m=0.3)
    # No step at a join: the curvature changes between samples by what its rate says.
    rate = np.maximum(np.abs(path.kappa_s_1_m2[:-1]), np.abs(path.kappa_s_1_m2[1:]))
    assert np.all(np.abs(np.diff(path.kappa_1_m)) <= rate * np.diff(path.s_m) * 1.05 + 1e-9)
    assert path.kappa_1_m[0] == 0.0 and path.kappa_1_m[-1] == 0.0
    # The corner is cut by at most the blend's reach; every point within it of the polyline.
    distance = np.minimum(np.hypot(path.x_m - np.clip(path.x_m, 0, 2), path.y_m),
                          np.hypot(path.x_m - 2, path.y_m - np.clip(path.y_m, 0, 2)))
    assert np.max(distance) < 0.3
    # Heading and curvature are those of the sampled points themselves.
    heading = np.arctan2(np.diff(path.y_m), np.diff(path.x_m))
    assert_allclose(heading, (path.theta_rad[:-1] + path.theta_rad[1:]) / 2, atol=1e-2)
    assert_allclose(np.diff(path.theta_rad) / np.diff(path.s_m),
                    (path.kappa_1_m[:-1] + path.kappa_1_m[1:]) / 2, atol=0.05)


def test_the_profile_never_asks_more_than_the_motors_give(planned):
    _, path, model, profile = planned
    v = profile.v_m_s
    assert v[0] == 0.0 and v[-1] == 0.0 and np.all(v[1:-1] > 0)
    accel = (v[1:] ** 2 - v[:-1] ** 2) / (2 * np.diff(path.s_m))
    for k, a in enumerate(accel):
        for end in (k, k + 1):
            low, high = model.bounds(path.kappa_1_m[end], path.kappa_s_1_m2[end], v[end])
            assert low - 1e-6 <= a <= high + 1e-6, (k, end, a, low, high)


def test_the_profile_is_within_10_percent_of_the_optimum_found_independently(planned):
    name, path, model, profile = planned
    optimum = optimal_time_by_dynamic_programming(path, model)
    assert profile.duration_s <= 1.10 * optimum, (name, profile.duration_s, optimum)


@pytest.mark.parametrize('measurement', ['truth', 'encoders'])
def test_the_timed_path_is_tracked_within_a_millimetre_without_saturating(planned,
                                                                          measurement):
    _, path, _, profile = planned
    trajectory = TimedPath(path, profile)
    log = simulate(trajectory, LoopConfig(config='c', duration_s=trajectory.duration_s + 1.0,
                                          settle_time_s=1.0, measurement=measurement))
    errors = np.hypot(log.column('e_x'), log.column('e_y'))
    assert math.sqrt(np.mean(errors ** 2)) <= 1e-3
    assert not np.any(log.column('saturated'))


def test_constant_speed_timing_saturates_at_the_same_peak_and_is_slower_when_it_does_not(
        planned):
    name, path, model, profile = planned
    peak = float(profile.v_m_s.max())
    naive = TimedPath(path, constant_speed(path, peak))
    log = simulate(naive, LoopConfig(config='c', duration_s=naive.duration_s + 1.0,
                                     settle_time_s=1.0))
    assert np.mean(log.column('saturated')) > 0.05
    # The constant speed the tightest corner allows (what would not saturate there) takes
    # longer than the time-optimal profile.
    slowest_corner = min(model.max_speed(k, ks) for k, ks in zip(path.kappa_1_m,
                                                                 path.kappa_s_1_m2))
    assert path.length_m / slowest_corner > profile.duration_s


def test_the_reference_samples_are_consistent_with_the_path():
    trajectory = timed_path([(0, 0), (2, 0), (2, 2)], ROBOT, MOTOR)
    dt = 1e-4
    for t in np.linspace(0.2, trajectory.duration_s - 0.2, 25):
        now, later = trajectory.sample(t), trajectory.sample(t + dt)
        moved = math.hypot(later.x_m - now.x_m, later.y_m - now.y_m) / dt
        assert moved == pytest.approx(now.v_m_s, rel=1e-2, abs=1e-3)
        turn = (later.theta_rad - now.theta_rad) / dt
        # Within what the 5 mm samples resolve (the curvature changes within one).
        resolved = now.v_m_s * np.max(np.abs(trajectory.geometry.kappa_s_1_m2)) * 0.005
        assert turn == pytest.approx(now.w_rad_s, abs=resolved + 1e-2)
    end = trajectory.sample(trajectory.duration_s + 1.0)
    assert (end.x_m, end.y_m, end.v_m_s) == pytest.approx((2.0, 2.0, 0.0))


def test_a_path_file_is_a_trajectory(tmp_path):
    file = tmp_path / 'plan.csv'
    file.write_text('# from a planner\nx,y\n0,0\n2,0\n2,2\n')
    trajectory = make_trajectory(f'path:{file}')
    assert trajectory.duration_s == pytest.approx(
        timed_path(read_waypoints(str(file)), ROBOT, MOTOR).duration_s)
    heavier = make_trajectory(f'path:{file}',
                              robot=RobotParams(mass_kg=20.0, inertia_kg_m2=10.0))
    assert heavier.duration_s > trajectory.duration_s        # timed to the model given


@pytest.mark.parametrize('text, message', [
    ('', 'empty'), ('t,x,y\n', 'header'), ('x,y\n0,0\n', 'at least 2'),
    ('x,y\n0,0\n1,oops\n', ':3: not a number'), ('x,y\n0,0\n1,inf\n', 'finite'),
    ('x,y\n0,0\n1,0\n0,0\n', 'back on itself'),
])
def test_bad_path_files_name_the_problem(tmp_path, text, message):
    file = tmp_path / 'bad.csv'
    file.write_text(text)
    with pytest.raises(TrajectoryError, match=message):
        make_trajectory(f'path:{file}')


def test_a_missing_path_file_is_named(tmp_path):
    with pytest.raises(TrajectoryError, match='cannot read path file'):
        make_trajectory(f'path:{tmp_path}/none.csv')


def test_the_benchmarks_path_table_is_what_its_command_gives():
    """Recompute docs/BENCHMARKS.md's path table (bench/bench_path.py at its full size)."""
    from bench import bench_path
    from conftest import REPO
    text = (REPO / 'docs' / 'BENCHMARKS.md').read_text()
    section = text.split('## Paths timed to the motors', 1)[1].split('\n## ', 1)[0]
    documented = [line for line in section.splitlines() if line.startswith('|')]
    assert documented == bench_path.table(bench_path.measure(sorted(PATHS), 300)).splitlines()
