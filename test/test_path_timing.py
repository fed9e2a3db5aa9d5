"""A planner's untimed path made into the fastest trajectory the motors follow.

Checked against an independent method (dynamic programming over a grid of arc length and
speed, the global minimum-time search under the same limits: bench/bench_path.py's, with
its paths), and in the closed loop.
"""

import itertools
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from bench.bench_path import (backing_into_a_bay, optimal_time_by_dynamic_programming, PATHS,
                              TEN_METRES)
from wmr_control.core.computed_torque import ComputedTorqueController, DynamicGains
from wmr_control.core.motor import MotorParams
from wmr_control.core.path_timing import (constant_speed, MAX_ACCEL_M_S2, plan_pieces,
                                          read_waypoints, SmoothPath, time_optimal,
                                          timed_path, timed_plan, TimedPath, TimedPlan,
                                          TimingModel, turn_time_s, turned_around)
from wmr_control.core.robot import RobotParams
from wmr_control.core.shaping import MotorEnvelope
from wmr_control.core.trajectories import Backward, TurnInPlace
from wmr_control.core.trajectory_catalog import make_trajectory
from wmr_control.errors import InvalidParameterError, TrajectoryError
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


@pytest.mark.parametrize('backing', [False, True], ids=['forward', 'backing'])
@pytest.mark.parametrize('robot, motor, margin', [
    (ROBOT, MOTOR, 0.25),
    (RobotParams(mass_kg=14.0, com_offset_m=0.08, coulomb_friction_N_m=0.05),
     MotorParams(battery_voltage_V=9.0), 0.1)])
def test_the_acceleration_bounds_are_where_the_computed_torque_leaves_the_envelope(
        robot, motor, margin, backing):
    # bounds() is the controller's model unrolled: at a_min and a_max the controller's own
    # torques reach the edge of what the motors give (MotorEnvelope), within it between
    # (the motors alone: no grip limit). Backing, the path is timed on turned_around(robot)
    # while the true robot drives at body speed -v, the heading turning as the path does.
    model = TimingModel(turned_around(robot) if backing else robot, motor, margin,
                        max_accel_m_s2=0.0)
    forward_model = TimingModel(robot, motor, margin, max_accel_m_s2=0.0)
    controller = ComputedTorqueController(robot, motor, DynamicGains())
    envelope = MotorEnvelope(robot, motor, margin)
    rng = np.random.default_rng(20261218)
    sense = -1.0 if backing else 1.0

    def fits(kappa, kappa_s, speed, a):
        v, w = sense * speed, kappa * speed
        torques = controller.torques(v, w, sense * a, kappa * a + kappa_s * speed * speed, v, w)
        excess = -math.inf    # how far the worse wheel is outside (< 0: inside)
        wheels = ((v + robot.half_track_m * w) / robot.wheel_radius_m,
                  (v - robot.half_track_m * w) / robot.wheel_radius_m)
        for torque, wheel_speed in zip(torques, wheels):
            low, high = envelope.torque_range_N_m(wheel_speed)
            excess = max(excess, low - torque, torque - high)
        return excess

    feasible = differs = 0
    for _ in range(400):
        kappa, kappa_s = rng.uniform(-4.0, 4.0), rng.uniform(-20.0, 20.0)
        v = rng.uniform(0.0, 1.0)
        low, high = model.bounds(kappa, kappa_s, v)
        if low > high:
            continue
        feasible += 1
        assert abs(fits(kappa, kappa_s, v, low)) < 1e-9
        assert abs(fits(kappa, kappa_s, v, high)) < 1e-9
        assert fits(kappa, kappa_s, v, 0.5 * (low + high)) < 0.0
        assert fits(kappa, kappa_s, v, low - 1e-3) > 0.0 < fits(kappa, kappa_s, v, high + 1e-3)
        differs += forward_model.bounds(kappa, kappa_s, v) != pytest.approx((low, high))
    assert feasible > 100
    assert differs > 50 if backing else differs == 0   # the forward robot's would not do


def test_a_reversing_plan_is_cut_at_its_cusp_and_backed_where_its_headings_say():
    pieces = plan_pieces(backing_into_a_bay())
    assert [piece.backing for piece in pieces] == [False, True]
    assert pieces[0].points[-1] == pieces[1].points[0] == (1.5, 0.0)
    # Headings that turn with the travel: no cusp's signature, refused.
    along = [(x, y, heading + math.pi) if k > 30 else (x, y, heading)
             for k, (x, y, heading) in enumerate(backing_into_a_bay())]
    with pytest.raises(TrajectoryError, match=r'pose 31 \(1.500, 0.000\) turns the path'):
        plan_pieces(along)
    # Without a cusp a plan is driven forward, whatever its headings say.
    west = [(-0.1 * k, 0.0, 0.0) for k in range(20)]
    assert [piece.backing for piece in plan_pieces(west)] == [False]
    assert timed_plan(west, ROBOT, MOTOR).sample(1.0).v_m_s > 0
    # Without headings no cusp is guessed: the bay is one piece, its turn back refused.
    unknown = [(x, y, math.nan) for x, y, _ in backing_into_a_bay()]
    assert [piece.backing for piece in plan_pieces(unknown)] == [False]
    with pytest.raises(TrajectoryError, match='back on itself'):
        timed_plan([(0, 0, math.nan), (1, 0, math.nan), (0, 0, math.nan)], ROBOT, MOTOR)


def test_a_path_file_with_headings_is_a_plan_that_may_reverse(tmp_path):
    file = tmp_path / 'bay.csv'
    rows = ''.join(f'{x!r},{y!r},{theta!r}\n' for x, y, theta in backing_into_a_bay())
    file.write_text('x,y,theta\n' + rows)
    trajectory = make_trajectory(f'path:{file}')
    expected = timed_plan(backing_into_a_bay(), ROBOT, MOTOR)
    assert isinstance(trajectory, TimedPlan)
    assert trajectory.duration_s == pytest.approx(expected.duration_s, rel=1e-12)
    assert trajectory.sample(trajectory.duration_s - 1.0).v_m_s < 0
    file.write_text('x,y,heading\n0,0,0\n1,0,0\n')
    with pytest.raises(TrajectoryError, match='expected the header "x,y" or "x,y,theta"'):
        make_trajectory(f'path:{file}')


@pytest.mark.parametrize('measurement', ['truth', 'encoders'])
def test_a_reversing_plan_is_tracked_within_a_millimetre_without_saturating(measurement):
    plan = timed_plan(backing_into_a_bay(), ROBOT, MOTOR)
    assert isinstance(plan, TimedPlan)
    cusp_s = plan.starts_s[1]
    at_cusp = plan.sample(cusp_s)
    assert (at_cusp.x_m, at_cusp.y_m, at_cusp.v_m_s) == pytest.approx((1.5, 0.0, 0.0),
                                                                      abs=1e-9)
    times = np.linspace(0.0, plan.duration_s, 2001)
    samples = [plan.sample(t) for t in times]
    speeds = np.array([sample.v_m_s for sample in samples])
    assert np.all(speeds[times < cusp_s] >= 0) and np.all(speeds[times > cusp_s] <= 0)
    assert speeds.min() < -0.3 and speeds.max() > 0.3
    # The heading never steps: at the cusp the robot turns on the spot by what rounding
    # the arc's start moved it (0.08 rad), and at the bay by what rounding the arc's end
    # took (an end keeps its heading where no corner is near, and an arc is one): it ends
    # facing +y, the last pose's heading.
    headings = np.unwrap([sample.theta_rad for sample in samples])
    assert np.max(np.abs(np.diff(headings))) < 0.01
    assert [type(piece) for piece in plan.pieces] == [TimedPath, TurnInPlace, Backward,
                                                      TurnInPlace]
    assert headings[-1] == pytest.approx(0.5 * math.pi, abs=1e-9)
    log = simulate(plan, LoopConfig(config='c', duration_s=plan.duration_s + 1.0,
                                    settle_time_s=1.0, measurement=measurement))
    errors = np.hypot(log.column('e_x'), log.column('e_y'))
    assert math.sqrt(np.mean(errors ** 2)) <= 1e-3
    assert not np.any(log.column('saturated'))


@pytest.mark.parametrize('goal_rad', [0.5 * math.pi, -2.5, math.nan])
def test_a_plan_ends_facing_its_goals_heading_turned_on_the_spot(goal_rad):
    """A NavFn kind of plan: no headings on the way, the goal's in the last pose (or none)."""
    way = [(0.0, 0.0, math.nan), (1.0, 0.0, math.nan), (1.0, 1.0, math.nan)]
    plan = timed_plan(way + [(2.0, 1.0, goal_rad)], ROBOT, MOTOR)
    along = timed_path([pose[:2] for pose in way] + [(2.0, 1.0)], ROBOT, MOTOR)
    if math.isnan(goal_rad):                                 # none: where the path leads
        assert isinstance(plan, TimedPath) and plan.duration_s == along.duration_s
        return
    turn = plan.pieces[-1]
    assert [type(piece) for piece in plan.pieces] == [TimedPath, TurnInPlace]
    assert plan.pieces[0].duration_s == along.duration_s
    assert turn.duration_s == pytest.approx(turn_time_s(ROBOT, MOTOR, abs(goal_rad),
                                                        MAX_ACCEL_M_S2))
    times = np.linspace(0.0, plan.duration_s + 0.5, 1001)
    samples = [plan.sample(t) for t in times]
    at_goal = [sample for sample, t in zip(samples, times) if t >= plan.starts_s[-2]]
    assert all((sample.x_m, sample.y_m, sample.v_m_s) == pytest.approx((2.0, 1.0, 0.0),
                                                                       abs=1e-9)
               for sample in at_goal)                        # on the spot, at rest
    assert samples[-1].theta_rad == pytest.approx(goal_rad, abs=1e-9)
    assert samples[-1].w_rad_s == 0.0
    log = simulate(plan, LoopConfig(config='c', duration_s=plan.duration_s + 1.0,
                                    settle_time_s=1.0))
    # Kanayama's heading feedback is scaled by v_r, none at rest: a turn on the spot is its
    # feedforward through the velocity loop (0.001 degrees short here; 0.3 when the long
    # turn was timed to the grip alone and saturated).
    assert log.column('theta')[-1] == pytest.approx(goal_rad, abs=1e-3)
    assert not np.any(log.column('saturated'))


def test_a_plan_for_a_robot_at_rest_facing_elsewhere_turns_to_it_first():
    way = [(0.0, 0.0, math.nan), (1.0, 0.0, math.nan), (1.0, 1.0, math.nan)]
    plan = timed_plan(way, ROBOT, MOTOR, start_heading_rad=-2.0)
    assert [type(piece) for piece in plan.pieces] == [TurnInPlace, TimedPath]
    begin = plan.sample(0.0)
    assert (begin.x_m, begin.y_m, begin.theta_rad, begin.v_m_s, begin.w_rad_s) == \
        pytest.approx((0.0, 0.0, -2.0, 0.0, 0.0), abs=1e-12)
    assert plan.sample(plan.starts_s[1]).theta_rad == pytest.approx(0.0, abs=1e-9)
    headings = np.unwrap([plan.sample(t).theta_rad
                          for t in np.linspace(0.0, plan.duration_s, 2001)])
    assert np.max(np.abs(np.diff(headings))) < 0.01                    # no step
    # Facing its way already: what timed_path gives.
    assert isinstance(timed_plan(way, ROBOT, MOTOR, start_heading_rad=0.0), TimedPath)
    with pytest.raises(InvalidParameterError, match='a start heading is for a robot at rest'):
        timed_plan(way, ROBOT, MOTOR, v_start_m_s=0.2, start_heading_rad=0.0)


@pytest.mark.parametrize('grip', [MAX_ACCEL_M_S2, 1.0])
def test_no_wheel_contact_accelerates_beyond_the_grip(grip):
    # Along the path and across it, each wheel's ground contact, sampled as the
    # controllers read the reference (a wheel's speed v +- L w, its rate and v w).
    trajectory = timed_path(PATHS['hidden'], ROBOT, MOTOR, max_accel_m_s2=grip)
    samples = [trajectory.sample(t) for t in np.arange(0.0, trajectory.duration_s, 0.002)]
    half_track = ROBOT.half_track_m
    for sense in (1.0, -1.0):
        along = [s.v_dot_m_s2 + sense * half_track * s.w_dot_rad_s2 for s in samples]
        across = [s.w_rad_s * (s.v_m_s + sense * half_track * s.w_rad_s) for s in samples]
        # Held at the path's samples (2 cm apart); between them kappa and dkappa/ds are
        # interpolated under one acceleration, which may pass it by a hair.
        assert max(np.abs(along)) <= grip * 1.001
        assert max(np.abs(across)) <= grip * 1.001
    # It binds (a looser grip would make the robot faster), at the cost of a few percent.
    free = timed_path(PATHS['hidden'], ROBOT, MOTOR, max_accel_m_s2=0.0)
    assert max(abs(s.v_dot_m_s2) for s in samples) == pytest.approx(grip, rel=1e-3)
    assert free.duration_s < trajectory.duration_s


def whole_passes(path, model, v_start=0.0, max_v=0.0):
    """time_optimal as first written: both passes over the whole path at every repair."""
    cap = max_v or 10.0
    kappa, kappa_s, step = path.kappa_1_m, path.kappa_s_1_m2, np.diff(path.s_m)
    limit = np.array([min(model.max_speed(k, ks, cap), cap) for k, ks in zip(kappa, kappa_s)])
    for _ in range(200):
        forward = [min(v_start, limit[0])]
        for k in range(len(step)):
            a_start = model.bounds(kappa[k], kappa_s[k], forward[k])[1]
            predicted = math.sqrt(forward[k] ** 2 + 2 * max(a_start, 0) * step[k])
            a_end = model.bounds(kappa[k + 1], kappa_s[k + 1], min(predicted, limit[k + 1]))[1]
            reach = forward[k] ** 2 + 2 * max(min(a_start, a_end), 0) * step[k]
            forward.append(min(math.sqrt(reach), limit[k + 1]))
        v = [0.0] * len(forward)
        for k in range(len(step) - 1, -1, -1):
            a_end = model.bounds(kappa[k + 1], kappa_s[k + 1], v[k + 1])[0]
            predicted = math.sqrt(v[k + 1] ** 2 - 2 * min(a_end, 0) * step[k])
            a_start = model.bounds(kappa[k], kappa_s[k], min(predicted, forward[k]))[0]
            reach = v[k + 1] ** 2 - 2 * min(max(a_start, a_end), 0) * step[k]
            v[k] = min(math.sqrt(reach), forward[k])
        v = np.array(v)
        accel = (v[1:] ** 2 - v[:-1] ** 2) / (2 * step)
        failing = set()
        for k, a in enumerate(accel):
            for end in (k, k + 1):
                low, high = model.bounds(kappa[end], kappa_s[end], v[end])
                if not low - 1e-6 <= a <= high + 1e-6:
                    failing.update((k, k + 1))
        if not failing:
            return v
        failing = sorted(failing)
        limit[failing] = 0.98 * np.minimum(limit[failing], v[failing])
    raise AssertionError('no profile')


@pytest.mark.parametrize('waypoints, v_start, max_v', [
    (PATHS['hidden'], 0.0, 0.0),
    ([(0, 0), (1, 0.3), (2, -0.3), (3, 0.3), (3.5, 1.5)], 0.4, 0.0),
    ([(0, 0), (1.5, 0), (1.5, 1.0), (0.5, 1.6)], 0.3, 0.6),
    ([(0, 0), (0.6, 0.0), (0.6, 0.5)], 0.0, 0.0)])
def test_repairs_redone_where_they_change_give_the_profile_of_whole_passes(waypoints, v_start,
                                                                           max_v):
    path = SmoothPath.from_waypoints(waypoints, corner_m=0.3)
    model = TimingModel(RobotParams(mass_kg=12.0), MOTOR, 0.15)
    profile = time_optimal(path, model, v_start, max_v)
    assert_allclose(profile.v_m_s, whole_passes(path, model, v_start, max_v), rtol=0,
                    atol=1e-12)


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
    lines = section.splitlines()
    first = next(k for k, line in enumerate(lines) if line.startswith('|'))
    documented = list(itertools.takewhile(lambda line: line.startswith('|'), lines[first:]))
    assert documented == bench_path.table(bench_path.measure(sorted(PATHS), 300)).splitlines()


def test_the_benchmarks_reversing_plan_line_is_what_its_command_gives():
    """docs/BENCHMARKS.md's line for the plan that reverses is bench_path's, as it prints it."""
    from bench import bench_path
    from conftest import REPO
    text = (REPO / 'docs' / 'BENCHMARKS.md').read_text()
    documented = text.split('<!-- bench_path: reversing plan -->\n', 1)[1].splitlines()[0]
    assert documented.strip() == bench_path.reversing_plan_line()
