"""The nodes in-process over real DDS: safety, bad input, parameters, frames.

Each test has its own context and ROS domain; every wait is bounded.
"""

import math
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import AccelStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry, Path
import pytest
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMessage
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import MultiDOFJointTrajectory

from ros_helpers import Collector, RosHarness
from wmr_control.errors import InvalidParameterError
from wmr_control.nodes.dynamic_controller import DynamicController
from wmr_control.nodes.kinematic_controller import KinematicController
from wmr_control.nodes.trajectory_publisher import TrajectoryPublisher
from wmr_control.ros.convert import fill_odometry, ns_to_stamp, stamp_to_ns, trajectory_message
from wmr_sim.sim_plant import SimPlant


@pytest.fixture
def ros(ros_domain):
    harness = RosHarness(ros_domain)
    yield harness
    harness.close()


@pytest.fixture
def other_participant(ros_domain):
    """Give a second context in the test's domain: a participant of its own."""
    harness = RosHarness(ros_domain)
    yield harness
    harness.close()


def publish_odometry(ros, node, publisher, stamps_ns=None, count=1, pose=(0.0, -0.25, 0.0),
                     spin_s=0.0):
    """Publish odometry at rest at ``pose``, one per stamp, spinning ``spin_s`` after each.

    Without ``stamps_ns``: ``count`` messages stamped by the node's clock as each is sent.
    """
    for k in range(count if stamps_ns is None else len(stamps_ns)):
        stamp = node.get_clock().now().nanoseconds if stamps_ns is None else stamps_ns[k]
        publisher.publish(fill_odometry(Odometry(), stamp, 'odom', 'base_link', pose, 0.0, 0.0))
        if spin_s:
            ros.spin_for(spin_s)


def _publish_measurement_and_command(node, odom_pub, accel_pub, cmd_pub, v_c=0.2, w_c=0.1,
                                     v_c_dot=0.0, age_s=0.0):
    """Publish an odometry and the kinematic controller's answer, both stamped age_s ago."""
    stamp = node.get_clock().now().nanoseconds - int(age_s * 1e9)
    odom_pub.publish(fill_odometry(Odometry(), stamp, 'odom', 'base_link', (0.0, 0.0, 0.0),
                                   0.0, 0.0))
    accel = AccelStamped()
    accel.header.stamp = ns_to_stamp(stamp)
    accel.accel.linear.x = v_c_dot
    accel_pub.publish(accel)
    command = TwistStamped()
    command.header.stamp = ns_to_stamp(stamp)
    command.twist.linear.x, command.twist.angular.z = v_c, w_c
    cmd_pub.publish(command)


def _dynamic_controller_and_driver(ros, overrides):
    """Give (controller, driver, (odom, cmd_accel, cmd_vel publishers), duty, torque)."""
    controller = ros.add(DynamicController(context=ros.context, parameter_overrides=overrides))
    driver = ros.node('test_driver')
    publishers = (driver.create_publisher(Odometry, 'odom', 10),
                  driver.create_publisher(AccelStamped, 'cmd_accel', 10),
                  driver.create_publisher(TwistStamped, 'cmd_vel', 10))
    duty = Collector(driver, Float64MultiArray, 'wheel_duty')
    torque = Collector(driver, JointState, 'wheel_torque')
    outputs = (controller.duty_publisher, controller.torque_publisher)
    assert ros.spin_until(lambda: all(p.get_subscription_count() for p in publishers + outputs))
    return controller, driver, publishers, duty, torque


@pytest.fixture
def dynamic_setup(ros):
    return _dynamic_controller_and_driver(ros, [Parameter('cmd_timeout', value=0.2)])


def test_stale_cmd_vel_gives_zero_torque_once(ros, dynamic_setup):
    controller, driver, publishers, duty, torque = dynamic_setup
    _publish_measurement_and_command(driver, *publishers)
    assert ros.spin_until(lambda: len(duty) >= 1 and len(torque) >= 1)
    first = duty.messages[0].data
    assert first[0] > 0 and first[1] > 0  # accelerating forward
    assert list(torque.messages[0].name) == ['left_wheel_joint', 'right_wheel_joint']
    assert ros.spin_until(lambda: list(duty.last.data) == [0.0, 0.0] and
                          list(torque.last.effort) == [0.0, 0.0], timeout_s=2.0)
    assert controller.counters['timeouts'] == 1
    count = len(duty)
    ros.spin_for(0.5)
    assert controller.counters['timeouts'] == 1  # warned once, not once per cycle
    assert len(duty) == count                     # and no stream of zeros either


def test_non_finite_commands_are_refused_and_counted(ros, dynamic_setup):
    controller, driver, (odom_pub, accel_pub, cmd_pub), duty, _ = dynamic_setup
    for bad in (math.nan, math.inf):
        _publish_measurement_and_command(driver, odom_pub, accel_pub, cmd_pub, v_c=bad)
    assert ros.spin_until(lambda: controller.counters['rejected_non_finite'] == 2)
    ros.spin_for(0.1)
    assert len(duty) == 0 and controller.counters['commands'] == 0
    # /diagnostics says so: ERROR while refusals count up, naming them; OK again after.
    diagnostics = Collector(driver, DiagnosticArray, '/diagnostics')
    controller.diagnostics_callback()
    assert ros.spin_until(lambda: len(diagnostics) >= 1)
    status = diagnostics.last.status[0]
    assert status.level == DiagnosticStatus.ERROR and '2 non-finite commands refused' in \
        status.message
    level, problems = controller.health(controller.counters)
    assert level == DiagnosticStatus.OK and problems == []


@pytest.mark.parametrize('late_command, age_s, late', [
    (None, 0.15, True), (0.2, 0.15, False), (None, 0.0, False)],
    ids=['150 ms late at the default 50', '150 ms within 200', 'on time'])
def test_commands_that_leave_long_after_their_odometry_are_counted_and_warned(
        ros, late_command, age_s, late):
    # A loaded host: the odometry and its answer reach the dynamic controller age_s after
    # the sample (their stamp), as they did for 5 s on a suite run that rocked the robot.
    overrides = [Parameter('cmd_timeout', value=5.0)] + (   # no stop while the test reads
        [] if late_command is None else [Parameter('late_command', value=late_command)])
    controller, driver, publishers, duty, _ = _dynamic_controller_and_driver(ros, overrides)
    controller.diagnostics_timer.cancel()       # reported when the test says, below
    diagnostics = Collector(driver, DiagnosticArray, '/diagnostics')
    assert ros.spin_until(lambda: controller.diagnostics_publisher.get_subscription_count())
    controller.diagnostics_callback()           # the report before: nothing answered yet
    assert ros.spin_until(lambda: len(diagnostics) >= 1)
    before = {value.key: value.value for value in diagnostics.last.status[0].values}
    assert before['worst_lateness_ms'] == 'no command answered an odometry'
    for count in range(1, 6):
        _publish_measurement_and_command(driver, *publishers, age_s=age_s)
        assert ros.spin_until(lambda: len(duty) >= count)
    assert controller.counters['commands'] == 5
    assert controller.counters['late'] == (5 if late else 0)
    controller.diagnostics_callback()
    assert ros.spin_until(lambda: len(diagnostics) >= 2)
    status = diagnostics.last.status[0]
    values = {value.key: value.value for value in status.values}
    assert float(values['worst_lateness_ms']) >= age_s * 1e3
    assert values['late'] == ('5' if late else '0')
    if late:
        assert status.level == DiagnosticStatus.WARN
        assert '5 of 5 commands left more than 50 ms after their odometry' in status.message
    else:
        assert status.level == DiagnosticStatus.OK and 'late' not in status.message, \
            status.message


@pytest.mark.parametrize('late_stop', [None, 0.0], ids=['default 0.1 s', 'off'])
def test_a_host_too_late_for_the_loop_stops_the_motors_until_clear_fault(ros, late_stop):
    """Odometry and its answers 150 ms late for a second: zero duty, ERROR, a deliberate act.

    Past about 0.12 s the default loop rocks the robot where it should stand (a loaded host
    beside four busy processes: 346 mm RMS, saturated 75 % of the time).
    """
    from std_srvs.srv import Trigger
    overrides = [Parameter('cmd_timeout', value=5.0)] + (
        [] if late_stop is None else [Parameter('late_stop', value=late_stop)])
    controller, driver, publishers, duty, _ = _dynamic_controller_and_driver(ros, overrides)
    diagnostics = Collector(driver, DiagnosticArray, '/diagnostics')
    clear = driver.create_client(Trigger, '/dynamic_controller/clear_fault')
    assert ros.spin_until(clear.service_is_ready, 10.0)
    for count in range(1, 101):                  # 100 Hz for a second, each 150 ms late
        _publish_measurement_and_command(driver, *publishers, v_c=0.3, age_s=0.15)
        assert ros.spin_until(lambda: len(duty) >= count)
        ros.spin_for(0.005)
    if late_stop == 0.0:
        assert controller.latch.fault is None and duty.last.data[0] > 0.0
        return
    fault = controller.latch.fault
    assert fault is not None and fault.worst_s >= 0.15
    assert list(duty.last.data) == [0.0, 0.0] and controller.latch.held > 0

    def error_named():
        return any(status.level == DiagnosticStatus.ERROR and 'too late for the loop' in
                   status.message for message in diagnostics.messages
                   for status in message.status)
    assert ros.spin_until(error_named, 5.0)
    answer = clear.call_async(Trigger.Request())
    assert ros.spin_until(answer.done, 5.0)
    assert answer.result().success and controller.latch.fault is None
    count = len(duty)
    _publish_measurement_and_command(driver, *publishers, v_c=0.3)     # the host keeps up
    assert ros.spin_until(lambda: len(duty) > count)
    assert duty.last.data[0] > 0.0


def test_speed_limits_clamp_and_count(ros, dynamic_setup):
    controller, driver, publishers, duty, torque = dynamic_setup
    result = controller.set_parameters([Parameter('max_v', value=0.1)])
    assert result[0].successful
    _publish_measurement_and_command(driver, *publishers, v_c=0.5)
    assert ros.spin_until(lambda: controller.counters['commands'] == 1)
    assert controller.counters['limited'] == 1


@pytest.mark.parametrize('name, value, reason', [
    ('k_p_v', -1.0, 'out of range'),
    ('mode', 'turbo', 'mode must be one of computed_torque, inversion'),
    ('motor.max_duty', 0.0005, 'out of range'),
    ('robot.mass', math.nan, 'out of range'),
])
def test_bad_parameters_at_run_time_are_refused_and_old_values_kept(ros, dynamic_setup, name,
                                                                    value, reason):
    controller = dynamic_setup[0]
    before = controller.get_parameter(name).value
    result = controller.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful and reason in result.reason
    assert controller.get_parameter(name).value == before
    assert controller.settings.mode == 'computed_torque'


def test_cross_field_check_refuses_a_dead_band_above_max_duty(ros, dynamic_setup):
    controller = dynamic_setup[0]
    together = controller.set_parameters_atomically([Parameter('motor.deadband', value=0.5),
                                                     Parameter('motor.max_duty', value=0.4)])
    assert not together.successful and 'MotorParams.deadband_duty' in together.reason
    assert controller.get_parameter('motor.max_duty').value == 1.0
    # One at a time: the dead band is fine against max_duty 1, the new max_duty is not.
    first, second = controller.set_parameters([Parameter('motor.deadband', value=0.5),
                                               Parameter('motor.max_duty', value=0.4)])
    assert first.successful and not second.successful
    assert 'MotorParams.deadband_duty' in second.reason


def test_good_parameter_change_takes_effect(ros, dynamic_setup):
    controller = dynamic_setup[0]
    assert controller.set_parameters([Parameter('k_p_v', value=4.0)])[0].successful
    assert controller.settings.computed_torque.gains.k_p_v_1_s == 4.0
    # mode is live too: applied from the next command (and d starts learning afresh).
    assert controller.set_parameters([Parameter('mode', value='adaptive')])[0].successful
    assert controller.settings.mode == 'adaptive'


def test_an_integer_is_taken_for_a_double_from_p_a_file_and_param_set(ros, tmp_path):
    """As users type them: `-p real_time_factor:=2`, `mass: 10`, `ros2 param set ... 4`."""
    params = tmp_path / 'robot.yaml'
    params.write_text('/**:\n  ros__parameters:\n    robot:\n      mass: 10\n', encoding='utf-8')
    plant = ros.add(SimPlant(context=ros.context, cli_args=[
        '--ros-args', '-p', 'real_time_factor:=2', '-p', 'start.x:=1',
        '--params-file', str(params)]))
    for name, value in (('real_time_factor', 2.0), ('start.x', 1.0), ('robot.mass', 10.0)):
        assert plant.get_parameter(name).type_ == Parameter.Type.DOUBLE, name
        assert plant.get_parameter(name).value == value, name
    controller = ros.add(DynamicController(context=ros.context, parameter_overrides=[
        Parameter('robot.mass', value=9)]))
    assert controller.get_parameter('robot.mass').value == 9.0
    assert controller.set_parameters([Parameter('k_p_v', value=4)])[0].successful
    assert controller.get_parameter('k_p_v').type_ == Parameter.Type.DOUBLE
    assert controller.settings.computed_torque.gains.k_p_v_1_s == 4.0
    # A string stays refused: only an integer is a double's value too.
    assert not controller.set_parameters([Parameter('k_p_v', value='4')])[0].successful


@pytest.mark.parametrize('node_class, name, value', [
    (KinematicController, 'use_stamped', False), (KinematicController, 'frame_id', 'x'),
    (DynamicController, 'use_stamped', False),
    (DynamicController, 'battery_compensation', False)])
def test_a_start_only_parameter_refuses_a_live_change(ros, node_class, name, value):
    # Accepted and ignored would be a lie: `ros2 param set` must say it did nothing.
    node = ros.add(node_class(context=ros.context))
    before = node.get_parameter(name).value
    result = node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful and 'read-only' in result.reason
    assert node.get_parameter(name).value == before
    assert node.describe_parameter(name).read_only


def test_the_recorder_refuses_live_changes_it_would_ignore(ros, tmp_path):
    from wmr_control.nodes.recorder import Recorder
    recorder = ros.add(Recorder(context=ros.context, parameter_overrides=[
        Parameter('bag', value=str(tmp_path / 'bag'))]))
    result = recorder.set_parameters([Parameter('flush_period', value=2.0)])[0]
    assert not result.successful and 'reads its parameters at start only' in result.reason
    recorder.finalize()


def test_bad_parameters_at_start_are_errors(ros):
    with pytest.raises(InvalidParameterError, match='mode must be one of'):
        DynamicController(context=ros.context,
                          parameter_overrides=[Parameter('mode', value='turbo')])
    with pytest.raises(InvalidParameterValueException, match='k_x'):
        KinematicController(context=ros.context,
                            parameter_overrides=[Parameter('k_x', value=-3.0)])


def test_odometry_on_another_clock_than_the_reference_is_told_at_once(ros, capfd):
    # The reference on wall time (no use_sim_time), the odometry on a simulator's clock.
    ros.add(TrajectoryPublisher(context=ros.context, parameter_overrides=[
        Parameter('trajectory', value='circle')]))
    controller = ros.add(KinematicController(context=ros.context))
    driver = ros.node('test_sim_clock_odometry')
    odom_pub = driver.create_publisher(Odometry, 'odom', 10)
    commands = Collector(driver, TwistStamped, 'cmd_vel')
    assert ros.spin_until(lambda: odom_pub.get_subscription_count() > 0
                          and len(controller.references) > 0)
    publish_odometry(ros, driver, odom_pub, [10_000_000 * k for k in range(3)], spin_s=0.05)
    assert ros.spin_until(lambda: controller.clock_mismatch and len(commands) >= 1)
    assert all(command.twist.linear.x == 0.0 for command in commands.messages)
    assert 'use_sim_time' in capfd.readouterr().err


def test_stale_odometry_stops_the_kinematic_controller_once(ros):
    ros.add(TrajectoryPublisher(context=ros.context, parameter_overrides=[
        Parameter('trajectory', value='circle')]))
    controller = ros.add(KinematicController(context=ros.context, parameter_overrides=[
        Parameter('odom_timeout', value=0.3)]))
    driver = ros.node('test_odometry')
    odom_pub = driver.create_publisher(Odometry, 'odom', 10)
    commands = Collector(driver, TwistStamped, 'cmd_vel')
    assert ros.spin_until(lambda: odom_pub.get_subscription_count() > 0 and
                          controller.cmd_publisher.get_subscription_count() > 0 and
                          len(controller.references) > 0)
    publish_odometry(ros, driver, odom_pub, count=5, spin_s=0.02)
    assert ros.spin_until(lambda: len(commands) >= 5)
    assert all(command.twist.linear.x != 0.0 for command in commands.messages[:5])
    assert ros.spin_until(lambda: commands.last.twist.linear.x == 0.0, timeout_s=2.0)
    count = len(commands)
    ros.spin_for(0.4)
    assert len(commands) == count


def test_reference_path_is_latched_and_reference_runs_ahead(ros):
    publisher = ros.add(TrajectoryPublisher(context=ros.context, parameter_overrides=[
        Parameter('trajectory', value='square'), Parameter('path_spacing', value=1.0),
        Parameter('lookahead', value=0.2)]))
    ros.spin_for(0.2)
    late = ros.node('late_viewer')
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         reliability=ReliabilityPolicy.RELIABLE)
    paths = Collector(late, Path, 'reference_path', latched)
    references = Collector(late, Odometry, 'reference', QoSProfile(
        depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL,
        reliability=ReliabilityPolicy.RELIABLE))
    assert ros.spin_until(lambda: len(paths) == 1 and len(references) > 30)
    assert len(paths.last.poses) == 201 and paths.last.header.frame_id == 'odom'

    def lead_ns():
        newest = max(r.header.stamp.sec * 10**9 + r.header.stamp.nanosec
                     for r in references.messages)
        return newest - late.get_clock().now().nanoseconds
    assert ros.spin_until(lambda: lead_ns() > 0.15e9)
    assert publisher.trajectory.duration_s == 200.0


def test_sim_plant_publishes_rep_105_frames_and_the_clock(ros):
    sim = ros.add(SimPlant(context=ros.context, parameter_overrides=[
        Parameter('lockstep', value=False), Parameter('real_time_factor', value=20.0),
        Parameter('start.x', value=1.0)]))
    listener = ros.node('listener')
    odometry = Collector(listener, Odometry, 'odom')
    joints = Collector(listener, JointState, 'joint_states')
    clocks = Collector(listener, ClockMessage, '/clock')
    duty_pub = listener.create_publisher(Float64MultiArray, 'wheel_duty', 10)
    assert ros.spin_until(lambda: len(odometry) > 20 and len(joints) > 20 and len(clocks) > 20)
    duty_pub.publish(Float64MultiArray(data=[0.5, 0.5]))
    assert ros.spin_until(lambda: odometry.last.twist.twist.linear.x > 0.1)
    last = odometry.last
    assert (last.header.frame_id, last.child_frame_id) == ('odom', 'base_link')
    assert last.pose.pose.position.x > 1.0
    assert list(joints.last.name) == ['left_wheel_joint', 'right_wheel_joint']
    assert joints.last.velocity[0] == pytest.approx(joints.last.velocity[1])
    assert clocks.last.clock.sec * 10**9 + clocks.last.clock.nanosec >= sim.now_ns - 10**8
    # Without lockstep a command older than cmd_timeout is dropped: the robot coasts to rest.
    assert ros.spin_until(lambda: abs(odometry.last.twist.twist.linear.x) < 1e-3,
                          timeout_s=5.0)


def test_sim_plant_refuses_use_sim_time(ros):
    with pytest.raises(InvalidParameterError, match='owns the simulated clock'):
        SimPlant(context=ros.context, parameter_overrides=[Parameter('use_sim_time',
                                                                     value=True)])


def test_a_frame_prefix_reaches_every_frame_id_for_several_robots(ros):
    prefix = [Parameter('frame_prefix', value='robot1/')]
    ros.add(TrajectoryPublisher(context=ros.context, parameter_overrides=prefix + [
        Parameter('trajectory', value='circle')]))
    references = Collector(ros.node('test_frames'), Odometry, 'reference')
    assert ros.spin_until(lambda: len(references) > 0)
    assert references.last.header.frame_id == 'robot1/odom'
    plant = ros.add(SimPlant(context=ros.context, parameter_overrides=prefix))
    assert (plant.odom_frame, plant.base_frame) == ('robot1/odom', 'robot1/base_link')
    controller = ros.add(KinematicController(context=ros.context, parameter_overrides=prefix))
    assert controller._frame_id == 'robot1/base_link'


def test_sim_plant_says_at_start_what_it_simulates(ros, capfd):
    ros.add(SimPlant(context=ros.context, parameter_overrides=[
        Parameter('start.y', value=1.5), Parameter('robot.mass', value=14.3)]))
    err = capfd.readouterr().err
    assert 'dynamic plant, 100 Hz' in err and '1.5' in err and 'mass_kg=14.3' in err


def test_a_re_sent_odometry_is_answered_once(ros):
    ros.add(TrajectoryPublisher(context=ros.context, parameter_overrides=[
        Parameter('trajectory', value='circle')]))
    controller = ros.add(KinematicController(context=ros.context))
    driver = ros.node('test_odometry')
    odom_pub = driver.create_publisher(Odometry, 'odom', 10)
    commands = Collector(driver, TwistStamped, 'cmd_vel')
    assert ros.spin_until(lambda: odom_pub.get_subscription_count() > 0 and
                          controller.cmd_publisher.get_subscription_count() > 0 and
                          len(controller.references) > 0)
    publish_odometry(ros, driver, odom_pub, [driver.get_clock().now().nanoseconds] * 3)
    assert ros.spin_until(lambda: len(commands) >= 1)
    ros.spin_for(0.2)
    assert len(commands) == 1


def _trajectory_publisher_node(ros):
    driver = ros.node('test_planner')
    latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         reliability=ReliabilityPolicy.RELIABLE)
    return driver, driver.create_publisher(MultiDOFJointTrajectory, 'trajectory', latched)


def test_a_trajectory_message_gives_the_command_its_pose_and_accelerations(ros):
    """One standard message carries what the command needs; a new one replaces the rest."""
    from wmr_control.core.kanayama import tracking_error
    from wmr_control.core.trajectories import ReferenceSample
    controller = ros.add(KinematicController(context=ros.context))
    driver, trajectory_pub = _trajectory_publisher_node(ros)
    odom_pub = driver.create_publisher(Odometry, 'odom', 10)
    rates = Collector(driver, AccelStamped, 'cmd_accel')
    assert ros.spin_until(lambda: trajectory_pub.get_subscription_count() and
                          odom_pub.get_subscription_count() and
                          controller.accel_publisher.get_subscription_count())
    first = [ReferenceSample(t, t, 0.0, 0.0, 0.3, 0.2, 0.5, -0.4) for t in (0.0, 1.0, 2.0)]
    trajectory_pub.publish(trajectory_message(first, 4 * 10**9, 'odom'))   # t0 = 4 s
    # From t = 1 s on, another plan: the old points from there are dropped.
    later = [ReferenceSample(t, 10.0 + t, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0) for t in (1.0, 3.0)]
    trajectory_pub.publish(trajectory_message(later, 4 * 10**9, 'odom'))
    assert ros.spin_until(lambda: controller.references.exact(7 * 10**9) is not None)
    assert controller.references.exact(5 * 10**9).x_m == 11.0
    assert controller.references.exact(6 * 10**9) is None
    odom_pub.publish(fill_odometry(Odometry(), 4 * 10**9, 'odom', 'base_link',
                                   (-0.1, 0.05, 0.1), 0.25, 0.1))
    assert ros.spin_until(lambda: len(rates) == 1)
    reference = first[0]._replace(t_s=0.0)
    expected = controller.controller.command_rate(
        tracking_error((-0.1, 0.05, 0.1), reference.pose), reference, 0.25, 0.1, 0.0)
    assert (rates.last.accel.linear.x, rates.last.accel.angular.z) == pytest.approx(expected)


def test_a_trajectory_that_cannot_be_tracked_is_refused_with_a_reason(ros, capfd):
    from wmr_control.core.trajectories import ReferenceSample
    controller = ros.add(KinematicController(context=ros.context))
    driver, trajectory_pub = _trajectory_publisher_node(ros)
    assert ros.spin_until(lambda: trajectory_pub.get_subscription_count() > 0)
    backwards = trajectory_message([ReferenceSample(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                                    for t in (1.0, 0.5)], 0, 'odom')
    trajectory_pub.publish(backwards)
    assert ros.spin_until(lambda: controller.rejected_trajectories == 1)
    assert len(controller.references) == 0
    assert 'time_from_start must increase' in capfd.readouterr().err


def test_a_planner_node_drives_the_pipeline_along_its_own_trajectory(ros):
    """Not a built-in: an ellipse the test plans, sent whole as one message at sim time 0."""
    from wmr_control.core.trajectories import ReferenceSample
    sim = [Parameter('use_sim_time', value=True)]
    kinematic = ros.add(KinematicController(context=ros.context, parameter_overrides=sim))
    ros.add(DynamicController(context=ros.context, parameter_overrides=sim))
    a, b, omega = 1.2, 0.6, 0.25       # x = a sin(omega t), y = b (1 - cos(omega t))

    def sample(t):
        x, y = a * math.sin(omega * t), b * (1 - math.cos(omega * t))
        dx, dy = a * omega * math.cos(omega * t), b * omega * math.sin(omega * t)
        ddx, ddy = -a * omega ** 2 * math.sin(omega * t), b * omega ** 2 * math.cos(omega * t)
        dddx = -a * omega ** 3 * math.cos(omega * t)
        dddy = -b * omega ** 3 * math.sin(omega * t)
        speed2 = dx * dx + dy * dy
        speed = math.sqrt(speed2)
        w = (dx * ddy - dy * ddx) / speed2
        v_dot = (dx * ddx + dy * ddy) / speed
        w_dot = (dx * dddy - dy * dddx) / speed2 - 2 * w * v_dot / speed
        return ReferenceSample(t, x, y, math.atan2(dy, dx), speed, w, v_dot, w_dot)
    plan = [sample(k * 0.02) for k in range(int(30.0 / 0.02) + 1)]
    driver, trajectory_pub = _trajectory_publisher_node(ros)
    errors = Collector(driver, Vector3Stamped, 'tracking_error', 5000)
    plant = ros.add(SimPlant(context=ros.context, parameter_overrides=[
        Parameter('real_time_factor', value=0.0), Parameter('autostart', value=False)]))
    assert ros.spin_until(lambda: trajectory_pub.get_subscription_count() > 0
                          and plant.odom_publisher.get_subscription_count() > 0
                          and kinematic.error_publisher.get_subscription_count() > 0)
    trajectory_pub.publish(trajectory_message(plan, 0, 'odom'))
    ros.spin_for(0.2)
    plant.start()
    assert ros.spin_until(lambda: errors.messages and errors.last.header.stamp.sec >= 25,
                          timeout_s=120.0)
    settled = [math.hypot(e.vector.x, e.vector.y) for e in errors.messages
               if e.header.stamp.sec >= 5]
    rms = math.sqrt(sum(value * value for value in settled) / len(settled))
    assert rms < 0.001, rms


def test_a_measured_battery_voltage_is_used_in_the_duty_map(ros, dynamic_setup):
    from sensor_msgs.msg import BatteryState
    controller, node, publishers, duty, _ = dynamic_setup
    battery = node.create_publisher(BatteryState, 'battery', 10)
    _publish_measurement_and_command(node, *publishers)
    assert ros.spin_until(lambda: len(duty) >= 1, 5.0)
    nominal = duty.last.data[0]
    assert ros.spin_until(lambda: battery.get_subscription_count() > 0, 5.0)
    battery.publish(BatteryState(voltage=9.0, present=True))
    assert ros.spin_until(lambda: controller.battery_V == 9.0, 5.0)
    count = len(duty)
    _publish_measurement_and_command(node, *publishers)
    assert ros.spin_until(lambda: len(duty) > count, 5.0)
    # The same torque asks 12/9 as much duty of a battery that has sagged to 9 V.
    assert duty.last.data[0] == pytest.approx(nominal * 12.0 / 9.0, rel=1e-9)


def test_a_robots_trajectory_starts_its_delay_after_the_pipeline_is_built(ros, monkeypatch):
    # Building takes a while (a long path's timing took seconds): on a robot's clock that
    # must not eat the start delay, or the robot starts behind its reference and races it
    # (the hidden path through the firmware: 360 mm RMS, 20 % of the time saturated).
    from wmr_control.cli.tracker import Tracker
    from wmr_control.nodes import trajectory_publisher
    make_trajectory = trajectory_publisher.make_trajectory

    def slow_planner(*args, **kwargs):
        time.sleep(1.0)
        return make_trajectory(*args, **kwargs)
    monkeypatch.setattr(trajectory_publisher, 'make_trajectory', slow_planner)
    tracker = ros.add(Tracker(context=ros.context, parameter_overrides=[
        Parameter('backend', value='serial'), Parameter('port', value='/nonexistent/tty'),
        Parameter('trajectory', value='circle'), Parameter('start_delay', value=1.5)]))
    for node in tracker.build_pipeline():
        ros.add(node)
    built_ns = tracker.get_clock().now().nanoseconds
    publisher = next(node for node in tracker.pipeline.nodes
                     if isinstance(node, TrajectoryPublisher))
    # One build: the tracker reports against the trajectory the publisher publishes.
    assert tracker.trajectory is publisher.trajectory
    assert tracker.t0_ns == publisher.start_ns
    # What follows the publisher's start (the other nodes) is quick.
    assert 1.5 - 0.5 <= (tracker.t0_ns - built_ns) * 1e-9 <= 1.5


def test_a_robots_run_starts_half_a_second_after_the_link_is_up_if_that_is_sooner(
        ros, monkeypatch):
    """start_delay (3 s) is the most a robot waits: once all is heard and up, 0.5 s."""
    from wmr_control.cli.tracker import START_MARGIN_S, Tracker
    tracker = ros.add(Tracker(context=ros.context, parameter_overrides=[
        Parameter('backend', value='serial'), Parameter('port', value='/nonexistent/tty'),
        Parameter('trajectory', value='circle'), Parameter('start_delay', value=5.0)]))
    for node in tracker.build_pipeline():
        ros.add(node)
    pipeline = tracker.pipeline
    publisher = pipeline.trajectory_publisher
    paths = Collector(ros.node('viewer'), Path, 'reference_path', QoSProfile(
        depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
        reliability=ReliabilityPolicy.RELIABLE))
    first_t0 = tracker.t0_ns
    monkeypatch.setattr(pipeline, 'connected', lambda: True)
    tracker.start_callback()                          # the link is not up: no change
    assert tracker.t0_ns == publisher.start_ns == first_t0
    pipeline.bridge.link.connected = True
    pipeline.bridge.stats['telemetry'] = 1
    now = tracker.get_clock().now().nanoseconds
    tracker.start_callback()
    assert tracker.t0_ns == publisher.start_ns == pipeline.t0_ns
    assert now + START_MARGIN_S * 1e9 <= tracker.t0_ns < first_t0 - 4e9
    assert ros.spin_until(lambda: len(paths) and stamp_to_ns(paths.last.header.stamp)
                          == tracker.t0_ns)
    assert tracker.start_timer.is_canceled()
    pipeline.bridge.link.connected = False
    # Once its samples are out, t = 0 stays where it is.
    assert ros.spin_until(lambda: publisher._next_index > 0, 5.0)
    assert not publisher.start_at(tracker.t0_ns - 10**8)


def test_trajectory_publisher_starts_its_delay_after_it_has_started(ros):
    before_ns = ros.node('test_clock').get_clock().now().nanoseconds
    publisher = ros.add(TrajectoryPublisher(context=ros.context, parameter_overrides=[
        Parameter('trajectory', value='circle'), Parameter('start_delay', value=2.5)]))
    after_ns = publisher.get_clock().now().nanoseconds
    assert before_ns + 2.5e9 <= publisher.start_ns <= after_ns + 2.5e9


def test_odometry_counted_over_its_period_lags_half_of_it_behind_a_drivers_profile(ros):
    controller = ros.add(DynamicController(context=ros.context, parameter_overrides=[
        Parameter('odom_speeds', value='period_mean'), Parameter('odom_rate', value=50.0),
        Parameter('cmd_vel.link_delay', value=0.01)]))
    assert controller.settings.reference.measurement_lag_s == pytest.approx(0.01 + 0.5 / 50.0)


@pytest.mark.parametrize('hangs', [True, False], ids=['hanging', 'clean'])
def test_a_shutdown_that_hangs_ends_the_process_with_every_threads_traceback(hangs, ros_domain):
    script = '\n'.join([
        'import sys, time',
        'from rclpy.node import Node',
        'from wmr_control.ros import runtime as ros_runtime',
        'ros_runtime.SHUTDOWN_TIMEOUT_S = 1.0',
        'class Stuck(Node):',
        '    def stop(self):',
        f'        time.sleep(60.0 if {hangs} else 0.0)',
        'context = ros_runtime.init_context([])',
        "ros_runtime.spin_nodes(context, [Stuck('stuck', context=context)], until=lambda: True)",
        'time.sleep(2.0)    # the watchdog is off once the shutdown is over',
        "print('exited cleanly')"])
    started = time.monotonic()
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            timeout=60)
    if hangs:
        assert result.returncode == 1 and time.monotonic() - started < 30
        assert 'in stop' in result.stderr and 'exited cleanly' not in result.stdout
    else:
        assert result.returncode == 0 and 'exited cleanly' in result.stdout, result.stderr


def test_a_background_node_busy_in_a_callback_is_finalized_only_after_it(ros_domain):
    """The recorder's thread can be writing a backlog when the run ends: its bag closes after.

    The callback takes 6 s, longer than the 5 s a stop once waited before finalizing anyway.
    """
    script = '\n'.join([
        'import time',
        'from rclpy.node import Node',
        'from wmr_control.ros import runtime as ros_runtime',
        'ros_runtime.SHUTDOWN_TIMEOUT_S = 10.0',
        'class Busy(Node):',
        '    inside = False',
        '    def __init__(self, **kwargs):',
        "        super().__init__('busy', **kwargs)",
        '        self.create_timer(0.01, self.timer_callback)',
        '    def timer_callback(self):',
        '        self.inside = True',
        '        time.sleep(6.0)',
        '        self.inside = False',
        '    def finalize(self):',
        "        print('finalized', 'inside' if self.inside else 'after', flush=True)",
        'context = ros_runtime.init_context([])',
        'busy = Busy(context=context)',
        'spinner = ros_runtime.BackgroundSpinner(context, busy).start()',
        'ros_runtime.spin_nodes(context, [], until=lambda: busy.inside, background=[spinner])'])
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ['finalized', 'after'], result.stdout


def test_a_signal_while_a_node_starts_stops_it_cleanly(ros_domain):
    # The viewer's port opens in its __init__: a test that signalled it then had its
    # KeyboardInterrupt swallowed inside an rclpy call, and the process never ended.
    script = '\n'.join([
        'import sys, time',
        'from rclpy.node import Node',
        'from wmr_control.ros import runtime as ros_runtime',
        'class Slow(Node):',
        '    def __init__(self, **kwargs):',
        "        super().__init__('slow', **kwargs)",
        "        print('starting', flush=True)",
        '        time.sleep(3.0)',
        '    def stop(self):',
        "        print('stopped', flush=True)",
        'sys.exit(ros_runtime.run_node(Slow, []))'])
    process = subprocess.Popen([sys.executable, '-c', script], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == 'starting'
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=30)
    assert process.returncode == 0 and 'Traceback' not in err, err
    assert 'stopped' in out                     # the stop path: zero commands first


def test_a_simulation_that_passes_its_end_without_its_last_step_ends_and_says_so(ros):
    from wmr_control.cli.tracker import Tracker
    tracker = ros.add(Tracker(context=ros.context, parameter_overrides=[
        Parameter('duration', value=1.0)]))
    tracker.build_pipeline()
    assert not tracker.finished()
    tracker._latest_ns = tracker.end_ns + 1_000_000_000       # the last step may be on its way
    assert not tracker.finished()
    tracker._latest_ns = tracker.end_ns + 2_100_000_000       # it was lost
    assert tracker.finished() and tracker.timed_out


@pytest.mark.parametrize('kind', ['PoseStamped', 'PoseWithCovarianceStamped', 'Odometry'])
def test_an_external_pose_moves_the_tracked_pose_into_its_frame(ros, other_participant, kind):
    """Motion capture (PoseStamped), AMCL (PoseWithCovarianceStamped) or a localizer (Odometry).

    With a time constant of 0 (a raw correction) the tracked pose is the external one at its
    stamp, carried on by the odometry; the tracking error is taken from there.
    """
    import geometry_msgs.msg
    from wmr_control.core.kanayama import tracking_error
    from wmr_control.core.trajectories import ReferenceSample
    from wmr_control.ros.convert import yaw_to_quaternion
    msg_type = Odometry if kind == 'Odometry' else getattr(geometry_msgs.msg, kind)
    controller = ros.add(KinematicController(context=ros.context, parameter_overrides=[
        Parameter('external_pose', value='mocap'),
        Parameter('external_pose.time_constant', value=0.0)]))
    driver, trajectory_pub = _trajectory_publisher_node(ros)
    odom_pub = driver.create_publisher(Odometry, 'odom', 10)
    # In a participant of its own, as a mocap driver is: one participant cannot have a
    # topic of two types (the controller's first reader is a PoseStamped one).
    mocap_pub = other_participant.node('mocap_driver').create_publisher(msg_type, 'mocap', 10)
    errors = Collector(driver, Vector3Stamped, 'tracking_error')
    # The controller reads the type the publisher has (its first guess: PoseStamped).
    assert ros.spin_until(lambda: trajectory_pub.get_subscription_count() and
                          odom_pub.get_subscription_count() and
                          mocap_pub.get_subscription_count() and
                          controller.error_publisher.get_subscription_count(), 10.0)
    first = [ReferenceSample(t, t, 0.0, 0.0, 0.3, 0.2, 0.5, -0.4) for t in (0.0, 1.0, 2.0)]
    trajectory_pub.publish(trajectory_message(first, 4 * 10**9, 'odom'))
    assert ros.spin_until(lambda: controller.references.exact(6 * 10**9) is not None)
    external = msg_type()
    external.header.stamp = ns_to_stamp(4 * 10**9)
    external.header.frame_id = 'map'
    pose = external.pose.pose if kind != 'PoseStamped' else external.pose
    pose.position.x, pose.position.y = 0.2, 0.1
    pose.orientation = yaw_to_quaternion(0.05)
    mocap_pub.publish(external)                 # before any odometry of its time: ignored
    assert ros.spin_until(lambda: controller.external_ignored == 1)
    publish_odometry(ros, driver, odom_pub, [4 * 10**9], pose=(0.0, 0.0, 0.0))
    assert ros.spin_until(lambda: len(errors) == 1)
    mocap_pub.publish(external)
    assert ros.spin_until(lambda: controller.correction.updates == 1)
    publish_odometry(ros, driver, odom_pub, [4 * 10**9 + 500_000_000], pose=(0.0, 0.0, 0.0))
    assert ros.spin_until(lambda: len(errors) == 2)
    expected = tracking_error((0.2, 0.1, 0.05),
                              controller.references.at(4 * 10**9 + 500_000_000).pose)
    vector = errors.last.vector
    assert (vector.x, vector.y, vector.z) == pytest.approx(expected, abs=1e-9)
    assert controller.external_subscription.msg_type is msg_type
    # A restarted simulation (odometry back in time): its external poses still match.
    publish_odometry(ros, driver, odom_pub, [1 * 10**9], pose=(0.0, 0.0, 0.0))
    assert ros.spin_until(lambda: controller._last_answered_ns == 1 * 10**9)
    external.header.stamp = ns_to_stamp(1 * 10**9)
    mocap_pub.publish(external)
    assert ros.spin_until(lambda: controller.correction.updates == 2)
    assert controller.external_ignored == 1
