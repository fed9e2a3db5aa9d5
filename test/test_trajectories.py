"""Reference trajectories: derivatives, shapes, and CSV input."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from wmr_control.core.robot import wrap_angle
from wmr_control.core.trajectories import Circle, CsvWaypoints, FigureEight, Square
from wmr_control.core.trajectory_catalog import make_trajectory
from wmr_control.errors import TrajectoryError

WAYPOINTS = [(0.0, 0.0, 0.0), (4.0, 1.0, 0.5), (9.0, 1.5, 2.0), (15.0, 0.0, 2.5),
             (20.0, -1.0, 1.0)]


def _trajectories():
    return [Square(), FigureEight(), FigureEight(time_scale=2.5), Circle(radius_m=0.7),
            CsvWaypoints(WAYPOINTS)]


@pytest.mark.parametrize('trajectory', _trajectories(), ids=lambda t: type(t).__name__)
def test_derivatives_agree_with_finite_differences(trajectory, rng):
    h = 1e-5
    times = rng.uniform(0.01, trajectory.duration_s - 0.01, 60)
    for t in times:
        before, now, after = (trajectory.sample(t + d) for d in (-h, 0.0, h))
        # Pose rates against the unicycle model driven by (v_r, w_r).
        assert (after.x_m - before.x_m) / (2 * h) == pytest.approx(
            now.v_m_s * math.cos(now.theta_rad), abs=1e-6)
        assert (after.y_m - before.y_m) / (2 * h) == pytest.approx(
            now.v_m_s * math.sin(now.theta_rad), abs=1e-6)
        assert wrap_angle(after.theta_rad - before.theta_rad) / (2 * h) == pytest.approx(
            now.w_rad_s, abs=1e-5)
        assert (after.v_m_s - before.v_m_s) / (2 * h) == pytest.approx(now.v_dot_m_s2,
                                                                       abs=1e-5)
        assert (after.w_rad_s - before.w_rad_s) / (2 * h) == pytest.approx(
            now.w_dot_rad_s2, abs=1e-4)


def test_square_visits_its_corners_and_turns_in_place():
    square = Square()
    assert square.duration_s == 200.0
    corners = [(0, 0), (1.8, 0), (1.8, 1.8), (0, 1.8), (0, 0)]
    for leg, corner in enumerate(corners):
        sample = square.sample(50.0 * leg)
        assert_allclose((sample.x_m, sample.y_m), corner, atol=1e-12)
    turning = square.sample(45.0)
    assert turning.v_m_s == 0.0 and turning.w_rad_s > 0.0
    assert turning.theta_rad == pytest.approx(math.pi / 4)
    assert square.sample(70.0).theta_rad == pytest.approx(math.pi / 2)


def test_figure_eight_speed_range_is_what_the_notes_say():
    speeds = [FigureEight().sample(t).v_m_s for t in np.linspace(0, 40 * math.pi, 5001)]
    assert min(speeds) == pytest.approx(0.035, abs=0.002)
    assert max(speeds) == pytest.approx(0.206, abs=0.002)


def test_figure_eight_time_scale_stretches_time():
    slow, fast = FigureEight(time_scale=2.0), FigureEight()
    assert slow.duration_s == pytest.approx(2 * fast.duration_s)
    assert slow.sample(30.0).pose == pytest.approx(fast.sample(15.0).pose)
    assert slow.sample(30.0).v_m_s == pytest.approx(fast.sample(15.0).v_m_s / 2)


def test_csv_waypoints_pass_through_every_waypoint(tmp_path):
    path = tmp_path / 'path.csv'
    path.write_text('# a test path\nt,x,y\n' + '\n'.join(
        f'{t},{x},{y}' for t, x, y in WAYPOINTS) + '\n')
    trajectory = make_trajectory(f'csv:{path}')
    assert trajectory.duration_s == 20.0
    for t, x, y in WAYPOINTS:
        assert_allclose(trajectory.sample(t).pose[:2], (x, y), atol=1e-12)
    end = trajectory.sample(25.0)
    assert (end.x_m, end.y_m, end.v_m_s) == pytest.approx((-1.0, 1.0, 0.0))


@pytest.mark.parametrize('text, message', [
    ('', 'empty'),
    ('# only a comment\n', 'empty'),
    ('x,y,t\n0,0,0\n', 'header'),
    ('t,x,y\n0,0,0\n', 'at least 2'),
    ('t,x,y\n0,0,0\n1,2\n', ':3: expected 3 values'),
    ('t,x,y\n0,0,0\n1,two,3\n', ':3: not a number'),
    ('t,x,y\n0,0,0\n1,nan,3\n', ':3: values must be finite'),
    ('t,x,y\n0,0,0\n2,1,1\n2,2,2\n', 'waypoint 3 has t = 2.0'),
])
def test_bad_csv_files_are_refused_with_the_place(tmp_path, text, message):
    path = tmp_path / 'bad.csv'
    path.write_text(text)
    with pytest.raises(TrajectoryError, match=message):
        CsvWaypoints.from_csv(str(path))


def test_missing_csv_and_unknown_names_are_clear(tmp_path):
    with pytest.raises(TrajectoryError, match='cannot read waypoint file'):
        make_trajectory(f'csv:{tmp_path}/none.csv')
    with pytest.raises(TrajectoryError, match='unknown trajectory .spiral.; choose one of'):
        make_trajectory('spiral')


def test_excitation_stays_forward_small_and_consistent():
    from wmr_control.core.trajectories import Excitation
    excitation = make_trajectory('excitation')
    assert isinstance(excitation, Excitation) and excitation.duration_s == 60.0
    samples = [excitation.sample(t) for t in np.linspace(0.0, 60.0, 3001)]
    assert min(s.v_m_s for s in samples) > 0.0          # Kanayama needs v_r > 0
    assert min(s.w_rad_s for s in samples) < 0.0 < max(s.w_rad_s for s in samples)
    assert max(math.hypot(s.x_m, s.y_m) for s in samples) < 1.5
    h = 1e-5
    for t in np.linspace(1.0, 59.0, 40):
        before, now, after = (excitation.sample(t + d) for d in (-h, 0.0, h))
        assert (after.v_m_s - before.v_m_s) / (2 * h) == pytest.approx(now.v_dot_m_s2, abs=1e-5)
        w_slope = (after.w_rad_s - before.w_rad_s) / (2 * h)
        assert w_slope == pytest.approx(now.w_dot_rad_s2, abs=1e-5)
    for t in np.linspace(1.0, 59.0, 40):  # the pose is integrated on a 1 ms grid
        before, after = excitation.sample(t - 0.01), excitation.sample(t + 0.01)
        now = excitation.sample(t)
        assert (after.x_m - before.x_m) / 0.02 == pytest.approx(
            now.v_m_s * math.cos(now.theta_rad), abs=2e-3)
        assert (after.y_m - before.y_m) / 0.02 == pytest.approx(
            now.v_m_s * math.sin(now.theta_rad), abs=2e-3)


def test_excitation_keeps_inside_the_floor_area_and_the_motor_limits():
    from wmr_control.core.motor import MotorParams
    from wmr_control.core.robot import body_to_wheels, RobotParams
    from wmr_control.core.trajectories import Excitation
    from wmr_sim.closed_loop import LoopConfig, simulate
    with pytest.raises(TrajectoryError, match='beyond floor_radius_m = 0.3'):
        Excitation(floor_radius_m=0.3)
    excitation = Excitation()
    top_speed = MotorParams().no_load_speed_rad_s
    for t in np.linspace(0.0, 60.0, 3001):
        sample = excitation.sample(t)
        wheels = body_to_wheels(RobotParams(), sample.v_m_s, sample.w_rad_s)
        assert max(abs(speed) for speed in wheels) < 0.9 * top_speed
    log = simulate(excitation, LoopConfig(config='c', settle_time_s=5.0))
    late = log.column('t') > 1.0
    assert not log.column('saturated')[late].any()  # within the torque the motors have


@pytest.mark.parametrize('spec', ['square', 'figure8', 'circle', 'csv'])
def test_a_duration_is_honoured_by_every_trajectory(tmp_path, spec):
    if spec == 'csv':
        path = tmp_path / 'points.csv'
        path.write_text('t,x,y\n0,0,0\n10,1,0\n20,1,1\n40,0,1\n')
        spec = f'csv:{path}'
    short = make_trajectory(spec, duration_s=7.5)
    assert short.duration_s == 7.5
    whole = make_trajectory(spec)
    assert short.sample(3.0) == whole.sample(3.0)
    assert short.default_start_pose == whole.default_start_pose


def test_a_csv_path_that_starts_on_a_bend_keeps_its_curvature_at_the_ends():
    # A circle's arc, 10 waypoints per second: w_r = 0.2 rad/s from the very first point
    # (a natural spline would force w_r(0) = 0).
    rows = [(t, math.sin(0.2 * t), 1.0 - math.cos(0.2 * t)) for t in np.arange(0.0, 10.01, 0.1)]
    arc = CsvWaypoints(rows)
    for t in (0.0, 5.0, 10.0):
        assert arc.sample(t).w_rad_s == pytest.approx(0.2, rel=1e-3), t
        assert arc.sample(t).v_m_s == pytest.approx(0.2, rel=1e-3), t
