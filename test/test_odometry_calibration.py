"""Odometry calibration (issue 21): UMBmark's squares, the fitted geometry, the true pose.

Pure tests, then calibrate through the firmware in simavr with the ends typed at its prompt.
"""

import contextlib
import functools
import json
import math
from pathlib import Path
import re
import subprocess
import sys
import threading
import time

import numpy as np
from numpy.testing import assert_allclose
import pytest
import yaml

from calibration_helpers import assert_calibration_meets_issue_21
from firmware_helpers import build, Harness, motion_capture, REPO, write_robot
from wmr_control.core.motor import MotorParams
from wmr_control.core.odometry import EncoderOdometry
from wmr_control.core.odometry_calibration import (end_in_start_frame, fit_geometry,
                                                   OdometryRun, replay, umbmark_error_m)
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import FigureEight, UmbmarkSquare
from wmr_control.core.trajectory_catalog import make_trajectory
from wmr_control.errors import InvalidParameterError, TrajectoryError
from wmr_sim.closed_loop import LoopConfig, simulate
from wmr_sim.plant import EncoderParams, TrueGeometry

# Issue 21's hidden robot: a 0.5 % wheel diameter mismatch and a 2 % track error.
HIDDEN = TrueGeometry(right_wheel_radius_m=0.05 * 1.0025, left_wheel_radius_m=0.05 * 0.9975,
                      half_track_m=0.5 * 1.02)
TRUE_RATIO = 1.0025 / 0.9975
NOMINAL = RobotParams()
COUNTS = 3200


@pytest.mark.parametrize('ratio', [1.0, 1.004])
def test_replay_is_what_the_odometry_computes(rng, ratio):
    robot = RobotParams(wheel_diameter_ratio=ratio, half_track_m=0.23)
    counts = np.cumsum(rng.integers(-40, 60, (500, 2)), axis=0)
    odometry = EncoderOdometry(robot, COUNTS, (0.3, -0.2, 0.4))
    odometry.reset((0.3, -0.2, 0.4), tuple(counts[0]))
    for row in counts[1:]:
        odometry.update(tuple(row), 0.01)
    end = replay(counts, COUNTS, robot, (0.3, -0.2, 0.4))
    assert_allclose(end[:2], odometry.pose[:2], atol=1e-12)
    assert math.remainder(end[2] - odometry.pose[2], 2 * math.pi) == pytest.approx(0, abs=1e-12)


def test_a_calibrated_odometry_counts_each_wheel_by_its_own_radius():
    # Wheels of the ratio the robot's parameters state: then the odometry is the truth.
    from wmr_sim.plant import Plant, PlantParams
    robot = RobotParams(wheel_diameter_ratio=TRUE_RATIO, half_track_m=0.51)
    assert (robot.right_wheel_radius_m + robot.left_wheel_radius_m) / 2 == pytest.approx(0.05)
    assert robot.right_wheel_radius_m / robot.left_wheel_radius_m == pytest.approx(TRUE_RATIO)
    for believed, tolerance in ((robot, 0.002), (NOMINAL, None)):
        plant = Plant(PlantParams(robot, truth=HIDDEN))
        odometry = EncoderOdometry(believed, COUNTS)
        odometry.reset(plant.pose_p, plant.encoder_ticks())
        for k in range(1000):
            plant.step(0.01, 0.5, 0.3 + 0.2 * math.sin(k / 80))
            odometry.update(plant.encoder_ticks(), 0.01)
        miss = math.dist(odometry.pose[:2], plant.pose_p[:2])
        if tolerance is not None:
            assert miss < tolerance
        else:
            assert miss > 0.01         # the nominal odometry: 25 mm off in 10 s


def test_umbmarks_squares_close_and_one_is_the_others_mirror():
    clockwise, counter = make_trajectory('umbmark_cw:2.0'), make_trajectory('umbmark_ccw:2.0')
    assert isinstance(clockwise, UmbmarkSquare) and clockwise.clockwise
    assert clockwise.duration_s == counter.duration_s
    for t in np.linspace(0.0, clockwise.duration_s, 97):
        a, b = clockwise.sample(t), counter.sample(t)
        mirrored = (b.x_m, -b.y_m, b.v_m_s, -b.w_rad_s)
        assert (a.x_m, a.y_m, a.v_m_s, a.w_rad_s) == pytest.approx(mirrored, abs=1e-12)
    assert counter.sample(13.0).pose == pytest.approx((2.0, 0.0, math.pi / 2))
    assert clockwise.sample(clockwise.duration_s).pose == pytest.approx((0.0, 0.0, 0.0),
                                                                        abs=1e-12)
    for bad in ('umbmark_cw:', 'umbmark_cw:two', 'umbmark_ccw:-1', 'umbmark_ccw:nan'):
        with pytest.raises(TrajectoryError, match='umbmark'):
            make_trajectory(bad)


def _squares(robot, runs_per_direction=2):
    """Drive UMBmark's 2 m squares on the hidden robot; give runs and their end errors."""
    runs, errors = [], {True: [], False: []}
    for clockwise in (True, False):
        for seed in range(runs_per_direction):
            loop = LoopConfig(config='c', measurement='encoders', robot=robot, truth=HIDDEN,
                              encoder=EncoderParams(COUNTS, 0.001), seed=seed)
            log = simulate(UmbmarkSquare(2.0, clockwise), loop)
            end = (float(log.column('x')[-1]), float(log.column('y')[-1]))     # the truth
            believed = replay(log.encoder_ticks, COUNTS, robot, (0.0, 0.0, 0.0))
            errors[clockwise].append((end[0] - believed[0], end[1] - believed[1]))
            runs.append((log.encoder_ticks, end))
    return runs, umbmark_error_m(errors[True], errors[False])


def _figure_eight_true_rms_m(robot):
    loop = LoopConfig(config='c', measurement='encoders', robot=robot, truth=HIDDEN,
                      duration_s=40.0)
    log = simulate(FigureEight(), loop)
    error = np.hypot(log.column('e_x'), log.column('e_y'))[2000:]      # the last 20 s
    return float(np.sqrt(np.mean(error ** 2)))


@pytest.mark.parametrize('tape_m', [0.0, 0.001], ids=['exact ends', 'ends to 1 mm'])
def test_umbmark_calibration_cuts_the_systematic_error_and_the_true_tracking_error(tape_m):
    runs, before = _squares(NOMINAL)
    assert before > 0.1                       # 0.23 m off after 8 m on the hidden robot

    def measured(end):
        return tuple(round(value / tape_m) * tape_m for value in end) if tape_m else end
    fit = fit_geometry([OdometryRun(ticks, (0.0, 0.0, 0.0), measured(end))
                        for ticks, end in runs], COUNTS, NOMINAL,
                       measurement_std_m=tape_m / math.sqrt(12.0))
    # The truth within the stated 95 % intervals.
    assert abs(fit.wheel_diameter_ratio - TRUE_RATIO) <= fit.ratio_interval
    assert abs(fit.half_track_m - HIDDEN.half_track_m) <= fit.half_track_interval_m
    calibrated = fit.robot(NOMINAL)
    _, after = _squares(calibrated)
    # Issue 21's targets: UMBmark's error at least 10-fold down (5-fold with a tape).
    assert before / after >= (5.0 if tape_m else 10.0)
    # On the figure-eight the true pose's RMS error at least 5-fold down, and within 2 mm
    # of what the odometry reports (the controller follows its odometry to a fraction of a
    # millimetre: test_plant.py).
    rms_before, rms_after = _figure_eight_true_rms_m(NOMINAL), _figure_eight_true_rms_m(
        calibrated)
    assert rms_before / rms_after >= 5.0
    assert rms_after < 0.002


def test_odometry_calibration_needs_two_runs_and_a_sane_measurement():
    counts = np.array([[0, 0], [100, 100]])
    with pytest.raises(InvalidParameterError, match='at least 2 runs'):
        fit_geometry([OdometryRun(counts, (0.0, 0.0, 0.0), (0.0, 0.0))], COUNTS, NOMINAL)
    with pytest.raises(InvalidParameterError, match='measurement_std_m'):
        fit_geometry([OdometryRun(counts, (0.0, 0.0, 0.0), (0.0, 0.0))] * 2, COUNTS, NOMINAL,
                     measurement_std_m=-1.0)
    with pytest.raises(InvalidParameterError, match=r'\(N >= 2, 2\)'):
        replay(np.zeros((5, 3)), COUNTS, NOMINAL, (0.0, 0.0, 0.0))


def test_a_tape_measured_end_is_read_in_mm_and_bad_lines_are_named():
    import io
    from wmr_control.cli.calibrate_odometry import ask_end_position, wait_for_placement
    shown = io.StringIO()
    assert ask_end_position('square cw 1/2', io.StringIO('-12 31.5\n'), shown) == \
        pytest.approx((-0.012, 0.0315))
    assert 'in mm' in shown.getvalue() and 'square cw 1/2' in shown.getvalue()
    assert ask_end_position('run', io.StringIO('4, -7\n'), io.StringIO()) == \
        pytest.approx((0.004, -0.007))
    for line, named in (('', 'none came'), ('12\n', 'two numbers'), ('a b\n', 'two numbers'),
                        ('1e9 0\n', 'within 10 m')):
        with pytest.raises(InvalidParameterError, match=named):
            ask_end_position('run', io.StringIO(line), io.StringIO())
    wait_for_placement('run', io.StringIO('\n'), io.StringIO())
    with pytest.raises(InvalidParameterError, match='stdin ended'):
        wait_for_placement('run', io.StringIO(''), io.StringIO())


def _lagging_robot(lag_s, hunt_counts, recorded):
    """Give a stand-in for the tracker and its bag: wheels that stop ``lag_s`` after a square.

    Counts at 100 Hz for as long as the tracker is asked to run (``duration``), both wheels
    turning 400 counts/s until the square's end plus ``lag_s``, then standing, hunting
    ``hunt_counts`` either way at 2 Hz (a controller holding the robot at rest). Each run's
    arguments go to ``recorded``.
    """
    def run_tracker(arguments, label):
        recorded.append(arguments)

    def read_telemetry(bag):
        duration = float(next(argument for argument in recorded[-1]
                              if argument.startswith('duration:=')).split(':=')[1])
        times = np.arange(0.0, duration + 1e-9, 0.01)
        stop = UmbmarkSquare(0.5).duration_s + lag_s
        turning = np.minimum(times, stop) * 400.0 + np.where(
            times > stop, hunt_counts * np.sin(2.0 * math.pi * 2.0 * (times - stop)), 0.0)
        return times, np.round(np.column_stack([turning, turning])), None, COUNTS
    return run_tracker, read_telemetry


@pytest.mark.parametrize('lag_s, hunt_counts, refused', [
    (0.3, 0, False), (1.4, 0, False), (0.3, 8, False), (3.0, 0, True), (1.85, 0, True)])
def test_a_square_is_held_at_rest_and_refused_if_its_wheels_still_turn(
        monkeypatch, lag_s, hunt_counts, refused):
    """Each square runs 2 s past its end; wheels still turning then refuse it, unasked.

    The counts must end where the robot comes to rest, where its end is measured: a robot
    that stops 0.3 s or 1.4 s after the square ends, or hunts 8 counts (0.8 mm) about where
    it stopped, is measured as usual; one whose wheels still travel more than 5 mm in the
    recording's last 0.5 s is refused before anyone is asked to measure it.
    """
    import io
    from wmr_control.cli import calibrate_odometry
    from wmr_control.errors import MeasurementError
    recorded = []
    run_tracker, read_telemetry = _lagging_robot(lag_s, hunt_counts, recorded)
    monkeypatch.setattr(calibrate_odometry, 'read_telemetry', read_telemetry)
    shown = io.StringIO()
    drive = functools.partial(
        calibrate_odometry.drive_squares, run_tracker, ['-p', 'backend:=serial'], 0.5, 1,
        NOMINAL, Path('/nonexistent'), False, 'nominal', io.StringIO('\n0 0\n\n0 0\n'), shown)
    if refused:
        with pytest.raises(MeasurementError, match=(
                r'nominal square cw 1/1: the wheels had not stopped in the last 0.5 s .* '
                r'\(right (\d+\.\d) mm, left \1 mm; at most 5 mm\)')) as refusal:
            drive()
        # What they travelled then: 400 counts/s of 3200 a turn, until they stopped.
        travelled_mm = 400.0 * min(lag_s - 1.5, 0.5) * 2.0 * math.pi * 0.05 / COUNTS * 1e3
        said = re.search(r'right (\d+\.\d) mm', str(refusal.value)).group(1)
        assert float(said) == pytest.approx(travelled_mm, rel=0.05)
        assert 'Where did the robot end' not in shown.getvalue()
    else:
        squares = drive()
        assert len(squares.runs) == 2 and shown.getvalue().count('Where did the robot end') == 2
    assert f'duration:={UmbmarkSquare(0.5).duration_s + 2.0!r}' in recorded[0]


def test_a_recording_too_short_to_show_the_robot_at_rest_is_refused():
    from wmr_control.cli.calibrate_odometry import check_at_rest
    from wmr_control.errors import MeasurementError
    times = np.array([0.0, 0.2, 0.4])
    with pytest.raises(MeasurementError, match='square ccw 1/2: .*its recording is shorter'):
        check_at_rest('square ccw 1/2', Path('bag'), times, np.zeros((3, 2)), COUNTS, NOMINAL)
    check_at_rest('square ccw 1/2', Path('bag'), np.append(times, 0.6), np.zeros((4, 2)),
                  COUNTS, NOMINAL)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_an_end_in_the_start_frame_is_the_same_in_any_frame(seed):
    """What a tape from the start mark gives, from two poses of any frame (a mocap's)."""
    rng = np.random.default_rng(seed)
    along, across = rng.uniform(-0.2, 0.2, 2)
    start = tuple(rng.uniform(-3.0, 3.0, 2)) + (rng.uniform(-math.pi, math.pi),)
    end = (start[0] + math.cos(start[2]) * along - math.sin(start[2]) * across,
           start[1] + math.sin(start[2]) * along + math.cos(start[2]) * across,
           start[2] + 0.1)
    assert_allclose(end_in_start_frame(start, end), (along, across), atol=1e-12)
    assert end_in_start_frame((0.0, 0.0, 0.0), (0.3, -0.1, 2.0)) == (0.3, -0.1)


def _pose_message(msg_type, pose):
    msg = msg_type()
    target = msg.pose.pose if hasattr(msg.pose, 'pose') else msg.pose
    target.position.x, target.position.y = pose[0], pose[1]
    target.orientation.z, target.orientation.w = math.sin(pose[2] / 2), math.cos(pose[2] / 2)
    return msg


@pytest.fixture
def pose_source(ros_domain):
    """Give (set_pose, start): a test node publishing the pose set, every 20 ms, from a thread.

    ``start(msg_type, topic)`` begins publishing that type there; ``set_pose(pose)`` changes
    what is published (None: nothing).
    """
    from ros_helpers import RosHarness
    ros = RosHarness(ros_domain)
    node = ros.node('pose_source')
    current = {'pose': None}
    stop = threading.Event()
    threads = []

    def start(msg_type, topic):
        publisher = node.create_publisher(msg_type, topic, 10)

        def publish():
            while not stop.is_set():
                if current['pose'] is not None:
                    publisher.publish(_pose_message(msg_type, current['pose']))
                stop.wait(0.02)
        threads.append(threading.Thread(target=publish, daemon=True))
        threads[-1].start()
    yield (lambda pose: current.update(pose=pose)), start
    stop.set()
    for thread in threads:
        thread.join(timeout=5)
    ros.close()


@pytest.mark.parametrize('type_name', ['PoseStamped', 'PoseWithCovarianceStamped',
                                       'Odometry'])
def test_an_external_pose_source_gives_the_pose_heard_after_listening(pose_source, ros_domain,
                                                                      type_name):
    from geometry_msgs import msg as geometry
    from nav_msgs.msg import Odometry
    from wmr_control.nodes.pose_listener import ExternalPoses
    set_pose, start = pose_source
    start(Odometry if type_name == 'Odometry' else getattr(geometry, type_name), 'mocap')
    set_pose((1.0, 2.0, 0.5))
    with ExternalPoses('mocap', settle_s=0.3, timeout_s=10.0, domain_id=ros_domain) as poses:
        assert_allclose(poses.take('the start'), (1.0, 2.0, 0.5), atol=1e-9)
        set_pose((1.5, 1.8, -0.2))                 # the robot moved: never the pose before
        assert_allclose(poses.take('the end'), (1.5, 1.8, -0.2), atol=1e-9)
        assert poses.topic == '/mocap'


def test_a_silent_or_broken_pose_source_is_named_before_anything_moves(pose_source,
                                                                       ros_domain):
    from geometry_msgs.msg import PoseStamped
    from wmr_control.errors import MeasurementError
    from wmr_control.nodes.pose_listener import ExternalPoses
    set_pose, start = pose_source
    with ExternalPoses('nobody', settle_s=0.1, timeout_s=0.5, domain_id=ros_domain) as poses:
        with pytest.raises(MeasurementError, match='no pose on /nobody within 0.5 s for the '
                           'start of run 1'):
            poses.take('the start of run 1')
    start(PoseStamped, 'broken')
    set_pose((math.nan, 0.0, 0.0))
    with ExternalPoses('broken', settle_s=0.1, timeout_s=3.0, domain_id=ros_domain) as poses:
        with pytest.raises(MeasurementError, match=r'0 usable so far, [1-9]\d* not finite'):
            poses.take('the start')


@pytest.mark.parametrize('arguments, message', [
    (['--external-pose', 'mocap', '--odometry-only'], "the simulator's truth"),
    (['--external-pose', 'mocap'], "the simulator's truth"),
])
def test_calibrate_refuses_an_external_pose_it_cannot_use(tmp_path, capsys, arguments,
                                                          message):
    from wmr_control.cli import calibrate
    with pytest.raises(SystemExit) as exit_info:
        calibrate.main(['--out', str(tmp_path / 'out')] + arguments)
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert message in error and error.count('\n') == 1
    assert not (tmp_path / 'out').exists()


def _calibrate_through_firmware(tmp_path, domain, ends):
    """Run calibrate through the firmware; give (odometry.json, typed ends, out folder).

    ``ends``: 'typed' (--odometry-only; the harness's true end typed in mm at the prompt,
    rounded to 1 mm, calibrate told 2 mm) or 'mocap' (the whole calibration, --odometry
    then the dynamics; calibrate reads ``--external-pose mocap``, the harness's true pose in
    a frame of its own at 50 Hz, the default 1 mm accuracy).
    """
    build()
    out = tmp_path / 'calibration'
    source = ['--odometry-only', '--tape', '0.002'] if ends == 'typed' else [
        '--odometry', '--external-pose', 'mocap', '--mass', '10.0', '--excitation-duration',
        '40']
    harness = Harness(tmp_path / 'link', robot=write_robot(
        tmp_path / 'robot.txt', RobotParams(), MotorParams(), truth=HIDDEN)).start()
    mocap = motion_capture(harness, domain) if ends == 'mocap' else contextlib.nullcontext()
    with mocap:
        return _drive_calibrate(harness, out, source, ends)


def _at_rest(harness, still_s=0.5, timeout_s=30.0):
    """Give the harness's true pose once the robot has stood still for ``still_s``.

    By the harness's own clock: its poses over the last ``still_s`` of simulated time, all
    newer than when this was asked, within 0.05 mm and 0.1 mrad of each other. (The end
    read 0.5 s of the host's clock after the prompt was once 1 to 2 mm from where the robot
    came to rest, on a busy host: the fit's residual 1.2 mm.)
    """
    asked_us = harness.poses[-1].sim_us if harness.poses else 0.0
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        poses = [pose for pose in list(harness.poses) if pose.sim_us > asked_us]
        if poses and poses[-1].sim_us - poses[0].sim_us >= still_s * 1e6:
            recent = [pose for pose in poses if pose.sim_us >= poses[-1].sim_us - still_s * 1e6]
            last = recent[-1]
            if all(math.hypot(pose.x - last.x, pose.y - last.y) < 5e-5
                   and abs(pose.theta - last.theta) < 1e-4 for pose in recent):
                return last
        time.sleep(0.05)
    raise AssertionError(f'the robot did not come to rest within {timeout_s} s')


def _drive_calibrate(harness, out, source, ends):
    process = subprocess.Popen(
        [sys.executable, '-u', '-m', 'wmr_control.cli.calibrate', '--out', str(out),
         '--backend', 'serial', '--port', str(harness.link), '--square-side', '0.5',
         '--odometry-runs', '1'] + source,
        cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    shown = []

    def read():
        while True:
            text = process.stdout.read(1)
            if not text:
                return
            shown.append(text)
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    placed = measured = 0
    typed = []                                     # the ends typed in, in m
    starts = []                                    # the true pose at each run's start
    try:
        deadline = time.monotonic() + 600
        while process.poll() is None and time.monotonic() < deadline:
            text = ''.join(shown)
            if text.count('Enter to drive') > placed:
                start = _at_rest(harness)          # the robot is placed: where it stands
                starts.append(start)
                process.stdin.write('\n')
                process.stdin.flush()
                placed += 1
            elif text.count('Where did the robot end') > measured:
                end = _at_rest(harness)            # the watchdog stopped it
                dx, dy = end.x - start.x, end.y - start.y
                along = math.cos(start.theta) * dx + math.sin(start.theta) * dy
                across = -math.sin(start.theta) * dx + math.cos(start.theta) * dy
                typed.append((round(along * 1e3) * 1e-3, round(across * 1e3) * 1e-3))
                process.stdin.write(f'{round(along * 1e3)} {round(across * 1e3)}\n')
                process.stdin.flush()
                measured += 1
            time.sleep(0.05)
        process.wait(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
        harness.stop()
    reader.join(timeout=5)
    text = ''.join(shown)
    # What calibrate said, and where each run truly ended (the next one's start, in the
    # run's start frame): the evidence if a measured end is ever wrong.
    truth = []
    for run, (begin, end) in enumerate(zip(starts, starts[1:]), start=1):
        dx, dy = end.x - begin.x, end.y - begin.y
        truth.append(f'run {run} truly ended at '
                     f'{1e3 * (math.cos(begin.theta) * dx + math.sin(begin.theta) * dy):.1f} '
                     f'{1e3 * (-math.sin(begin.theta) * dx + math.cos(begin.theta) * dy):.1f} mm'
                     + (f', typed {typed[run - 1][0] * 1e3:.0f} {typed[run - 1][1] * 1e3:.0f}'
                        if run <= len(typed) else ''))
    out.mkdir(parents=True, exist_ok=True)
    (out / 'test_transcript.txt').write_text(text + '\n' + '\n'.join(truth) + '\n')
    assert process.returncode == 0, text[-2000:] + process.stderr.read()[-3000:]
    assert placed == 4                       # two squares, before and after
    assert measured == (4 if ends == 'typed' else 0)
    if ends == 'mocap':
        assert text.count('from its start (/mocap)') == 4
    return json.loads((out / 'odometry.json').read_text()), typed, out


# Alone (tools/test.sh's serial phase), as every run of the host's pipeline through the
# firmware at real time: beside the other worker's tests (a suite run on 2026-12-22, at
# 790f78a) the host answered the odometry 90 to 290 ms late for the last 5 s of a square, and
# the loop, which holds still under at most about 100 ms of delay (docs/BENCHMARKS.md),
# rocked the robot back and forth 0.2 m where it should have stood: calibrate refused the
# square, rightly.
@pytest.mark.serial
@pytest.mark.firmware
def test_calibrate_odometry_through_the_firmware_with_the_ends_typed_in(tmp_path, ros_domain):
    """Issue 21 through the firmware in simavr: UMBmark's squares, ends typed at the prompt.

    The hidden robot's wheels (0.5 % diameters, 2 % track) in the harness; the "tape" is the
    harness's true pose, typed in mm in the frame of each run's start (the robot stays where
    a run left it: every run starts there, as its odometry does), rounded to 1 mm, and
    calibrate told the ends are read to 2 mm (--tape 0.002).
    """
    odometry, typed, out = _calibrate_through_firmware(tmp_path, ros_domain, 'typed')
    # The truth within the stated intervals (a 1 mm tape: 1e-3 and 2e-4 m wide, about).
    assert abs(odometry['wheel_diameter_ratio'] - TRUE_RATIO) <= \
        odometry['wheel_diameter_ratio_ci95']
    assert abs(odometry['half_track_m'] - HIDDEN.half_track_m) <= odometry['half_track_ci95_m']
    # Issue 21's target with a tape read to 1 mm: at least 5-fold.
    assert odometry['umbmark_nominal_m'] / odometry['umbmark_calibrated_m'] >= 5.0
    # --tape 0.002 (read to 2 mm, say) bounds the intervals: the fit of the same runs and ends
    # with that floor, wider than with the default 1 mm.
    from wmr_control.cli.identify import read_telemetry
    recorded = [read_telemetry(out / f'nominal_{direction}_1') for direction in ('cw', 'ccw')]
    runs = [OdometryRun(counts, (0.0, 0.0, 0.0), end)
            for (_, counts, _, _), end in zip(recorded, typed[:2])]
    per_rev = recorded[0][3]                       # the firmware's decoding: from the bag
    at_2_mm = fit_geometry(runs, per_rev, NOMINAL, measurement_std_m=0.002 / math.sqrt(12.0))
    at_1_mm = fit_geometry(runs, per_rev, NOMINAL, measurement_std_m=0.001 / math.sqrt(12.0))
    assert odometry['half_track_ci95_m'] == pytest.approx(at_2_mm.half_track_interval_m)
    assert odometry['wheel_diameter_ratio_ci95'] == pytest.approx(at_2_mm.ratio_interval)
    assert at_2_mm.half_track_interval_m > 1.5 * at_1_mm.half_track_interval_m
    robot = yaml.safe_load((out / 'robot.yaml').read_text())['/**']['ros__parameters']['robot']
    assert robot['half_track'] == odometry['half_track_m']


# Alone (tools/test.sh's serial phase): the tests' motion capture is a thread of the test
# process that follows the harness's events, so a busy host delays the poses it gives;
# beside the other worker's tests it failed once (2026-12-22), alone it has not.
@pytest.mark.serial
@pytest.mark.firmware
def test_calibrate_odometry_through_the_firmware_from_a_motion_capture(tmp_path, ros_domain):
    """Issue 21 through the firmware, the whole calibration, the truth from a pose topic.

    The harness's true pose, published in a motion capture's frame (origin and axes of its
    own) at 50 Hz; calibrate takes the pose before each square and after it and the end in
    the start's frame, with no prompt for the ends (UMBmark's 10-fold on exact ends), then
    identifies the dynamics on the calibrated geometry, and its figure-eight runs before and
    after score the true pose from the same topic (tracker ``true_pose``): at least 5-fold,
    and within 2 mm of what the odometry reports.
    """
    odometry, _, out = _calibrate_through_firmware(tmp_path, ros_domain, 'mocap')
    # Failed once (2026-12-22, a suite run; not reproduced): the fit's residual 19 mm, so a
    # measured end was wrong. The transcript beside the true ends says which, if again.
    evidence = [line for line in (out / 'test_transcript.txt').read_text().splitlines()
                if 'ended at' in line]
    assert abs(odometry['wheel_diameter_ratio'] - TRUE_RATIO) <= \
        odometry['wheel_diameter_ratio_ci95'], evidence
    assert abs(odometry['half_track_m'] - HIDDEN.half_track_m) <= \
        odometry['half_track_ci95_m'], evidence
    assert_calibration_meets_issue_21(out, 10.0)
