"""Hardware in the loop without hardware.

The serial bridge and the tracker against the real firmware, running in simavr under the
project's harness.
"""

import contextlib
import gc
import json
import math
import os
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.parameter import Parameter
import serial
from std_msgs.msg import Float64MultiArray
import yaml

from firmware_helpers import build, first_stop_after, Harness, motion_capture, REPO
from ros_helpers import Collector, RosHarness
from wmr_control.io import protocol
from wmr_control.nodes.serial_bridge import SerialBridge

# simavr paces itself against the host's clock: a second test on the other core makes it
# fall behind (issue 19), so these run alone (tools/test.sh).
pytestmark = [pytest.mark.serial, pytest.mark.firmware]

#: The firmware's slew limit (config.h WMR_SLEW_PER_MS): of full duty per 1 kHz tick.
SLEW_PER_TICK = 0.1
#: From a frame's last byte to its handling at most (wmr_firmware.ino, set_duty) [ms].
FRAME_ALLOWANCE_MS = 2.0
#: The harness reads the outputs every STEP_US (firmware/sim/harness.c) [ms].
OUTPUT_SAMPLE_MS = 0.05


@pytest.fixture(scope='module', autouse=True)
def firmware():
    build()


def test_tracker_drives_the_firmware_along_a_trajectory_and_converges(tmp_path, ros_domain):
    """The figure-eight through the firmware; the true pose (a motion capture's) beside."""
    harness = Harness(tmp_path / 'link').start()
    report = tmp_path / 'hil.json'
    try:
        with motion_capture(harness, ros_domain):
            result = subprocess.run(
                [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args',
                 '-p', 'backend:=serial', '-p', f'port:={harness.link}',
                 '-p', 'trajectory:=figure8', '-p', 'duration:=12.0', '-p', 'settle_time:=4.0',
                 '-p', 'true_pose:=mocap', '-p', f'json:={report}'], cwd=REPO,
                capture_output=True, text=True, timeout=120)
    finally:
        harness.stop()
    assert result.returncode == 0, result.stderr[-3000:]
    metrics = json.loads(report.read_text())['metrics']
    assert metrics['convergence_time_s'] is not None and metrics['convergence_time_s'] < 3.0
    assert metrics['max_position_error_m'] < 0.02
    assert json.loads(report.read_text())['config']['samples'] > 1000  # 100 Hz telemetry
    # Its wheels are the nominal ones: where the odometry says, to a millimetre.
    assert metrics['true_max_position_error_m'] < 0.02
    assert abs(metrics['true_rms_position_error_m'] - metrics['rms_position_error_m']) <= 0.001


def _path_through_the_firmware(tmp_path, ros_domain, rows):
    """Drive a path file of ``rows`` (its header first) through the firmware: the report.

    As a user gives it: timed by the tracker to the default model, driven over the serial
    link with the speeds from encoder counts. The true pose beside the odometry's: the
    harness's, published as a motion capture would (PoseStamped at 100 Hz, in a frame of
    its own), read by ``-p true_pose:=mocap``. (At 1 kHz, as this test once published it,
    the publishing alone took enough of the two cores to cost the run its precision: 1.8
    to 4.9 mm RMS against 0.6.) Gives (report, harness).
    """
    waypoints = tmp_path / 'plan.csv'
    waypoints.write_text(''.join(f'{row}\n' for row in rows))
    harness = Harness(tmp_path / 'link').start()
    report = tmp_path / 'path.json'
    try:
        with motion_capture(harness, ros_domain):
            result = subprocess.run(
                [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args',
                 '-p', 'backend:=serial', '-p', f'port:={harness.link}',
                 '-p', f'trajectory:=path:{waypoints}', '-p', 'settle_time:=0.0',
                 '-p', 'true_pose:=mocap', '-p', f'json:={report}'], cwd=REPO,
                capture_output=True, text=True, timeout=180)
    finally:
        harness.stop()
    assert result.returncode == 0, result.stderr[-3000:]
    record = json.loads(report.read_text())
    metrics = record['metrics']
    duration = record['config']['duration_s']
    assert record['config']['samples'] >= 0.99 * 100 * duration
    assert metrics['rms_position_error_m'] <= 0.003
    assert metrics['saturation_fraction'] == 0.0
    # The robot's wheels are its nominal ones: on the floor it is where its odometry says,
    # the target holds for the truth too, within issue 21's 2 mm of the odometry's.
    assert record['config']['true_pose'] == 'mocap'
    assert metrics['true_rms_position_error_m'] <= 0.003
    assert abs(metrics['true_rms_position_error_m'] - metrics['rms_position_error_m']) <= 0.002
    return record, harness


def test_a_path_timed_to_the_motors_is_tracked_through_the_firmware_within_3_mm(
        tmp_path, ros_domain):
    """Issue 18's target through the link: the hidden path, the whole run, never saturating.

    The hidden path is bench/bench_path.py's, which the timing is not tuned to. (True and
    odometry's RMS: 0.60 against 0.60 mm, and 0.71 against 1.31 mm when the host's timing
    was worse.)
    """
    from bench.bench_path import PATHS
    record, _ = _path_through_the_firmware(
        tmp_path, ros_domain, ['x,y'] + [f'{x!r},{y!r}' for x, y in PATHS['hidden']])
    assert record['config']['duration_s'] > 15.0


def test_a_plan_that_reverses_is_backed_through_the_firmware_within_3_mm(tmp_path, ros_domain):
    """Nav2 Smac's kind of plan as a path file with headings: a cusp, then backing into a bay.

    The same targets as a forward path's; the harness's true state says it backed and
    where it ended.
    """
    from bench.bench_path import backing_into_a_bay
    _, harness = _path_through_the_firmware(
        tmp_path, ros_domain,
        ['x,y,theta'] + [f'{x!r},{y!r},{theta!r}' for x, y, theta in backing_into_a_bay()])
    speeds = [pose.v for pose in harness.poses]
    assert min(speeds) < -0.3 and max(speeds) > 0.3
    end = harness.poses[-1]
    assert (end.x, end.y) == pytest.approx((0.5, -1.0), abs=0.01)
    # The goal's heading, turned to on the spot at the end (0.005 and 0.006 rad short in
    # two runs: Kanayama's law has no heading feedback at rest).
    assert end.theta == pytest.approx(0.5 * math.pi, abs=0.01)


def test_a_drivers_steps_and_teleop_through_the_firmware_on_a_robot_the_model_does_not_know(
        ros_domain):
    """Issue 18's base targets through the link (bench/bench_base_firmware.py, one robot).

    The heavier unknown robot (mass and inertia +25 %, friction, a 4 % dead band), with the
    default model and with the identified one: cmd_vel from a driver node, dynamic_controller
    as robot.launch.xml runs it, serial_bridge, the firmware; scored on the true velocity.
    """
    from bench import bench_base_firmware
    rows = bench_base_firmware.measure([1.25], ['default', 'identified'],
                                       ['step_v', 'step_w', 'teleop'], domain_id=ros_domain)
    assert len(rows) == 6
    for row in rows:
        identified = 'identified' in row['controller']
        if 'step' in row['scenario']:
            assert row['overshoot'] <= 0.05, row
            # Uncalibrated, the integral settles within 3 %; calibrated, it rises as the
            # limits allow (the shaped profile) within 20 %.
            assert abs(row['final_error']) <= (0.01 if identified else 0.03), row
            if identified:
                assert row['rise_s'] <= 1.2 * row['profile_rise_s'], row
        elif identified:
            # Issue 18's teleop target, on the calibrated robot. (Uncalibrated, the heavier
            # robot's integral saturates its wheels 1 to 2 % of the run: a key's last period
            # fell there in 1 run of 8, a wheel reversed against a stop in 1 of 10.)
            assert row['ended_saturated'] == 0 and row['reversals_against'] == 0, row


@contextlib.contextmanager
def _running(harness, ros_domain):
    """Give (harness, ros): ``harness`` started, a ROS harness of its own; both closed after."""
    harness.start()
    ros = RosHarness(ros_domain)
    try:
        yield harness, ros
    finally:
        try:
            ros.close()
        finally:
            harness.stop()


@pytest.fixture
def board(tmp_path, ros_domain):
    """Give (harness, ros): the default robot's firmware in simavr, a ROS harness of its own."""
    with _running(Harness(tmp_path / 'link'), ros_domain) as both:
        yield both


def _duty_driver(ros):
    """Give (node, publisher): wheel_duty as dynamic_controller publishes it."""
    driver = ros.node('driver')
    return driver, driver.create_publisher(Float64MultiArray, 'wheel_duty', 10)


def _bridge(ros, link, *extra):
    return ros.add(SerialBridge(context=ros.context, parameter_overrides=[
        Parameter('port', value=str(link)), Parameter('reconnect_period', value=0.2),
        Parameter('link_timeout', value=0.3), *extra]))


def test_bridge_reconnects_after_the_board_goes_away_and_comes_back(board):
    harness, ros = board
    bridge = _bridge(ros, harness.link)
    odometry = Collector(ros.node('watch'), Odometry, 'odom', 1000)
    assert ros.spin_until(lambda: bridge.link.connected and len(odometry) > 20, 20.0)
    harness.kill()
    assert ros.spin_until(lambda: not bridge.link.connected, 5.0)
    count = len(odometry)
    ros.spin_for(0.3)
    assert len(odometry) == count          # the graph is alive, no stale odometry
    harness.start()
    assert ros.spin_until(lambda: bridge.link.connected and len(odometry) > count + 20,
                          20.0)
    assert bridge.link.connections == 2
    assert bridge.link.decoder.errors >= 0


def test_bridge_drives_the_wheels_and_stops_them_on_shutdown(board):
    harness, ros = board
    bridge = _bridge(ros, harness.link)
    driver, duty = _duty_driver(ros)
    odometry = Collector(driver, Odometry, 'odom', 1000)
    assert ros.spin_until(lambda: bridge.link.connected and len(odometry) > 5, 20.0)
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:      # forward, under the firmware's watchdog
        duty.publish(Float64MultiArray(data=[0.5, 0.5]))
        ros.spin_for(0.02)
    duty.publish(Float64MultiArray(data=[float('nan'), 0.5]))  # refused, not sent
    ros.spin_for(0.05)
    assert odometry.last.twist.twist.linear.x > 0.2
    assert odometry.last.pose.pose.position.x > 0.1
    bridge.stop()
    port = serial.Serial(str(harness.link), 115200, timeout=0.01)
    decoder = protocol.FrameDecoder()
    records = []
    deadline = time.monotonic() + 0.1
    while time.monotonic() < deadline:
        records += [r for r in decoder.feed(port.read(256))
                    if isinstance(r, protocol.Telemetry)]
    port.close()
    assert records and (records[-1].left_duty, records[-1].right_duty) == (0, 0)


def test_on_hidden_wheels_the_bridges_odometry_drifts_from_the_harnesss_true_pose(
        tmp_path, ros_domain):
    """The harness's robot moves on its true wheels (truth.*), the bridge counts nominal ones.

    Turning in place on a 2 % wider effective track, the odometry (r dphi / 2L with the
    nominal L) turns 2 % further than the robot, as a real robot's does.
    """
    from firmware_helpers import write_robot
    from wmr_control.core.motor import MotorParams
    from wmr_control.core.robot import RobotParams
    from wmr_sim.plant import TrueGeometry
    truth = TrueGeometry(right_wheel_radius_m=0.05 * 1.0025, left_wheel_radius_m=0.05 * 0.9975,
                         half_track_m=0.5 * 1.02)
    hidden = Harness(tmp_path / 'link', robot=write_robot(
        tmp_path / 'robot.txt', RobotParams(), MotorParams(), truth=truth))
    with _running(hidden, ros_domain) as (harness, ros):
        bridge = _bridge(ros, harness.link)
        driver, duty = _duty_driver(ros)
        odometry = Collector(driver, Odometry, 'odom', 1000)
        assert ros.spin_until(lambda: bridge.link.connected and len(odometry) > 5, 20.0)
        _drive(ros, duty, 2.0, duty=(-0.4, 0.4))      # [left, right]: counter-clockwise
        ros.spin_for(1.0)                             # the watchdog stops it; at rest
        rotation = odometry.last.pose.pose.orientation
        believed = 2.0 * math.atan2(rotation.z, rotation.w)
        true_theta = harness.poses[-1].theta
    assert 0.5 < true_theta < 3.0
    assert believed / true_theta == pytest.approx(1.02, abs=0.004)


def _drive(ros, publisher, seconds, duty=(0.5, 0.5)):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        publisher.publish(Float64MultiArray(data=list(duty)))
        ros.spin_for(0.02)


def test_a_firmware_reset_is_seen_at_once_settings_come_back_and_the_pose_does_not_jump(
        board):
    harness, ros = board
    bridge = _bridge(ros, harness.link, Parameter('telemetry_rate', value=50),
                     Parameter('watchdog_ms', value=300))
    driver, duty = _duty_driver(ros)
    odometry = Collector(driver, Odometry, 'odom', 1000)
    diagnostics = Collector(driver, DiagnosticArray, '/diagnostics', 100)
    assert ros.spin_until(lambda: bridge.link.connected and len(odometry) > 10, 20.0)
    _drive(ros, duty, 1.5)
    before = odometry.last.pose.pose.position.x
    assert before > 0.05
    harness.reset()
    assert ros.spin_until(lambda: bridge.stats['firmware_resets'] == 1, 10.0)
    # Seen in the new boot's HELLO (0) or its first telemetry frame (1): within one period.
    assert bridge.stats['reset_seen_after_frames'] in (0, 1)
    count = len(odometry)
    ros.spin_until(lambda: len(odometry) > count, 5.0)
    after = odometry.messages[count].pose.pose.position.x
    assert abs(after - before) < 0.02, 'the pose jumped at the reset'
    # The settings reach the new boot again: 50 Hz telemetry (not the firmware's default
    # 100 Hz) and the 300 ms watchdog.

    def settings_after_reset():
        boots, _, received = harness.snapshot()
        after = [frame.record for frame in received if frame.sim_us > boots[-1]]
        return (any(isinstance(r, protocol.SetTelemetryRate) and r.rate_hz == 50
                    for r in after)
                and any(isinstance(r, protocol.SetWatchdog) and r.timeout_ms == 300
                        for r in after))
    assert ros.spin_until(settings_after_reset, 5.0)
    assert ros.spin_until(lambda: any(
        status.level == DiagnosticStatus.WARN and 'firmware_resets' in status.message
        for message in diagnostics.messages for status in message.status), 5.0)
    _drive(ros, duty, 1.0)                      # and it drives on from where it was
    assert odometry.last.pose.pose.position.x > after + 0.02


def test_bad_wheel_duty_is_counted_and_never_reaches_the_firmware(board):
    harness, ros = board
    bridge = _bridge(ros, harness.link)
    driver, duty = _duty_driver(ros)
    diagnostics = Collector(driver, DiagnosticArray, '/diagnostics', 100)
    assert ros.spin_until(lambda: bridge.link.connected, 20.0)
    _drive(ros, duty, 0.2, (0.1, 0.1))
    ros.spin_for(0.3)
    sent_before = len([f for f in harness.snapshot()[2]
                       if isinstance(f.record, protocol.SetDuty)])
    for data in ([float('nan'), 0.2], [0.2, float('inf')], [5.0, 0.0], [0.1, 0.1, 0.1]):
        duty.publish(Float64MultiArray(data=data))
    assert ros.spin_until(lambda: bridge.stats['rejected_commands'] == 4, 5.0)
    ros.spin_for(0.5)
    sent_after = len([f for f in harness.snapshot()[2]
                      if isinstance(f.record, protocol.SetDuty)])
    assert sent_after == sent_before
    assert ros.spin_until(lambda: any(
        status.level == DiagnosticStatus.WARN and 'rejected_commands' in status.message
        for message in diagnostics.messages for status in message.status), 5.0)


def _bridge_process(harness, stderr=subprocess.DEVNULL) -> subprocess.Popen:
    """Start serial_bridge on the harness's link as a process of its own (stderr as text)."""
    return subprocess.Popen([sys.executable, '-m', 'wmr_control.nodes.serial_bridge',
                             '--ros-args', '-p', f'port:={harness.link}'], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=stderr, text=True)


def _drive_until_the_motors_turn(harness, ros, publisher, duty=(0.5, 0.5)):
    """Publish ``duty`` until the bridge process drives the motors, then half a second more."""
    deadline = time.monotonic() + 30.0
    while not any(change.left > 0.3 for change in harness.snapshot()[1]):
        assert time.monotonic() < deadline, 'the bridge never drove the motors'
        _drive(ros, publisher, 0.1, duty)
    _drive(ros, publisher, 0.5, duty)


def test_kill_9_of_the_bridge_while_driving_stops_the_motors_within_200_ms(tmp_path, ros_domain):
    harness = Harness(tmp_path / 'link').start()
    bridge = _bridge_process(harness)
    ros = RosHarness(ros_domain)
    try:
        driver, duty = _duty_driver(ros)
        _drive_until_the_motors_turn(harness, ros, duty)
        bridge.kill()                                  # SIGKILL: no shutdown code runs
        bridge.wait(timeout=10)
        _drive(ros, duty, 1.0)                         # the planner keeps publishing
        _, pwm, received = harness.snapshot()
        last_duty = max(frame.sim_us for frame in received
                        if isinstance(frame.record, protocol.SetDuty))
        stop = first_stop_after(pwm, last_duty)
        assert stop is not None, 'the motors kept running'
        # In the firmware's time (simavr runs slower than real time here): at zero no later
        # than the watchdog's 200 ms after the last command the dead bridge sent.
        assert (stop.sim_us - last_duty) / 1000 <= 200.0
        assert all(change.left == 0 and change.right == 0 for change in pwm
                   if change.sim_us >= stop.sim_us)
    finally:
        if bridge.poll() is None:
            bridge.kill()
        ros.close()
        harness.stop()


@pytest.mark.parametrize('rate_hz', [200, 1000])
def test_a_board_that_stops_reading_gets_one_stale_duty_at_most_and_stops_in_the_watchdog(
        tmp_path, ros_domain, rate_hz):
    """The board stalls 300 ms (simavr stopped), the bridge killed 250 ms in, a driver on.

    The driver publishes at ``rate_hz`` throughout. A pty reports an empty output buffer
    whatever it holds: 51-88 SET_DUTY frames queued behind such a stall reached the firmware
    after it, and the motors ran 263-311 ms past the kill. Now one duty is on its way until
    the firmware's telemetry echoes it.
    """
    harness = Harness(tmp_path / 'link').start()
    bridge = _bridge_process(harness)
    ros = RosHarness(ros_domain)
    try:
        driver, duty = _duty_driver(ros)
        _drive_until_the_motors_turn(harness, ros, duty)
        harness.process.send_signal(signal.SIGSTOP)
        stalled = time.monotonic()
        while time.monotonic() - stalled < 0.25:
            duty.publish(Float64MultiArray(data=[0.5, 0.5]))
            ros.spin_for(1.0 / rate_hz)
        bridge.kill()
        bridge.wait(timeout=10)
        time.sleep(max(0.3 - (time.monotonic() - stalled), 0.0))
        resumed = time.monotonic_ns()
        harness.process.send_signal(signal.SIGCONT)
        time.sleep(1.0)                                # the board's 200 ms and more
        _, pwm, received = harness.snapshot()
    finally:
        harness.process.send_signal(signal.SIGCONT)
        if bridge.poll() is None:
            bridge.kill()
        ros.close()
        harness.stop()
    duties = [frame for frame in received if isinstance(frame.record, protocol.SetDuty)]
    stale = [frame for frame in duties if frame.wall_ns >= resumed]
    assert len(stale) <= 1, len(stale)
    stop = first_stop_after(pwm, duties[-1].sim_us)
    assert stop is not None, 'the motors kept running'
    # In the board's time: at zero no later than the watchdog's 200 ms after the last duty.
    assert (stop.sim_us - duties[-1].sim_us) / 1000 <= 200.0


def _assert_it_ends_on_a_zero_the_firmware_read(harness) -> None:
    """Every duty after the last that moved is a zero, read off the wire, and it stops them.

    At zero by that command, not by the watchdog (which zeroes at once, 200 ms later): down
    the slew limit, 0.1 of full duty per 1 kHz tick, so in as many ticks as that takes the
    largest duty, after at most the 2 ms the firmware allows a frame's way through the UART
    and its loop (the watchdog's spare; a frame was once handled 1.01 ms after its last byte).
    """
    _, pwm, received = harness.snapshot()
    duties = [frame for frame in received if isinstance(frame.record, protocol.SetDuty)]
    moving = [frame for frame in duties if frame.record.left or frame.record.right]
    zeros = [frame for frame in duties if frame.sim_us > moving[-1].sim_us]
    assert zeros and all(frame.record.left == frame.record.right == 0 for frame in zeros)
    assert zeros[0].taken_us is not None                    # read off the wire, not lost
    stop = first_stop_after(pwm, moving[-1].sim_us)
    assert stop is not None
    down = [change for change in pwm if zeros[0].sim_us < change.sim_us <= stop.sim_us]
    before = [change for change in pwm if change.sim_us <= zeros[0].sim_us][-1]
    for earlier, later in zip([before] + down, down):    # the slew's steps, not one jump
        assert abs(earlier.left - later.left) <= SLEW_PER_TICK + 1e-3
        assert abs(earlier.right - later.right) <= SLEW_PER_TICK + 1e-3
    largest = max(max(abs(change.left), abs(change.right)) for change in pwm)
    ticks = math.ceil(largest / SLEW_PER_TICK - 1e-6)
    allowed_ms = ticks + FRAME_ALLOWANCE_MS + OUTPUT_SAMPLE_MS
    assert (stop.sim_us - zeros[0].sim_us) / 1000 <= allowed_ms


def test_ctrl_c_of_the_bridge_beside_two_busy_processes_stops_the_motors_with_its_zero(
        tmp_path, ros_domain):
    """The stop's zero reaches the firmware, which acts on it, before the port closes.

    Under ros2 launch beside two busy processes no zero reached the firmware (its last
    SET_DUTY was 0.76/0.68; its watchdog braked 197 ms later). The driver goes on publishing
    while the bridge stops, as a planner would.
    """
    harness = Harness(tmp_path / 'link').start()
    bridge = _bridge_process(harness, stderr=subprocess.PIPE)
    busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(2)]
    ros = RosHarness(ros_domain)
    try:
        driver, duty = _duty_driver(ros)
        _drive_until_the_motors_turn(harness, ros, duty, (0.76, 0.68))
        bridge.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 10.0
        while bridge.poll() is None and time.monotonic() < deadline:
            _drive(ros, duty, 0.05, (0.76, 0.68))
        _, err = bridge.communicate(timeout=10)
        assert bridge.returncode == 0, err[-2000:]
        assert 'did not confirm the zero duty' not in err
        _assert_it_ends_on_a_zero_the_firmware_read(harness)
    finally:
        for process in busy + [bridge]:
            if process.poll() is None:
                process.kill()
            process.wait(timeout=10)
        ros.close()
        harness.stop()


def test_ctrl_c_of_robot_launch_beside_two_busy_processes_ends_on_the_bridges_zero(
        tmp_path, ros_domain):
    """`ros2 launch wmr_control robot.launch.xml`, driving, then Ctrl-C beside two busy processes.

    Ctrl-C in the terminal signals every process of the launch at once, and launch then sends
    each its own SIGINT. The last duty the firmware reads is a zero, and it stops the motors,
    not the watchdog (200 ms later): whatever the controllers still publish meanwhile.
    """
    from launch_helpers import launch_nodes, node_command
    harness = Harness(tmp_path / 'link').start()
    processes, logs, busy = [], [], []
    try:
        for node in launch_nodes(REPO / 'launch' / 'robot.launch.xml', port=str(harness.link)):
            logs.append(tmp_path / f'{node["exec"]}.log')
            with logs[-1].open('w') as log:        # a file: a full pipe would block a node
                processes.append(subprocess.Popen(node_command(node, tmp_path), cwd=REPO,
                                                  stdout=log, stderr=subprocess.STDOUT))
        deadline = time.monotonic() + 60.0
        while not any(abs(change.left) > 0.1 for change in harness.snapshot()[1]):
            assert time.monotonic() < deadline, 'the launch never drove the motors'
            assert all(process.poll() is None for process in processes), \
                [log.read_text()[-1500:] for log in logs]
            time.sleep(0.1)
        busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(2)]
        time.sleep(2.0)
        for process in processes:                     # the terminal's, to the process group
            process.send_signal(signal.SIGINT)
        time.sleep(0.02)
        for process in processes:                     # launch's own, to each process
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in processes:
            process.wait(timeout=10)
    finally:
        for process in busy + processes:
            if process.poll() is None:
                process.kill()
            process.wait(timeout=10)
        harness.stop()
    outputs = {log.stem: log.read_text() for log in logs}
    assert all(process.returncode == 0 for process in processes), \
        {name: text[-1500:] for name, text in outputs.items()}
    assert 'did not confirm the zero duty' not in outputs['serial_bridge']
    _assert_it_ends_on_a_zero_the_firmware_read(harness)


@pytest.mark.parametrize('setting, named', [('watchdog_ms:=5000', 'watchdog_ms out of range'),
                                            ('watchdog_ms:=19', 'Min: 20, Max: 1000'),
                                            ('stop_mode:=float', 'stop_mode must be one of')])
def test_a_bridge_setting_out_of_range_is_refused_in_one_line(setting, named, ros_domain):
    result = subprocess.run([sys.executable, '-m', 'wmr_control.nodes.serial_bridge', '--ros-args',
                             '-p', setting, '-p', 'port:=/nonexistent'], cwd=REPO,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert named in result.stderr and 'Traceback' not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_stamps_follow_the_firmware_clock_and_wheel_telemetry_has_counts_and_duty(
        board):
    from sensor_msgs.msg import JointState, TimeReference
    from tf2_msgs.msg import TFMessage
    harness, ros = board
    bridge = _bridge(ros, harness.link)
    driver, duty = _duty_driver(ros)
    odometry = Collector(driver, Odometry, 'odom', 1000)
    raw = Collector(driver, JointState, 'wheel_telemetry', 1000)
    transforms = Collector(driver, TFMessage, '/tf', 1000)
    firmware_time = Collector(driver, TimeReference, 'firmware_time', 1000)
    assert ros.spin_until(lambda: bridge.link.connected, 20.0)
    gc.collect()      # a collection of this test process's heap would stall the host side
    _drive(ros, duty, 4.0, (0.4, -0.3))
    # The firmware's own time of each frame, as the firmware sent it (its micros since
    # boot, what firmware_time's time_ref is), beside the stamp the bridge gave it.
    pairs = [(m.header.stamp.sec * 1e9 + m.header.stamp.nanosec,
              (m.time_ref.sec * 10**9 + m.time_ref.nanosec) // 1000)
             for m in list(firmware_time.messages)]

    def sent_micros():
        return {r.micros for r in list(harness.sent) if isinstance(r, protocol.Telemetry)}
    # The harness's events are read by a thread of this process from a file: the last
    # frames can reach the bridge (and come back as firmware_time) before they are read.
    deadline = time.monotonic() + 2.0
    while not {micros for _, micros in pairs} <= sent_micros() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert {micros for _, micros in pairs} <= sent_micros()    # time_ref is the firmware's
    assert len(pairs) >= len(raw.messages) - 1
    # After the first pings (a second): every step between stamps is the firmware's
    # own step to 0.5 ms, whatever the host's receipt jitter.
    settled = pairs[len(pairs) // 3:]
    errors_ms = [abs((b[0] - a[0]) * 1e-6 - (b[1] - a[1]) * 1e-3)
                 for a, b in zip(settled, settled[1:])]
    assert len(errors_ms) > 150
    assert max(errors_ms) <= 0.5, max(errors_ms)
    assert bridge.stats['clock_reanchors'] <= 1
    last = raw.last
    assert last.name == ['left_wheel_joint', 'right_wheel_joint']
    assert list(last.effort) == [pytest.approx(0.4), pytest.approx(-0.3)]  # applied
    assert last.position[0] > 100 and last.position[1] < -100          # raw counts
    assert float(last.position[0]).is_integer()
    assert last.header.stamp in [message.header.stamp for message in odometry.messages]
    # The bridge's odometry is on /tf too, at the same stamps, for RViz and Nav2.
    ros.spin_for(0.2)        # the newest transforms may still be on their way
    by_stamp = {(t.header.stamp.sec, t.header.stamp.nanosec): t
                for message in transforms.messages for t in message.transforms}
    for message in odometry.messages[-100:-5]:
        transform = by_stamp[(message.header.stamp.sec, message.header.stamp.nanosec)]
        assert (transform.header.frame_id, transform.child_frame_id) == ('odom', 'base_link')
        assert transform.transform.translation.x == message.pose.pose.position.x
        assert transform.transform.rotation == message.pose.pose.orientation
    # Stamps published on a topic never go back (a correction is slewed in).
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in odometry.messages]
    assert all(later > earlier for earlier, later in zip(stamps, stamps[1:]))


@pytest.mark.parametrize('noise_rad, tolerance', [(0.0, 0.05), (0.005, 0.10)])
def test_a_hidden_robot_is_identified_through_the_firmware_from_duty_and_counts(
        tmp_path, noise_rad, tolerance):
    """On the project's plant in simavr, 1600 counts per turn, mass given: within 5 %.

    With 0.005 rad of encoder noise: within 10 %.
    """
    from firmware_helpers import drive_and_record
    from wmr_control.cli.identify import simulator
    from wmr_control.core.identification import fit_from_counts
    from wmr_control.core.motor import MotorParams
    from wmr_control.core.robot import RobotParams
    robot = RobotParams(mass_kg=14.3, inertia_kg_m2=3.1, com_offset_m=0.08,
                        viscous_friction_N_m_s=0.02, coulomb_friction_N_m=0.05)
    motor = MotorParams(torque_constant_N_m_per_A=0.01104 * 1.15)
    t, right, left, duty_right, duty_left = drive_and_record(tmp_path, robot, motor,
                                                             noise_rad=noise_rad)
    guess = RobotParams()
    fit = fit_from_counts(t, right, left, duty_right, duty_left, 1600, guess.wheel_radius_m,
                          guess.half_track_m, motor.battery_voltage_V, bootstrap=50,
                          simulate=simulator(guess, MotorParams(), 1600))
    found = fit.physical(robot.mass_kg)
    gain = motor.torque_per_volt_N_m_per_V
    truth = {'torque_per_volt_N_m_per_V': gain, 'inertia_kg_m2': robot.inertia_kg_m2,
             'com_offset_m': robot.com_offset_m,
             'coulomb_friction_N_m': robot.coulomb_friction_N_m,
             'damping_V_s_per_rad': motor.wheel_back_emf_V_s_per_rad
             + robot.viscous_friction_N_m_s / gain}
    for name, value in truth.items():
        assert found[name] == pytest.approx(value, rel=tolerance), name
    assert found['deadband_duty'] < 0.005                            # it has none
    if noise_rad == 0.0:
        # The intervals hold the truth through the firmware too (a duty reported a tick
        # early put m/G 0.2 to 0.9 % high, outside its interval, on every robot).
        theta = np.array([robot.mass_kg / gain, robot.inertia_about_p_kg_m2 / gain,
                          robot.mass_kg * robot.com_offset_m / gain,
                          truth['damping_V_s_per_rad'], robot.coulomb_friction_N_m / gain])
        holds = np.abs(fit.theta - theta) <= fit.theta_ci95
        assert holds.sum() >= 4 and holds[0], (fit.theta / theta - 1, fit.theta_ci95 / theta)


#: The hidden robot's encoders [quadrature states per wheel turn] (the harness's default).
HIDDEN_COUNTS_PER_REV = 3200


def _hidden_robot(folder):
    """Give a harness whose robot is 43 % heavier than the model, its motors 15 % stronger."""
    from firmware_helpers import write_robot
    from wmr_control.core.motor import MotorParams
    from wmr_control.core.robot import RobotParams
    robot = RobotParams(mass_kg=14.3, inertia_kg_m2=3.1, com_offset_m=0.08,
                        viscous_friction_N_m_s=0.02, coulomb_friction_N_m=0.05)
    motor = MotorParams(torque_constant_N_m_per_A=0.01104 * 1.15)
    return Harness(folder / 'link', robot=write_robot(folder / 'robot.txt', robot, motor,
                                                      counts_per_rev=HIDDEN_COUNTS_PER_REV))


def _encoder_floor_m(trajectory: str, settle_s: float, duration_s: float) -> float:
    """Give how far the true pose's RMS error may exceed the odometry's, by the encoders [m].

    The odometry starts at the true pose with each wheel anywhere within a count of its last
    edge, so from the start on it may be off by up to a count q of wheel travel along and by
    up to two counts across the track in heading (2 q / 2L), which turns the whole run about
    the start: q (1 + d / L) at most, d the RMS distance from the start over the scored
    window (the reference's). The robot follows its odometry, so that much of the true
    error is the encoders' resolution, whatever the controller.
    """
    from wmr_control.core.robot import RobotParams
    from wmr_control.core.trajectory_catalog import make_trajectory
    from wmr_control.nodes.serial_bridge import SPECS
    robot = RobotParams()
    # What the odometry counts: the firmware decodes two of the four states (x2), as the
    # bridge's encoder.counts_per_rev says by default: 1600 a turn.
    counted_per_rev = next(spec.default for spec in SPECS
                           if spec.name == 'encoder.counts_per_rev')
    assert counted_per_rev == HIDDEN_COUNTS_PER_REV // 2
    reference = make_trajectory(trajectory)
    start = reference.sample(0.0)
    distances = [math.hypot(reference.sample(t).x_m - start.x_m,
                            reference.sample(t).y_m - start.y_m)
                 for t in np.arange(settle_s, duration_s, 0.01)]
    count_m = 2.0 * math.pi * robot.wheel_radius_m / counted_per_rev
    return count_m * (1.0 + math.sqrt(float(np.mean(np.square(distances)))) / robot.half_track_m)


def _calibrate(harness, out, excitation_s, extra=()):
    result = subprocess.run(
        [sys.executable, '-m', 'wmr_control.cli.calibrate', '--out', str(out), '--mass', '14.3',
         '--backend', 'serial', '--port', str(harness.link), '--excitation-duration',
         str(excitation_s), *extra], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    return result


@pytest.fixture
def busy_host():
    """Every core of the host kept busy by as many spinning processes, for one test."""
    spinners = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
                for _ in range(os.cpu_count() or 1)]
    yield
    for spinner in spinners:
        spinner.kill()
        spinner.wait(timeout=10)


def test_calibrate_through_the_firmware_then_c_beats_b_fivefold_within_2_mm(
        tmp_path, ros_domain):
    """Calibrate end to end on the firmware in simavr, on a hidden robot.

    Then the figure-eight with configuration c and the identified model, against
    configuration b; the true pose (a motion capture's, calibrate --external-pose and the
    tracker's true_pose) beside the odometry's: c within 2 mm there too, and within the
    encoders' resolution of its odometry's figure; b's true error fivefold c's.
    """
    harness = _hidden_robot(tmp_path).start()
    out = tmp_path / 'calibration'
    try:
        with motion_capture(harness, ros_domain):
            result = _calibrate(harness, out, excitation_s=40,
                                extra=('--external-pose', 'mocap'))
            report_b = tmp_path / 'b.json'
            result_b = subprocess.run(
                [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args',
                 '-p', 'backend:=serial', '-p', f'port:={harness.link}',
                 '-p', 'trajectory:=figure8', '-p', 'duration:=20.0', '-p', 'config:=b',
                 '-p', f'params_file:={out / "robot.yaml"}', '-p', 'settle_time:=5.0',
                 '-p', 'true_pose:=mocap', '-p', f'json:={report_b}'], cwd=REPO,
                capture_output=True, text=True, timeout=300)
        assert result_b.returncode == 0, result_b.stderr[-3000:]
    finally:
        harness.stop()
    assert 'wheel-speed error' in result.stdout and (out / 'robot.yaml').is_file()
    before = json.loads((out / 'before.json').read_text())['metrics']
    after = json.loads((out / 'after.json').read_text())['metrics']
    b = json.loads(report_b.read_text())['metrics']
    errors = {f'{prefix}{run}': report[f'{prefix}rms_position_error_m']
              for prefix in ('', 'true_') for run, report in
              (('before', before), ('c', after), ('b', b))}
    assert errors['c'] <= 0.002 and errors['b'] >= 5 * errors['c'], errors
    assert errors['before'] > errors['c'], errors
    # On the floor (the motion capture's pose) c's error is its odometry's plus what the
    # encoders resolve: 0.92 mm at most here, against c's 0.14 to 0.16 mm. Measured
    # 2026-12-22: 0.00 to 0.2 mm above it, so b's true error (1.35 mm) came out 3.9 to 8.6
    # times c's true one; fivefold c's own error, always.
    floor = _encoder_floor_m('figure8', 5.0, 20.0)
    assert errors['true_c'] <= min(0.002, errors['c'] + floor), (errors, floor)
    assert errors['true_b'] >= 5 * errors['c'], errors
    assert errors['true_before'] > errors['true_c'], errors


def test_calibrate_through_the_firmware_on_a_busy_host_keeps_the_board_on_time(
        tmp_path, ros_domain, busy_host):
    """A process spins on every core all along: issue 19's run failed at load 2 to 7.

    simavr's clock stays with the wall clock, as a board's does on its own silicon, and
    calibrate gets through: no reset, no refused bag, the hidden robot identified. (How well
    the host then tracks is the host's: its control loop shares the busy cores.)
    """
    harness = _hidden_robot(tmp_path).start()
    out = tmp_path / 'calibration'
    try:
        _calibrate(harness, out, excitation_s=20)
    finally:
        harness.stop()
    assert len(harness.boots) == 1
    # At most 13 ms behind here; on 04b6f99 the harness ran at 0.74 of real time while the
    # wheels rested and stalled behind the kernel's tty worker: 0.2 to 9.5 s behind.
    assert float(harness.stats[-1]['max_lag_us']) < 50_000
    identified = yaml.safe_load((out / 'robot.yaml').read_text())['/**']['ros__parameters']
    robot, motor = identified['robot'], identified['motor']
    # The hidden robot: inertia 3.1, C 0.08 m ahead, Coulomb 0.05, torque constant 1.15 x.
    assert robot['inertia'] == pytest.approx(3.1, rel=0.02)
    assert robot['com_offset'] == pytest.approx(0.08, rel=0.02)
    assert robot['coulomb_friction'] == pytest.approx(0.05, rel=0.1)
    assert motor['torque_constant'] == pytest.approx(0.01104 * 1.15, rel=0.02)
    after = json.loads((out / 'after.json').read_text())['metrics']
    assert math.isfinite(after['rms_position_error_m'])


def test_the_figure_eight_through_the_firmware_beside_four_busy_processes_stays_within_2_mm(
        tmp_path, ros_domain):
    """Issue 35's target: four processes spin at normal priority beside the whole loop.

    The tracker raises itself (SCHED_FIFO, as root here) and says so. The harness, the
    robot's own board, runs above them all as a board on its own silicon does
    (bench/bench_busy_host.py; left among the spinners, simavr itself falls behind).
    Scored on the true pose (a motion capture of the harness): within 2 mm steady RMS,
    saturated at most 5 % of the time. (Not raised, the loop met it in some runs, not all:
    docs/BENCHMARKS.md.)
    """
    from bench.bench_busy_host import CASES, run_case
    row = run_case(*CASES['board raised, loop raised'], busy=4, seconds=20.0, folder=tmp_path,
                   domain=ros_domain)
    assert row['priority'].startswith('SCHED_FIFO 50 ('), row
    assert row['metrics']['true_rms_position_error_m'] <= 0.002, row
    assert row['metrics']['saturation_fraction'] <= 0.05, row
    assert row['metrics']['worst_second_saturation_fraction'] <= 0.05, row


def test_a_loop_left_at_normal_priority_beside_four_busy_processes_tracks_or_stops_itself(
        tmp_path, ros_domain):
    """Issue 35's other target: the loop not raised (realtime_priority 0) among the spinners.

    Either it tracks as the raised loop does (within 2 mm, at most 5 % saturated), or
    dynamic_controller finds the host too late for it and stops the robot, saying so (the
    tracker's exit 1). Never a robot rocking into saturation while everything says OK:
    either way no second from convergence on is more than 5 % saturated.
    """
    from bench.bench_busy_host import CASES, run_case
    row = run_case(*CASES['board raised, loop normal'], busy=4, seconds=20.0, folder=tmp_path,
                   domain=ros_domain)
    assert row['priority'].startswith('normal'), row
    if not row['stopped']:
        assert row['metrics']['true_rms_position_error_m'] <= 0.002, row
        assert row['metrics']['saturation_fraction'] <= 0.05, row
    assert row['metrics']['worst_second_saturation_fraction'] <= 0.05, row


def test_the_firmware_reports_the_battery_and_the_bridge_publishes_it_as_it_sags(tmp_path,
                                                                                 ros_domain):
    from sensor_msgs.msg import BatteryState
    from firmware_helpers import write_robot
    from wmr_control.core.motor import MotorParams
    from wmr_control.core.robot import RobotParams
    built = build(tmp_path / 'battery', BATTERY='1')
    robot_file = write_robot(tmp_path / 'robot.txt', RobotParams(),
                             MotorParams(battery_resistance_ohm=0.3))
    with _running(Harness(tmp_path / 'link', elf=built['elf'], robot=robot_file),
                  ros_domain) as (harness, ros):
        bridge = _bridge(ros, harness.link)
        driver, duty = _duty_driver(ros)
        battery = Collector(driver, BatteryState, 'battery', 1000)
        assert ros.spin_until(lambda: bridge.link.connected and len(battery) > 20, 20.0)
        at_rest = battery.last.voltage
        assert at_rest == pytest.approx(12.0, abs=0.05)     # a 14.6 mV ADC step, 3:1 divider
        count = len(battery)
        _drive(ros, duty, 0.3, (1.0, 1.0))                   # from rest at full duty: amps
        loaded = min(message.voltage for message in battery.messages[count:])
        # 0.3 ohm times both motors' current, several amps at the start.
        assert loaded < at_rest - 1.0


def test_kill_9_of_the_bridge_under_a_1_khz_publisher_stops_the_motors_within_the_watchdog(
        tmp_path, ros_domain):
    """A publisher faster than the link builds no queue: nothing stale outlives the bridge."""
    harness = Harness(tmp_path / 'link').start()
    bridge = _bridge_process(harness)
    ros = RosHarness(ros_domain)
    try:
        driver, duty = _duty_driver(ros)

        def publish_at_1_khz(seconds):
            start = time.monotonic()
            sent = 0
            while time.monotonic() - start < seconds:
                # On schedule on average: as many as have fallen due (a loaded host is late).
                while sent < (time.monotonic() - start) * 1000.0:
                    duty.publish(Float64MultiArray(data=[0.6, 0.6]))
                    sent += 1
                ros.executor.spin_once(timeout_sec=0.0)
                time.sleep(0.0005)
        deadline = time.monotonic() + 30.0
        while not any(change.left > 0.3 for change in harness.snapshot()[1]):
            assert time.monotonic() < deadline, 'the bridge never drove the motors'
            publish_at_1_khz(0.1)
        publish_at_1_khz(1.0)
        killed_ns = time.monotonic_ns()                # the harness stamps CLOCK_MONOTONIC too
        bridge.kill()                                  # SIGKILL: no shutdown code runs
        bridge.wait(timeout=10)
        publish_at_1_khz(1.0)                          # the planner keeps publishing
        _, pwm, received = harness.snapshot()
        # The firmware's time at the kill, from the frames' (firmware, wall) instants around it.
        events = sorted((frame.wall_ns, frame.sim_us) for frame in received)
        killed_us = float(np.interp(killed_ns, [w for w, _ in events], [u for _, u in events]))
        late = sum(isinstance(frame.record, protocol.SetDuty) and frame.wall_ns > killed_ns
                   for frame in received)
        assert late <= 1, f'{late} duty frames reached the firmware after the kill'
        stop = first_stop_after(pwm, killed_us)
        assert stop is not None, 'the motors kept running'
        # The watchdog's 200 ms, from the last duty: at most one frame (1.3 ms) was on its way.
        assert (stop.sim_us - killed_us) / 1000 <= 200.0 + 2 * 1.3, stop.sim_us - killed_us
    finally:
        if bridge.poll() is None:
            bridge.kill()
        ros.close()
        harness.stop()


FAULT_ONSET_S = 12.0     # of the board's time: the tracker has been driving for seconds


@pytest.mark.parametrize('kind, named', [('encoder_dead', 'no_counts'),
                                         ('encoder_reversed', 'reversed'),
                                         ('motor_reversed', 'reversed')])
def test_a_wiring_fault_mid_run_through_the_firmware_stops_the_motors_within_150_ms_and_5_cm(
        tmp_path, kind, named):
    """The figure-eight through the firmware; the harness's robot gets the fault at 12 s.

    The bridge's supervisor finds it in the telemetry, the motors are at zero within 150 ms
    of the onset and stay there, the true pose moves at most 5 cm after it, and the log
    names the wheel and the fault.
    """
    robot = tmp_path / 'robot.txt'
    robot.write_text(f'fault {kind} left {FAULT_ONSET_S!r}\n')
    harness = Harness(tmp_path / 'link', robot=robot).start()
    try:
        result = subprocess.run(
            [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args',
             '-p', 'backend:=serial', '-p', f'port:={harness.link}',
             '-p', 'trajectory:=figure8', '-p', 'duration:=14.0', '-p', 'settle_time:=4.0'],
            cwd=REPO, capture_output=True, text=True, timeout=120)
        time.sleep(1.5)                   # the board runs on: the robot rolls out, at rest
    finally:
        harness.stop()
    assert result.returncode == 1, result.stderr[-3000:]
    assert f'motors stopped: left wheel: {named}' in result.stderr, result.stderr[-3000:]
    assert 'tracker: error: the motors were stopped' in result.stderr
    onset_us = FAULT_ONSET_S * 1e6
    pwm = harness.pwm
    moving = [change for change in pwm if change.left or change.right]
    assert moving[0].sim_us < onset_us - 2e6           # it was driving for 2 s at least
    stop = first_stop_after(pwm, onset_us)
    assert stop is not None and stop.sim_us - onset_us <= 150e3
    assert not [change for change in pwm if change.sim_us > stop.sim_us and
                (change.left or change.right)]         # latched: zero to the end
    after = [pose for pose in harness.poses if pose.sim_us >= onset_us]
    assert after[-1].sim_us > onset_us + 1e6
    assert max(math.hypot(pose.x - after[0].x, pose.y - after[0].y) for pose in after) <= 0.05


def _eye(faults, wiring):
    """Answer bringup's questions as a user watching the lifted wheels of a robot so wired.

    ``faults``: the harness's (kind, wheel) wiring faults; ``wiring``: what the check drives
    through (serial_bridge's mapping). Each wheel forwards, then backwards, left first.
    """
    answers = []
    for wheel, sign in ((w, s) for w in ('left', 'right') for s in (1, -1)):
        channels = wiring.channel_duties(*((sign, 0.0) if wheel == 'left' else (0.0, sign)))
        channel = 'left' if channels[0] else 'right'
        physical = channel
        if ('motors_swapped', 'left') in faults:
            physical = 'right' if channel == 'left' else 'left'
        direction = (channels[0] or channels[1]) * (
            -1 if ('motor_reversed', physical) in faults else 1)
        answers.append(physical[0] + ('f' if direction > 0 else 'b'))
    return answers


@pytest.mark.parametrize('faults, code, named', [
    ([], 0, 'the robot passes'),
    ([('motor_reversed', 'left')], 0, 'left wheel: a forward duty turns it backwards'),
    ([('motors_swapped', 'left')], 0, 'the left motor channel drives the right wheel'),
    ([('encoder_reversed', 'right')], 0, 'right wheel: turning forwards it counts down'),
    ([('encoder_dead', 'right')], 1, 'right wheel: it turned'),
], ids=['wired right', 'left motor reversed', 'motors swapped', 'right encoder reversed',
        'right encoder dead'])
def test_bringup_through_the_firmware_names_the_fault_and_its_fix_passes(
        tmp_path, faults, code, named):
    """The robot in simavr, its wiring fault in the harness (one: it takes one), and a user.

    The user's answers are what a robot so wired does; bringup names the fault, corrects
    it and checks again (or refuses, writing nothing), in under a minute.
    """
    from wmr_control.core.wiring import Wiring
    robot = tmp_path / 'robot.txt'
    robot.write_text(''.join(f'fault {kind} {wheel} 0.0\n' for kind, wheel in faults))
    found = Wiring(motors_swapped=('motors_swapped', 'left') in faults,
                   left_motor_reversed=('motor_reversed', 'left') in faults,
                   right_encoder_reversed=('encoder_reversed', 'right') in faults)
    answers = _eye(faults, Wiring()) + _eye(faults, found)
    harness = Harness(tmp_path / 'link', robot=robot).start()
    out = tmp_path / 'bringup.yaml'
    try:
        started = time.monotonic()
        result = subprocess.run(
            [sys.executable, '-m', 'wmr_control.cli.bringup', '--port', str(harness.link),
             '--yes', '--write', str(out)], cwd=REPO, capture_output=True, text=True,
            timeout=120, input=''.join(f'{answer}\n' for answer in answers))
        took = time.monotonic() - started
        time.sleep(0.5)
    finally:
        harness.stop()
    assert result.returncode == code, result.stderr[-3000:]
    assert named in result.stderr, result.stderr[-3000:]
    assert took < 60.0                                       # under a minute
    turned = [float(line.split('turned ')[1].split(' ')[0])
              for line in result.stderr.splitlines() if 'turns at most' in line]
    assert turned and max(turned) <= 2.0                     # by its counts, each check
    assert harness.pwm[-1].left == 0 and harness.pwm[-1].right == 0     # stopped at its end
    if code == 0:
        section = yaml.safe_load(out.read_text())['/**/serial_bridge']['ros__parameters']
        assert section['wiring'] == {name: getattr(found, name) for name in section['wiring']}
    else:
        assert not out.exists()


def test_ctrl_c_during_bringup_stops_the_motors_with_its_zero(tmp_path):
    """SIGINT while a wheel is pulsed: exit 130, the last duty the firmware read a zero."""
    harness = Harness(tmp_path / 'link').start()
    try:
        bringup = subprocess.Popen(
            [sys.executable, '-m', 'wmr_control.cli.bringup', '--port', str(harness.link),
             '--yes', '--write', str(tmp_path / 'bringup.yaml')], cwd=REPO,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 30.0
        while not any(change.left for change in harness.snapshot()[1]):
            assert time.monotonic() < deadline and bringup.poll() is None, 'it never drove'
            time.sleep(0.02)
        time.sleep(0.3)                                  # into the ramp or the pulse
        bringup.send_signal(signal.SIGINT)
        _, err = bringup.communicate(timeout=20)
        time.sleep(0.3)
    finally:
        if bringup.poll() is None:
            bringup.kill()
        harness.stop()
    assert bringup.returncode == 130, err[-2000:]
    assert 'interrupted: the motors are stopped' in err and 'Traceback' not in err
    assert not (tmp_path / 'bringup.yaml').exists()
    _assert_it_ends_on_a_zero_the_firmware_read(harness)


def test_a_bad_fault_line_is_refused_by_the_harness(tmp_path):
    robot = tmp_path / 'robot.txt'
    robot.write_text('fault encoder_flipped left 1.0\n')
    harness = Harness(tmp_path / 'link', robot=robot)
    with pytest.raises(AssertionError, match='did not create its link'):
        harness.start()
    assert 'bad or unknown entry fault' in harness.process.stderr.read()
