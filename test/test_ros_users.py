"""Where ROS users connect: /tf and the robot description, planners, teleop, several robots.

In-process nodes over real DDS, each test in a context and domain of its own, bounded waits.
Each test plays the consumer as it really behaves: a tf listener reading /tf, a planner
publishing with default QoS, teleop sending unstamped Twist.
"""

import math
from pathlib import Path
import shlex
import subprocess
import sys
import time
import xml.etree.ElementTree as ElementTree

from geometry_msgs.msg import Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from tf2_msgs.msg import TFMessage
from trajectory_msgs.msg import MultiDOFJointTrajectory

from bench.bench_path import backing_into_a_bay
from conftest import REPO
from ros_helpers import Collector, interrupt, RosHarness
from wmr_control.core.trajectories import ReferenceSample
from wmr_control.nodes.dynamic_controller import (DynamicController, MAX_SHAPING_STEP_S, Settings,
                                                  SPECS)
from wmr_control.nodes.kinematic_controller import KinematicController
from wmr_control.ros import params as ros_params
from wmr_control.ros.convert import (fill_odometry, ns_to_stamp, odometry_pose, stamp_to_ns,
                                     trajectory_message)
from wmr_sim.sim_plant import SimPlant


@pytest.fixture
def ros(ros_domain):
    harness = RosHarness(ros_domain)
    yield harness
    harness.close()


def free_running_plant(ros, *extra):
    """Start a sim_plant stepping on its own (no lockstep), five times real time."""
    return ros.add(SimPlant(context=ros.context, parameter_overrides=[
        Parameter('lockstep', value=False), Parameter('real_time_factor', value=5.0),
        Parameter('start.x', value=1.0), Parameter('start.theta', value=0.5),
        Parameter('cmd_timeout', value=60.0), *extra]))


def test_sim_plant_puts_the_odometry_on_tf_at_its_stamp_with_the_frame_prefix(ros):
    free_running_plant(ros, Parameter('frame_prefix', value='robot1/'))
    listener = ros.node('tf_listener')
    transforms = Collector(listener, TFMessage, '/tf', QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE))
    odometry = Collector(listener, Odometry, 'odom', 100)
    duty = listener.create_publisher(Float64MultiArray, 'wheel_duty', 10)
    assert ros.spin_until(lambda: len(odometry) > 2)
    duty.publish(Float64MultiArray(data=[0.3, 0.5]))       # it turns: x, y and yaw change
    assert ros.spin_until(lambda: len(odometry) > 60 and len(transforms) > 60, 20.0)
    by_stamp = {}
    for message in transforms.messages:
        for transform in message.transforms:
            by_stamp[stamp_to_ns(transform.header.stamp)] = transform
    matched = 0
    for odom in odometry.messages:
        transform = by_stamp.get(stamp_to_ns(odom.header.stamp))
        if transform is None:
            continue
        matched += 1
        assert transform.header.frame_id == 'robot1/odom' == odom.header.frame_id
        assert transform.child_frame_id == 'robot1/base_link' == odom.child_frame_id
        pose = odom.pose.pose
        assert (transform.transform.translation.x, transform.transform.translation.y) == \
            (pose.position.x, pose.position.y)
        assert transform.transform.rotation == pose.orientation
    assert matched >= 0.9 * len(odometry)
    last = odometry.last.pose.pose
    assert math.hypot(last.position.x - 1.0, last.position.y) > 0.01    # it moved


def test_enable_odom_tf_false_leaves_tf_alone(ros):
    free_running_plant(ros, Parameter('enable_odom_tf', value=False))
    listener = ros.node('tf_listener')
    transforms = Collector(listener, TFMessage, '/tf', 100)
    odometry = Collector(listener, Odometry, 'odom', 100)
    assert ros.spin_until(lambda: len(odometry) > 20, 20.0)
    assert len(transforms) == 0


def test_the_robot_description_is_latched_and_names_the_joints_of_joint_states(ros):
    free_running_plant(ros, Parameter('frame_prefix', value='robot1/'),
                       Parameter('robot.wheel_radius', value=0.04))
    late = ros.node('late_joiner')
    joints = Collector(late, JointState, 'joint_states', 100)
    assert ros.spin_until(lambda: len(joints) > 5, 20.0)
    # Joins after the one publication, as RViz or robot_state_publisher may.
    description = Collector(late, String, 'robot_description', QoSProfile(
        depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
        reliability=ReliabilityPolicy.RELIABLE))
    assert ros.spin_until(lambda: len(description) == 1, 10.0)
    robot = ElementTree.fromstring(description.last.data)
    links = {link.get('name') for link in robot.iter('link')}
    assert 'robot1/base_link' in links
    joint_names = {joint.get('name') for joint in robot.iter('joint')}
    assert set(joints.last.name) <= joint_names
    wheels = [joint for joint in robot.iter('joint') if joint.get('name') in joints.last.name]
    for joint in wheels:
        # Continuous about y: robot_state_publisher turns the wheels by joint_states.
        assert joint.get('type') == 'continuous'
        assert joint.find('axis').get('xyz') == '0 1 0'
        assert joint.find('parent').get('link') == 'robot1/base_link'
        child = joint.find('child').get('link')
        cylinder = next(link for link in robot.iter('link') if link.get('name') == child) \
            .find('visual/geometry/cylinder')
        assert float(cylinder.get('radius')) == 0.04


# Planners ----------------------------------------------------------------------------------

def straight_plan(speed: float = 0.1):
    """Give a plan along x at ``speed`` for 5 s (the tracked point's samples)."""
    return [ReferenceSample(t, speed * t, 0.0, 0.0, speed, 0.0, 0.0, 0.0)
            for t in (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)]


def drive_one_odometry(ros, controller, planner, odom_pub, errors, stamp_ns, pose):
    """Publish one odometry at ``stamp_ns``; give the tracking error the controller answers."""
    count = len(errors)
    odom_pub.publish(fill_odometry(Odometry(), stamp_ns, 'odom', 'base_link', pose, 0.1, 0.0))
    assert ros.spin_until(lambda: len(errors) > count, 5.0), 'no answer to the odometry'
    return errors.last


def test_a_planner_publishing_with_the_default_qos_drives_the_controller(ros):
    """`ros2 topic pub --once /trajectory ...` offers reliable, volatile, depth 10."""
    controller = ros.add(KinematicController(context=ros.context))
    planner = ros.node('planner')
    trajectory_pub = planner.create_publisher(MultiDOFJointTrajectory, 'trajectory', 10)
    odom_pub = planner.create_publisher(Odometry, 'odom', 10)
    errors = Collector(planner, Vector3Stamped, 'tracking_error', 100)
    assert ros.spin_until(lambda: trajectory_pub.get_subscription_count() >= 1
                          and odom_pub.get_subscription_count()
                          and controller.error_publisher.get_subscription_count())
    trajectory_pub.publish(trajectory_message(straight_plan(), 10**9, 'odom'))   # t0 = 1 s
    assert ros.spin_until(lambda: controller.references.exact(3 * 10**9) is not None, 5.0)
    # At t = 2 s the plan is at x = 0.2: a robot at x = 0.15 is 5 cm behind.
    error = drive_one_odometry(ros, controller, planner, odom_pub, errors, 3 * 10**9,
                               (0.15, 0.0, 0.0))
    assert (error.vector.x, error.vector.y) == pytest.approx((0.05, 0.0), abs=1e-12)


def test_a_late_controller_still_gets_the_plan_a_latched_publisher_sent(ros):
    """trajectory_publisher's stretches are transient local: a controller started later."""
    planner = ros.node('latched_planner')
    trajectory_pub = planner.create_publisher(MultiDOFJointTrajectory, 'trajectory', QoSProfile(
        depth=50, durability=DurabilityPolicy.TRANSIENT_LOCAL,
        reliability=ReliabilityPolicy.RELIABLE))
    trajectory_pub.publish(trajectory_message(straight_plan(), 10**9, 'odom'))
    ros.spin_for(0.2)
    controller = ros.add(KinematicController(context=ros.context))
    taken = []
    original = controller.references.replace_from
    controller.references.replace_from = lambda points: (taken.append(len(points)),
                                                         original(points))
    assert ros.spin_until(lambda: controller.references.exact(3 * 10**9) is not None, 5.0)
    # Both readers match a transient-local writer; the message is taken once.
    trajectory_pub.publish(trajectory_message(straight_plan(0.2)[2:], 10**9, 'odom'))
    assert ros.spin_until(lambda: controller.references.exact(3 * 10**9).x_m == 0.4, 5.0)
    ros.spin_for(0.3)
    assert taken == [6, 4]


def test_a_publisher_the_controller_cannot_read_is_reported(ros, capfd):
    """A best-effort planner never matches a reliable reader: the controller says so."""
    ros.add(KinematicController(context=ros.context))
    planner = ros.node('best_effort_planner')
    planner.create_publisher(MultiDOFJointTrajectory, 'trajectory', QoSProfile(
        depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))

    def reported():
        err = capfd.readouterr().err
        reported.text += err
        return 'QoS this node cannot read (RELIABILITY' in reported.text
    reported.text = ''
    assert ros.spin_until(reported, 10.0), reported.text


# Teleop ------------------------------------------------------------------------------------

class TwoParticipants:
    """The controller in one context, the driver in another: two participants.

    rcl refuses a second type on one topic within one participant, and a teleop process is
    a participant of its own. Both spin in turn; every wait is bounded.
    """

    def __init__(self, ros, domain):
        self.ros = ros
        self.driver_ros = RosHarness(domain)

    def spin_until(self, condition, timeout_s=10.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            self.ros.executor.spin_once(timeout_sec=0.005)
            self.driver_ros.executor.spin_once(timeout_sec=0.005)
        return condition()

    def spin_for(self, seconds):
        self.spin_until(lambda: False, seconds)


@pytest.fixture
def teleop(ros, ros_domain):
    both = TwoParticipants(ros, ros_domain)
    yield both
    both.driver_ros.close()


def teleop_setup(teleop, msg_type):
    """Start a dynamic_controller with its defaults, and a driver of that cmd_vel type."""
    controller = teleop.ros.add(DynamicController(context=teleop.ros.context))
    driver = teleop.driver_ros.node('teleop_twist_keyboard')
    cmd_pub = driver.create_publisher(msg_type, 'cmd_vel', 10)
    odom_pub = driver.create_publisher(Odometry, 'odom', 10)
    duty = Collector(driver, Float64MultiArray, 'wheel_duty', 100)
    return controller, driver, cmd_pub, odom_pub, duty


def expected_driver_duties(controller, stamps_ns, v_c, w_c, v, w):
    """Give the [left, right] duties the core gives a driver's held command at these stamps.

    A fresh shaped reference (core/shaping.py) and the driver's law of the node's settings,
    stepped from rest by the stamps' differences: what dynamic_controller must have done.
    """
    settings = Settings(ros_params.values(controller, SPECS))
    duties, saturated, last = [], False, None
    for stamp in stamps_ns:
        dt = 0.0 if last is None else min((stamp - last) * 1e-9, MAX_SHAPING_STEP_S)
        last = stamp
        ref = settings.reference.step(v_c, w_c, v, w, dt, saturated)
        command = settings.driver_law.command(ref.v_m_s, ref.w_rad_s, ref.v_dot_m_s2,
                                              ref.w_dot_rad_s2, v, w)
        saturated = command.saturated
        duties.append([command.duty_left, command.duty_right])
    return duties


@pytest.mark.parametrize('msg_type', [Twist, TwistStamped], ids=['Twist', 'TwistStamped'])
def test_cmd_vel_of_either_type_drives_the_dynamic_controller_unconfigured(teleop, msg_type):
    """teleop_twist_keyboard sends Twist; a TwistStamped driver may leave the stamp zero."""
    controller, driver, cmd_pub, odom_pub, duty = teleop_setup(teleop, msg_type)
    # Every answer from the first is compared: both collectors must hear the controller
    # before the first command (a torque collector matched late, on a loaded host, missed the
    # first answer and the duties were compared with the stamps one answer on).
    torques = Collector(driver, JointState, 'wheel_torque', 1000)
    assert teleop.spin_until(lambda: cmd_pub.get_subscription_count() > 0
                             and odom_pub.get_subscription_count() > 0
                             and duty.hears(controller.duty_publisher)
                             and torques.hears(controller.torque_publisher),
                             10.0), "the controller never subscribed to the publisher's type"
    assert controller.cmd_vel_subscription.msg_type is msg_type
    command = msg_type()
    twist = command if msg_type is Twist else command.twist     # stamp left at zero
    twist.linear.x, twist.angular.z = 0.2, 0.3

    def odometry_callback():       # the robot's odometry streams at 100 Hz
        odom_pub.publish(fill_odometry(Odometry(), driver.get_clock().now().nanoseconds, 'odom',
                                       'base_link', (0.0, 0.0, 0.0), 0.15, 0.1))
    driver.create_timer(0.01, odometry_callback)
    for _ in range(10):      # 10 Hz, as teleop sends
        count = len(duty)
        cmd_pub.publish(command)
        assert teleop.spin_until(lambda: len(duty) > count, 2.0), 'a command went unanswered'
        teleop.spin_for(0.1)
    # Every answer is the core's shaped reference and driver's law at its stamp, the
    # profile starting at the measured velocity (the step is not applied at once).
    assert teleop.spin_until(lambda: len(duty.messages) == len(torques.messages), 2.0)
    stamps = [stamp_to_ns(message.header.stamp) for message in torques.messages]
    expected = expected_driver_duties(controller, stamps, 0.2, 0.3, 0.15, 0.1)
    assert len(duty.messages) == len(expected)
    for got, want in zip(duty.messages, expected):
        assert list(got.data) == pytest.approx(want, abs=1e-12)
    # No cmd_accel can belong to an unstamped command: none is waited for, none is missing.
    assert controller.counters['missing_feedforward'] == 0
    assert controller.counters['timeouts'] == 0
    # Held between commands: the loop ran at the odometry's 100 Hz, not teleop's 10 Hz,
    # each answer stamped with the odometry it answers.
    assert controller.counters['commands'] >= 60
    answered = [stamp_to_ns(message.header.stamp) for message in torques.messages[-30:]]
    assert all(later > earlier for earlier, later in zip(answered, answered[1:]))


def test_both_types_on_cmd_vel_read_the_stamped_one_and_say_so(teleop, capfd):
    controller, driver, twist_pub, _, _ = teleop_setup(teleop, Twist)
    other = teleop.ros.node('a_stamped_driver')        # in a participant of its own
    other.create_publisher(TwistStamped, 'cmd_vel', 10)

    def warned():
        warned.text += capfd.readouterr().err
        return 'publishers of both Twist and TwistStamped' in warned.text
    warned.text = ''
    assert teleop.spin_until(warned, 10.0), warned.text
    assert controller.cmd_vel_subscription.msg_type is TwistStamped


def readme_base_commands():
    """Give the `.venv/bin/...` lines of the README's "Use it with RViz, teleop and Nav2"."""
    text = (REPO / 'README.md').read_text()
    section = text.split('## Use it with RViz, teleop and Nav2', 1)[1].split('\n## ', 1)[0]
    block = section.split('```bash', 1)[1].split('```', 1)[0]
    return [shlex.split(line) for line in block.splitlines() if line.startswith('.venv/bin/')]


@pytest.mark.serial   # sim_plant free-running at real time: a loaded core starves teleop
def test_teleop_drives_the_simulated_base_started_as_the_readme_says(ros_domain):
    """The README's processes, and a teleop's Twist at 10 Hz from another participant."""
    scripts = {'sim_plant': 'wmr_sim.sim_plant',
               'dynamic_controller': 'wmr_control.nodes.dynamic_controller'}
    commands = readme_base_commands()
    assert [Path(words[0]).name for words in commands] == list(scripts)
    processes = [subprocess.Popen([sys.executable, '-m', scripts[Path(words[0]).name]]
                                  + words[1:], cwd=REPO, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True) for words in commands]
    ros = RosHarness(ros_domain)
    try:
        teleop = ros.node('teleop_twist_keyboard')
        cmd_pub = teleop.create_publisher(Twist, 'cmd_vel', 10)
        odometry = Collector(teleop, Odometry, 'odom', 1000)
        command = Twist()
        command.linear.x, command.angular.z = 0.2, 0.3
        teleop.create_timer(0.1, lambda: cmd_pub.publish(command))
        assert ros.spin_until(lambda: len(odometry) and odometry.last.header.stamp.sec >= 4,
                              60.0), [process.poll() for process in processes]
        twist = odometry.last.twist.twist
        assert twist.linear.x == pytest.approx(0.2, rel=0.05)
        assert twist.angular.z == pytest.approx(0.3, rel=0.05)
    finally:
        results = interrupt(processes)
        ros.close()
    for _, err, code in results:
        assert code == 0, err[-2000:]


def test_a_lockstep_plant_before_its_first_command_steps_on_without_a_warning(ros, capfd):
    """A launch under load starts the controllers seconds after sim_plant: not a fault.

    It must step on (not wait for ever): a controller answers each odometry stamp once, so
    one that answered stamp 0 before the rest of the pipeline listened needs a new stamp.
    """
    ros.add(SimPlant(context=ros.context, parameter_overrides=[
        Parameter('real_time_factor', value=0.0), Parameter('lockstep_timeout', value=0.05)]))
    controller = ros.node('late_controller')
    odometry = Collector(controller, Odometry, 'odom', 1000)
    assert ros.spin_until(lambda: len(odometry) and stamp_to_ns(odometry.last.header.stamp) > 0,
                          5.0)
    err = capfd.readouterr().err
    assert 'no wheel command yet' in err and '[WARN]' not in err
    duty = controller.create_publisher(Float64MultiArray, 'wheel_duty', 10)
    assert ros.spin_until(lambda: duty.get_subscription_count() > 0)
    duty.publish(Float64MultiArray(data=[0.0, 0.0]))
    ros.spin_for(0.5)                       # then, once commands came, a silence is warned
    assert ros.spin_until(lambda: 'no wheel command for' in capfd.readouterr().err, 5.0)


def test_a_cmd_accel_that_never_matches_makes_only_the_first_command_wait(teleop):
    """A stamped driver and a cmd_accel publisher of its own, stamped otherwise."""
    from geometry_msgs.msg import AccelStamped
    controller, driver, cmd_pub, odom_pub, duty = teleop_setup(teleop, TwistStamped)
    accel_pub = driver.create_publisher(AccelStamped, 'cmd_accel', 10)
    assert teleop.spin_until(lambda: cmd_pub.get_subscription_count() > 0
                             and accel_pub.get_subscription_count() > 0
                             and controller.duty_publisher.get_subscription_count() > 0, 10.0)

    def odometry_callback():
        odom_pub.publish(fill_odometry(Odometry(), driver.get_clock().now().nanoseconds, 'odom',
                                       'base_link', (0.0, 0.0, 0.0), 0.15, 0.1))
    driver.create_timer(0.01, odometry_callback)
    waits = []
    for _ in range(8):
        now = driver.get_clock().now().nanoseconds
        accel = AccelStamped()
        accel.header.stamp = ns_to_stamp(now - 10**9)       # never a command's stamp
        accel_pub.publish(accel)
        command = TwistStamped()
        command.header.stamp = ns_to_stamp(now)
        command.twist.linear.x = 0.2
        count = len(duty)
        sent = time.monotonic()
        cmd_pub.publish(command)
        assert teleop.spin_until(lambda: len(duty) > count, 2.0)
        waits.append(time.monotonic() - sent)
        teleop.spin_for(0.1)
    # None waits out feedforward_wait (0.1 s) for the stray cmd_accel (the first may wait
    # for the first odometry to arrive at all).
    assert max(waits[1:]) < 0.05, waits


@pytest.mark.serial      # it counts answers per second of the host's clock
def test_a_20_hz_stamped_driver_is_answered_at_once_and_at_every_odometry(teleop):
    # Nav2's controller server in Jazzy: TwistStamped at 20 Hz, stamped on its own clock.
    # Each command had waited for a cmd_accel until the next one came: the loop ran at 20 Hz,
    # each command 50 ms late.
    controller, driver, cmd_pub, odom_pub, duty = teleop_setup(teleop, TwistStamped)
    answers = {}    # wheel_torque stamp -> when it came (an answer to a command has its stamp)
    driver.create_subscription(JointState, 'wheel_torque', lambda msg: answers.setdefault(
        stamp_to_ns(msg.header.stamp), time.monotonic()), 100)
    # Every link discovered first: a first command before the odometry's reader has
    # matched waits for discovery, not for the controller (69 ms, seen).
    assert teleop.spin_until(lambda: cmd_pub.get_subscription_count() > 0
                             and odom_pub.get_subscription_count() > 0
                             and controller.duty_publisher.get_subscription_count() > 0, 10.0)
    driver.create_timer(0.01, lambda: odom_pub.publish(fill_odometry(
        Odometry(), driver.get_clock().now().nanoseconds, 'odom', 'base_link', (0.0, 0.0, 0.0),
        0.1, 0.0)))
    sent = {}

    def command_callback():
        command = TwistStamped()
        now = driver.get_clock().now().nanoseconds
        command.header.stamp = ns_to_stamp(now)
        command.twist.linear.x = 0.3
        sent[now] = time.monotonic()
        cmd_pub.publish(command)
    driver.create_timer(0.05, command_callback)
    teleop.spin_for(0.5)
    count, started = len(duty), time.monotonic()
    teleop.spin_for(1.0)
    rate = (len(duty) - count) / (time.monotonic() - started)
    assert rate >= 85.0, rate                   # the odometry's 100 Hz, not the driver's 20
    assert controller.counters['missing_feedforward'] == 0
    # Each command is answered by the first odometry after it (10 ms apart), not when the
    # next command comes (50 ms).
    waits = [answers[stamp] - at for stamp, at in sent.items() if stamp in answers]
    assert len(waits) >= 20 and max(waits) < 0.03, waits


def test_a_held_command_answers_each_odometry_until_cmd_timeout_then_stops_once(teleop):
    controller, driver, cmd_pub, odom_pub, duty = teleop_setup(teleop, Twist)
    # Every link discovered first: a first command before the odometry's reader has
    # matched waits for discovery, not for the controller (69 ms, seen).
    assert teleop.spin_until(lambda: cmd_pub.get_subscription_count() > 0
                             and odom_pub.get_subscription_count() > 0
                             and controller.duty_publisher.get_subscription_count() > 0, 10.0)
    driver.create_timer(0.01, lambda: odom_pub.publish(fill_odometry(
        Odometry(), driver.get_clock().now().nanoseconds, 'odom', 'base_link', (0.0, 0.0, 0.0),
        0.0, 0.0)))
    command = Twist()
    command.linear.x = 0.3
    cmd_pub.publish(command)                               # one command, then silence
    sent = time.monotonic()
    # The first answer is zero too (the profile starts at the robot's rest): wait for the stop.
    assert teleop.spin_until(lambda: controller.counters['timeouts'], 2.0)
    stopped_after = time.monotonic() - sent
    assert teleop.spin_until(lambda: not any(duty.last.data), 1.0)
    moving = [message for message in duty.messages if any(message.data)]
    assert len(moving) >= 30                               # 0.5 s of 100 Hz odometry
    assert 0.5 <= stopped_after <= 0.5 + 0.2               # cmd_timeout, watched at 20 Hz
    count = len(duty)
    teleop.spin_for(0.3)
    assert len(duty) == count and controller.counters['timeouts'] == 1   # once


@pytest.mark.serial   # a real-time factor measured against the wall clock
def test_teleop_runs_a_lockstep_simulation_at_its_real_time_factor(ros_domain):
    """sim_plant in lockstep steps on each answer: a 10 Hz driver no longer slows it 10x."""
    processes = [subprocess.Popen([sys.executable, '-m', module, '--ros-args'] + arguments,
                                  cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True)
                 for module, arguments in (('wmr_sim.sim_plant', []),
                                           ('wmr_control.nodes.dynamic_controller',
                                            ['-p', 'use_sim_time:=true']))]
    ros = RosHarness(ros_domain)
    try:
        teleop = ros.node('teleop_twist_keyboard')
        cmd_pub = teleop.create_publisher(Twist, 'cmd_vel', 10)
        odometry = Collector(teleop, Odometry, 'odom', 1000)
        command = Twist()
        command.linear.x = 0.2
        teleop.create_timer(0.1, lambda: cmd_pub.publish(command))
        assert ros.spin_until(lambda: len(odometry) and odometry.last.header.stamp.sec >= 1,
                              60.0), [process.poll() for process in processes]
        first = stamp_to_ns(odometry.last.header.stamp)
        wall = time.monotonic()
        ros.spin_for(3.0)
        simulated = (stamp_to_ns(odometry.last.header.stamp) - first) * 1e-9
        assert simulated >= 0.8 * (time.monotonic() - wall), simulated
    finally:
        results = interrupt(processes)
        ros.close()
    for _, err, code in results:
        assert code == 0, err[-2000:]


def test_teleop_on_a_robot_the_model_does_not_know_settles_without_overshoot(teleop):
    """The default (uncalibrated) controller on a robot 25 % heavier with a 4 % dead band.

    teleop's 0.3 m/s at 10 Hz; what the wheels did (joint_states, the plant's truth) rises
    without overshooting 5 % and settles within 3 % (the integral), nothing saturated.
    """
    true_robot = [Parameter('robot.mass', value=12.5), Parameter('robot.inertia', value=6.25),
                  Parameter('robot.viscous_friction', value=0.01),
                  Parameter('robot.coulomb_friction', value=0.05),
                  Parameter('motor.deadband', value=0.04)]
    ros = teleop.ros
    ros.add(SimPlant(context=ros.context, parameter_overrides=[
        Parameter('lockstep', value=False), Parameter('measurement', value='encoders'),
        Parameter('cmd_timeout', value=60.0)] + true_robot))
    controller = ros.add(DynamicController(context=ros.context, parameter_overrides=[
        Parameter('use_sim_time', value=True), Parameter('odom_speeds', value='period_mean')]))
    driver = teleop.driver_ros.node('teleop_twist_keyboard')   # a participant of its own
    cmd_pub = driver.create_publisher(Twist, 'cmd_vel', 10)
    joints = Collector(driver, JointState, 'joint_states', 1000)
    assert teleop.spin_until(lambda: cmd_pub.get_subscription_count() > 0 and len(joints), 10.0)
    command = Twist()
    command.linear.x = 0.3
    driver.create_timer(0.1, lambda: cmd_pub.publish(command))
    start = stamp_to_ns(joints.last.header.stamp)
    assert teleop.spin_until(
        lambda: stamp_to_ns(joints.last.header.stamp) - start >= 3 * 10**9, 30.0)
    samples = [(stamp_to_ns(message.header.stamp) - start, 0.05 * sum(message.velocity) / 2)
               for message in joints.messages if stamp_to_ns(message.header.stamp) > start]
    speeds = [v for _, v in samples]
    tail = [v for t, v in samples if t >= samples[-1][0] - 5 * 10**8]
    assert max(speeds) <= 0.3 * 1.05
    assert sum(tail) / len(tail) == pytest.approx(0.3, rel=0.03)
    assert controller.counters['saturated'] == 0 and controller.counters['commands'] > 250


@pytest.mark.parametrize('rate_hz, driver_clock', [(10.0, 'sim'), (20.0, 'sim'),
                                                   (10.0, 'wall'), (20.0, 'wall')])
def test_a_driver_stamping_with_its_clocks_now_is_a_drivers_whichever_clock(
        teleop, capfd, rate_hz, driver_clock):
    """Nav2's controller server: TwistStamped stamped now(), on the sim clock or the wrong one.

    On the sim clock each stamp is an odometry's (the plant's /clock and odom share the
    step): no coincidence may make them the kinematic controller's. On the wall clock in a
    sim-time graph the stamp is decades off: said once, taken as unstamped. Either way the
    wheels reach 0.3 m/s without reversing, as teleop's would.
    """
    ros = teleop.ros
    ros.add(SimPlant(context=ros.context, parameter_overrides=[
        Parameter('lockstep', value=False), Parameter('cmd_timeout', value=60.0)]))
    controller = ros.add(DynamicController(context=ros.context, parameter_overrides=[
        Parameter('use_sim_time', value=True)]))
    driver = teleop.driver_ros.add(Node('controller_server', context=teleop.driver_ros.context,
                                        parameter_overrides=[Parameter(
                                            'use_sim_time', value=driver_clock == 'sim')]))
    cmd_pub = driver.create_publisher(TwistStamped, 'cmd_vel', 10)
    joints = Collector(driver, JointState, 'joint_states', 1000)
    odometry = Collector(driver, Odometry, 'odom', 1000)
    assert teleop.spin_until(lambda: cmd_pub.get_subscription_count() > 0 and len(joints), 10.0)
    sent = []

    def command_callback():
        command = TwistStamped()
        command.header.stamp = driver.get_clock().now().to_msg()
        command.twist.linear.x = 0.3
        sent.append(stamp_to_ns(command.header.stamp))
        cmd_pub.publish(command)
    driver.create_timer(1.0 / rate_hz, command_callback)
    start = stamp_to_ns(joints.last.header.stamp)
    assert teleop.spin_until(
        lambda: stamp_to_ns(joints.last.header.stamp) - start >= 3 * 10**9, 30.0)
    odometry_stamps = {stamp_to_ns(message.header.stamp) for message in odometry.messages}
    coinciding = sum(stamp in odometry_stamps for stamp in sent)
    if driver_clock == 'sim':
        assert coinciding >= len(sent) // 2, (coinciding, len(sent))   # the trap is real
    else:
        assert coinciding == 0
    samples = [(stamp_to_ns(message.header.stamp) - start, list(message.velocity))
               for message in joints.messages if stamp_to_ns(message.header.stamp) > start]
    speeds = [0.05 * sum(wheels) / 2 for _, wheels in samples]
    tail = [0.05 * sum(wheels) / 2 for t, wheels in samples if t >= samples[-1][0] - 5 * 10**8]
    assert min(min(wheels) for _, wheels in samples) > -1e-3      # no wheel reversed
    assert max(speeds) <= 0.3 * 1.05
    assert sum(tail) / len(tail) == pytest.approx(0.3, rel=0.03)
    assert controller.counters['missing_feedforward'] == 0
    assert controller.counters['saturated'] == 0
    told = capfd.readouterr().err.count('its publisher is on another clock')
    assert told == (1 if driver_clock == 'wall' else 0)


def plan_message(points, frame='odom'):
    """Give a nav_msgs/Path of (x, y) points, as a planner sends it (no timing).

    (x, y, heading) points carry their headings, as Nav2 Smac's do; (x, y) ones have the
    identity orientation, as NavFn leaves them.
    """
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMessage
    from wmr_control.ros.convert import yaw_to_quaternion
    plan = PathMessage()
    plan.header.frame_id = frame
    for x, y, *heading in points:
        pose = PoseStamped()
        pose.header.frame_id = frame
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        if heading:
            pose.pose.orientation = yaw_to_quaternion(heading[0])
        plan.poses.append(pose)
    return plan


def _trajectory_points(msg):
    """Give (stamp ns, x, y, v) of each point of a MultiDOFJointTrajectory."""
    start = stamp_to_ns(msg.header.stamp)
    return [(start + point.time_from_start.sec * 10**9 + point.time_from_start.nanosec,
             point.transforms[0].translation.x, point.transforms[0].translation.y,
             point.velocities[0].linear.x) for point in msg.points]


def test_a_plan_becomes_a_timed_trajectory_and_a_new_plan_takes_over_without_a_jump(ros):
    from nav_msgs.msg import Path as PathMessage
    from wmr_control.nodes.path_to_trajectory import PathToTrajectory
    timer = ros.add(PathToTrajectory(context=ros.context, parameter_overrides=[
        Parameter('max_v', value=0.4)]))
    planner = ros.node('planner_server')
    plan_pub = planner.create_publisher(PathMessage, 'plan', 10)     # Nav2's default QoS
    trajectories = Collector(planner, MultiDOFJointTrajectory, 'trajectory', 10)
    assert ros.spin_until(lambda: plan_pub.get_subscription_count() > 0
                          and timer.trajectory_publisher.get_subscription_count() > 0)
    plan_pub.publish(plan_message([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (2.0, 1.0)]))
    assert ros.spin_until(lambda: len(trajectories) == 1, 10.0)
    first = _trajectory_points(trajectories.last)
    assert first[0][1:] == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)       # from rest
    assert first[-1][1:] == pytest.approx((2.0, 1.0, 0.0), abs=1e-6)      # to rest there
    assert all(b[0] > a[0] for a, b in zip(first, first[1:]))
    assert max(point[3] for point in first) == pytest.approx(0.4)        # max_v, reached
    # The robot on its way, 1 s into the first plan (before its first corner): a new plan.
    assert ros.spin_until(
        lambda: timer.get_clock().now().nanoseconds - timer.current[0] >= 10**9, 5.0)
    plan_pub.publish(plan_message([(0.3, 0.0), (1.5, -0.8), (2.5, -0.8)]))
    assert ros.spin_until(lambda: len(trajectories) == 2, 10.0)
    second = _trajectory_points(trajectories.last)
    start = second[0][0]
    # The first trajectory's reference at the second's start, between its points.
    before = max(point for point in first if point[0] <= start)
    after = min(point for point in first if point[0] > start)
    share = (start - before[0]) / (after[0] - before[0])
    expected = [b + share * (a - b) for b, a in zip(before[1:], after[1:])]
    assert second[0][1:] == pytest.approx(expected, abs=2e-3)         # no jump, same speed
    assert second[0][3] > 0.1
    assert second[-1][1:] == pytest.approx((2.5, -0.8, 0.0), abs=1e-6)


@pytest.mark.parametrize('rejoin, kept', [(0.1, 2), (1.0, 1)])
def test_rejoin_drops_the_new_plans_poses_within_it_of_the_robot(ros, rejoin, kept):
    """A pose 0.7 m ahead of the present reference: kept at the default, passed at 1 m.

    The plan starts where the robot is, as a planner's does (that pose, the nearest, is
    behind it); below the lead-in straight, 1.4 corner = 0.42 m, rejoin changes nothing.
    """
    from wmr_control.core.motor import MotorParams
    from wmr_control.core.path_timing import timed_path
    from wmr_control.core.robot import RobotParams
    from wmr_control.nodes.path_to_trajectory import PathToTrajectory
    timer = ros.add(PathToTrajectory(context=ros.context, parameter_overrides=[
        Parameter('rejoin', value=rejoin)]))
    timer.current = (0, timed_path([(0.0, 0.0), (3.0, 0.0)], RobotParams(), MotorParams(),
                                   corner_m=0.3, margin=0.25))
    present = timer.current[1].sample(1.0)
    here = (present.x_m, present.y_m)
    near, far = (present.x_m + 0.7, 0.1), (present.x_m + 2.0, 0.5)
    poses, speed, _ = timer._poses(plan_message([here, near, far]), 10**9)
    assert poses[0][:2] == pytest.approx((present.x_m, present.y_m))   # from where it is
    assert speed == pytest.approx(present.v_m_s)
    assert [pose[:2] for pose in poses[2:]] == ([near, far] if kept == 2 else [far])


def test_a_new_plan_while_backing_goes_on_backing_from_where_the_reference_is(ros):
    from wmr_control.core.motor import MotorParams
    from wmr_control.core.path_timing import timed_plan
    from wmr_control.core.robot import RobotParams
    from wmr_control.core.trajectories import Backward
    from wmr_control.nodes.path_to_trajectory import PathToTrajectory
    timer = ros.add(PathToTrajectory(context=ros.context))
    first = timed_plan(backing_into_a_bay(), RobotParams(), MotorParams())
    timer.current = (0, first)
    backing = next(k for k, piece in enumerate(first.pieces) if isinstance(piece, Backward))
    t = first.starts_s[backing] + 0.4 * first.pieces[backing].duration_s   # round the arc
    present = first.sample(t)
    assert present.v_m_s < -0.1
    # The planner's new plan: on round the arc from the robot, backing, to the same bay.
    rest = [pose for pose in backing_into_a_bay()[31:] if pose[2] > present.theta_rad]
    plan = plan_message([(present.x_m, present.y_m, present.theta_rad)] + rest)
    poses, speed, _ = timer._poses(plan, int(t * 1e9))
    second = timed_plan(poses, RobotParams(), MotorParams(), v_start_m_s=abs(speed),
                        backing=speed < 0.0)
    start = second.sample(0.0)
    assert (start.x_m, start.y_m, start.theta_rad, start.v_m_s) == pytest.approx(
        (present.x_m, present.y_m, present.theta_rad, present.v_m_s), abs=1e-6)
    speeds = [second.sample(tau).v_m_s for tau in np.linspace(0.0, second.duration_s, 200)]
    assert max(speeds) <= 1e-9                            # no forward leg, no stop to turn


#: A NavFn-like plan: three legs, the goal (0.5, 1) facing -y across the approach.
TO_THE_GOAL = [(0.0, 0.0), (1.5, 0.0), (1.5, 1.0), (0.5, 1.0, -0.5 * math.pi)]


@pytest.mark.parametrize('when, replan, kept', [
    ('braking', [(0.5, 1.0, -0.5 * math.pi)], True),
    ('turning', [(0.5, 1.0, -0.5 * math.pi)], True),
    ('ended', [(0.5, 1.0, -0.5 * math.pi)], True),
    ('turning', [(0.5, 1.0, 0.3)], False),                        # another heading
    ('turning', [(0.5, 1.3, -0.5 * math.pi)], False),             # the goal moved
    ('ended', [(1.5, 1.5), (1.0, 2.0), (0.5, 1.0, -0.5 * math.pi)], False),   # a loop
], ids=['braking', 'turning', 'ended', 'another heading', 'goal moved', 'a loop'])
def test_a_replan_on_arrival_keeps_the_trajectory_and_the_robot_at_the_goal(
        ros, when, replan, kept):
    """Nav2's navigator replans once a second: arriving, the plan leads from robot to goal.

    Timed anew from the present reference, its lead-in straight (0.42 m) drove the robot
    past the goal (braking, 6 cm before it) or off it (turning on the spot to its heading);
    such a replan is kept to the trajectory held. A plan that goes elsewhere is taken.
    """
    from nav_msgs.msg import Path as PathMessage
    from wmr_control.core.trajectories import TurnInPlace
    from wmr_control.nodes.path_to_trajectory import PathToTrajectory
    timer = ros.add(PathToTrajectory(context=ros.context))
    planner = ros.node('planner_server')
    plan_pub = planner.create_publisher(PathMessage, 'plan', 10)
    trajectories = Collector(planner, MultiDOFJointTrajectory, 'trajectory', 10)
    assert ros.spin_until(lambda: plan_pub.get_subscription_count() > 0
                          and timer.trajectory_publisher.get_subscription_count() > 0)
    plan_pub.publish(plan_message(TO_THE_GOAL))
    assert ros.spin_until(lambda: len(trajectories) == 1, 10.0)
    start, first = timer.current
    assert isinstance(first.pieces[-1], TurnInPlace)
    at = {'braking': first.starts_s[-2] - 0.1, 'turning': first.starts_s[-2] + 0.5,
          'ended': first.duration_s + 0.5}[when]
    present = first.sample(at)
    moved = timer.get_clock().now().nanoseconds - int(at * 1e9)
    timer.current = (moved, first)
    if when == 'braking':
        assert present.v_m_s > 0.1 and abs(present.x_m - 0.5) < 0.1
    # Nav2's replan: from where the robot is to the goal.
    plan_pub.publish(plan_message([(present.x_m, present.y_m)] + replan))
    assert ros.spin_until(lambda: timer.kept + timer.plans + timer.refused == 2, 10.0)
    if kept:
        assert timer.kept == 1 and timer.current[1] is first and len(trajectories) == 1
        return
    assert timer.plans == 2 and ros.spin_until(lambda: len(trajectories) == 2, 10.0)
    goal = replan[-1]
    end = timer.current[1].sample(timer.current[1].duration_s)
    assert (end.x_m, end.y_m) == pytest.approx(goal[:2], abs=1e-4)
    if len(goal) == 3:
        assert math.remainder(end.theta_rad - goal[2], 2.0 * math.pi) == pytest.approx(0.0,
                                                                                       abs=1e-9)
    # From where the reference was when the plan came, at rest there (no lead-in to leave
    # the goal by), facing its way (no step in heading).
    begin = timer.current[1].sample(0.0)
    then = first.sample(min((timer.current[0] - moved) * 1e-9, first.duration_s))
    assert (begin.x_m, begin.y_m) == pytest.approx((then.x_m, then.y_m), abs=1e-4)
    assert (begin.theta_rad, begin.v_m_s) == pytest.approx((then.theta_rad, 0.0), abs=1e-9)


@pytest.mark.parametrize('distance, kept', [(0.3, True), (0.4, True), (0.415, True),
                                            (0.43, False), (0.5, False), (0.7, False)])
def test_a_replan_joining_nearer_the_goal_than_the_lead_in_is_kept_to(ros, distance, kept):
    """Nav2's replan from the robot on the last leg, at speed, joining ``distance`` before it.

    A replan joins the reference later than it came (here 50 ms, 4 cm: the clock stands
    while it is timed). Where it joins nearer the goal than the lead-in straight (0.42 m),
    the lead-in passed the goal and came back (1 cm off it) or turned back on itself
    (refused): kept to there, like a replan on arrival. From further away it is timed, to
    the goal, never backing.
    """
    from nav_msgs.msg import Path as PathMessage
    from rclpy.time import Time
    from rosgraph_msgs.msg import Clock as ClockMessage
    from wmr_control.nodes.path_to_trajectory import JOIN_MARGIN_NS, PathToTrajectory
    goal = TO_THE_GOAL[-1]
    timer = ros.add(PathToTrajectory(context=ros.context, parameter_overrides=[
        Parameter('use_sim_time', value=True)]))
    planner = ros.node('planner_server')
    clock_pub = planner.create_publisher(ClockMessage, '/clock', 10)
    plan_pub = planner.create_publisher(PathMessage, 'plan', 10)
    trajectories = Collector(planner, MultiDOFJointTrajectory, 'trajectory', 10)

    def set_clock(ns):
        clock_pub.publish(ClockMessage(clock=Time(nanoseconds=ns).to_msg()))
        assert ros.spin_until(lambda: timer.get_clock().now().nanoseconds == ns, 10.0)
    assert ros.spin_until(lambda: plan_pub.get_subscription_count() > 0
                          and timer.trajectory_publisher.get_subscription_count() > 0
                          and clock_pub.get_subscription_count() > 0)
    set_clock(10**9)
    plan_pub.publish(plan_message(TO_THE_GOAL))
    assert ros.spin_until(lambda: len(trajectories) == 1, 10.0)
    start, first = timer.current
    join = next(t for t in np.arange(0.0, first.duration_s, 1e-3)
                if math.hypot(first.sample(t).x_m - goal[0], first.sample(t).y_m - goal[1])
                <= distance)
    assert first.sample(join).v_m_s > 0.5
    planned = join - JOIN_MARGIN_NS * 1e-9
    robot = first.sample(planned)
    set_clock(start + int(round(planned * 1e9)))
    count = int(math.hypot(goal[0] - robot.x_m, goal[1] - robot.y_m) / 0.05)
    plan_pub.publish(plan_message(      # NavFn's: a pose every 5 cm, the goal's heading last
        [(robot.x_m + (goal[0] - robot.x_m) * k / count, robot.y_m) for k in range(count)]
        + [goal]))
    assert ros.spin_until(lambda: timer.kept + timer.plans + timer.refused == 2, 10.0)
    assert timer.refused == 0
    assert timer.kept == int(kept)
    if kept:
        assert timer.current[1] is first and len(trajectories) == 1
        return
    assert ros.spin_until(lambda: len(trajectories) == 2, 10.0)
    second = timer.current[1]
    assert (timer.current[0] - start) * 1e-9 == pytest.approx(join, abs=1e-6)
    end = second.sample(second.duration_s)
    assert (end.x_m, end.y_m, end.theta_rad) == pytest.approx(goal, abs=1e-4)
    speeds = [second.sample(t).v_m_s for t in np.linspace(0.0, second.duration_s, 400)]
    assert min(speeds) >= -1e-9                                   # never backs to the goal


@pytest.mark.parametrize('plan, message', [
    (plan_message([(0.0, 0.0), (1.0, 0.0)], frame='map'), "in frame 'map'"),
    (plan_message([]), 'no poses'),
    (plan_message([(0.0, 0.0), (1.0, 0.0), (0.0, 0.0)]), 'back on itself'),
])
def test_a_plan_it_cannot_time_is_refused_and_said(ros, capfd, plan, message):
    from nav_msgs.msg import Path as PathMessage
    from wmr_control.nodes.path_to_trajectory import PathToTrajectory
    timer = ros.add(PathToTrajectory(context=ros.context))
    planner = ros.node('planner_server')
    plan_pub = planner.create_publisher(PathMessage, 'plan', 10)
    assert ros.spin_until(lambda: plan_pub.get_subscription_count() > 0)
    plan_pub.publish(plan)
    assert ros.spin_until(lambda: timer.refused == 1, 5.0)
    assert message in capfd.readouterr().err and timer.plans == 0


def _simulated_path_pipeline(ros):
    """Start path_to_trajectory, the controllers and a lockstep sim_plant: (controller, timer).

    Lockstep with its default timeout: a loaded machine slows the run, never the loop.
    """
    from wmr_control.nodes.path_to_trajectory import PathToTrajectory
    sim_time = [Parameter('use_sim_time', value=True)]
    ros.add(SimPlant(context=ros.context, parameter_overrides=[
        Parameter('real_time_factor', value=0.0)]))
    ros.add(KinematicController(context=ros.context, parameter_overrides=sim_time))
    controller = ros.add(DynamicController(context=ros.context, parameter_overrides=sim_time))
    timer = ros.add(PathToTrajectory(context=ros.context, parameter_overrides=sim_time))
    return controller, timer


#: The pipeline's plans: NavFn's kind (positions only, the identity everywhere), NavFn's with
#: the goal's heading in its last pose (facing -y, across the approach), and Smac's kind that
#: reverses (a cusp, then backing round an arc into a bay facing +y); where each ends.
PIPELINE_PLANS = {
    'corners': ([(0.0, 0.0), (1.5, 0.0), (1.5, 1.0), (0.5, 1.0)], (0.5, 1.0, math.pi)),
    'goal heading': ([(0.0, 0.0), (1.5, 0.0), (1.5, 1.0), (0.5, 1.0, -0.5 * math.pi)],
                     (0.5, 1.0, -0.5 * math.pi)),
    'reversing': (backing_into_a_bay(), (0.5, -1.0, 0.5 * math.pi)),
}


@pytest.mark.parametrize('name', sorted(PIPELINE_PLANS))
def test_a_planners_path_drives_the_simulated_robot_within_a_millimetre(ros, name):
    """Drive plan -> path_to_trajectory -> kinematic and dynamic controllers -> sim_plant.

    Each plan of PIPELINE_PLANS; the robot ends at its goal: facing the goal's heading where
    the plan gives one (turned on the spot there), else where the path leads.
    """
    from nav_msgs.msg import Path as PathMessage
    points, goal = PIPELINE_PLANS[name]
    controller, timer = _simulated_path_pipeline(ros)
    planner = ros.node('planner_server')
    plan_pub = planner.create_publisher(PathMessage, 'plan', 10)
    errors = Collector(planner, Vector3Stamped, 'tracking_error', 5000)
    odometry = Collector(planner, Odometry, 'odom', 5000)
    assert ros.spin_until(lambda: plan_pub.get_subscription_count() > 0)
    plan_pub.publish(plan_message(points))
    assert ros.spin_until(lambda: timer.current is not None, 10.0)
    start, trajectory = timer.current
    end = start + int((trajectory.duration_s + 0.5) * 1e9)
    assert ros.spin_until(lambda: len(errors) and stamp_to_ns(errors.last.header.stamp) >= end,
                          120.0)
    during = [math.hypot(e.vector.x, e.vector.y) for e in errors.messages
              if stamp_to_ns(e.header.stamp) >= start]
    assert len(during) > 100 * trajectory.duration_s
    assert math.sqrt(sum(e * e for e in during) / len(during)) <= 1e-3
    assert controller.counters['saturated'] == 0
    speeds = [msg.twist.twist.linear.x for msg in odometry.messages]
    if name == 'reversing':
        assert min(speeds) < -0.3 and max(speeds) > 0.3             # forward, then backing
    x, y, theta = odometry_pose(odometry.last)
    assert (x, y) == pytest.approx(goal[:2], abs=0.01)
    assert math.remainder(theta - goal[2], 2.0 * math.pi) == pytest.approx(0.0, abs=0.01)


def test_a_planner_replanning_once_a_second_brings_the_robot_to_its_goal_pose(ros):
    """Nav2's navigator replans once a second, from the robot to the goal, all the way in.

    NavFn's kind of plan on an open floor (a straight line, poses every 5 cm, the identity
    on the way, the goal's heading across it) from the robot's odometry pose; the pipeline
    as in the test above. Replans come while it drives, brakes, turns to the goal's heading
    and stands there: it stays on its reference (no jump), ends at the goal pose, and the
    replans on arrival are kept to (their lead-in once drove the robot off the goal).
    """
    from nav_msgs.msg import Path as PathMessage
    goal = (2.0, 0.0, 0.5 * math.pi)
    controller, timer = _simulated_path_pipeline(ros)
    planner = ros.add(Node('planner_server', context=ros.context,
                           parameter_overrides=[Parameter('use_sim_time', value=True)]))
    plan_pub = planner.create_publisher(PathMessage, 'plan', 10)
    errors = Collector(planner, Vector3Stamped, 'tracking_error', 10000)
    odometry = Collector(planner, Odometry, 'odom', 10000)

    def replan_callback():
        if not odometry.messages:
            return
        x, y, _ = odometry_pose(odometry.last)
        count = max(1, int(math.hypot(goal[0] - x, goal[1] - y) / 0.05))
        points = [(x + (goal[0] - x) * k / count, y + (goal[1] - y) * k / count)
                  for k in range(count)]
        plan_pub.publish(plan_message(points + [goal]))
    planner.create_timer(1.0, replan_callback)
    assert ros.spin_until(lambda: timer.current is not None, 20.0)
    start = timer.current[0]

    def settled():
        begin, trajectory = timer.current
        end = begin + int((trajectory.duration_s + 0.5) * 1e9)
        return len(errors) and stamp_to_ns(errors.last.header.stamp) >= end
    assert ros.spin_until(settled, 120.0)
    during = [math.hypot(e.vector.x, e.vector.y) for e in errors.messages
              if stamp_to_ns(e.header.stamp) >= start]
    assert math.sqrt(sum(e * e for e in during) / len(during)) <= 1e-3
    # No jump: 3.2 mm at most, the start from rest (a lead-in off the goal went 0.42 m).
    assert max(during) <= 5e-3, max(during)
    assert controller.counters['saturated'] == 0
    assert timer.plans >= 2 and timer.kept >= 2 and timer.refused == 0   # taken, then kept
    x, y, theta = odometry_pose(odometry.last)
    assert (x, y) == pytest.approx(goal[:2], abs=0.01)
    assert math.remainder(theta - goal[2], 2.0 * math.pi) == pytest.approx(0.0, abs=0.01)


def _planned_run(domain, monkeypatch, timing_s):
    """Drive two plans at real time, each timed in ``timing_s`` more: give the largest error.

    The first from rest; the second, turning off earlier, while the robot drives (its x at
    0.3 m). path_to_trajectory spins on a thread of its own, as a process of its own would
    (in one executor with the plant, its timing would stop the simulation too). The robot's
    own time (the simulated clock) measures the error.
    """
    import threading
    from nav_msgs.msg import Path as PathMessage
    from wmr_control.nodes import path_to_trajectory
    original = path_to_trajectory.timed_plan

    def slow(*args, **kwargs):
        time.sleep(timing_s)           # a long path, a busy host
        return original(*args, **kwargs)
    monkeypatch.setattr(path_to_trajectory, 'timed_plan', slow)
    sim_time = [Parameter('use_sim_time', value=True)]
    ros, own = RosHarness(domain), RosHarness(domain)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            own.executor.spin_once(timeout_sec=0.01)
    spinner = threading.Thread(target=spin)
    try:
        ros.add(SimPlant(context=ros.context, parameter_overrides=[
            Parameter('real_time_factor', value=1.0)]))
        ros.add(KinematicController(context=ros.context, parameter_overrides=sim_time))
        ros.add(DynamicController(context=ros.context, parameter_overrides=sim_time))
        timer = own.add(path_to_trajectory.PathToTrajectory(
            context=own.context, parameter_overrides=sim_time + [
                Parameter('max_v', value=0.3)]))
        spinner.start()
        planner = ros.node('planner_server')
        plan_pub = planner.create_publisher(PathMessage, 'plan', 10)
        errors = Collector(planner, Vector3Stamped, 'tracking_error', 10000)
        odometry = Collector(planner, Odometry, 'odom', 10000)
        assert ros.spin_until(lambda: plan_pub.get_subscription_count() > 0 and len(odometry))
        plan_pub.publish(plan_message([(0.0, 0.0), (2.0, 0.0), (2.0, 0.6)]))
        assert ros.spin_until(lambda: odometry_pose(odometry.last)[0] >= 0.3, 30.0)
        x = odometry_pose(odometry.last)[0]
        plan_pub.publish(plan_message([(x, 0.0), (1.6, 0.0), (1.6, 0.6)]))
        assert ros.spin_until(lambda: timer.plans == 2, 10.0)

        def done():
            start, trajectory = timer.current
            end = start + int((trajectory.duration_s + 0.3) * 1e9)
            return len(errors) and stamp_to_ns(errors.last.header.stamp) >= end
        assert ros.spin_until(done, 60.0)
        assert timer.late == 0 and timer.refused == 0
        if timing_s:
            assert timer._timing_ns >= 0.9e9 * timing_s    # the robot's clock went on meanwhile
        return max(math.hypot(e.vector.x, e.vector.y) for e in errors.messages)
    finally:
        stop.set()
        if spinner.is_alive():
            spinner.join(timeout=10.0)
        own.close()
        ros.close()
        monkeypatch.setattr(path_to_trajectory, 'timed_plan', original)


@pytest.mark.serial   # at real time: a loaded core would slow the loop it measures
def test_a_plan_that_takes_a_second_to_time_is_followed_as_if_timed_at_once(
        ros_domain, monkeypatch):
    """The reference never jumps whatever the timing costs: its t = 0, or its join, is later.

    Each plan's t = 0 was fixed before its timing: at real time a 10.9 m path's first plan
    came 1.0 s late (742 mm at most), a replan 0.28 s late (91 mm).
    """
    at_once = _planned_run(ros_domain, monkeypatch, 0.0)
    in_a_second = _planned_run(ros_domain, monkeypatch, 1.0)
    assert in_a_second <= at_once + 5e-3, (at_once, in_a_second)


def test_a_replan_late_on_a_clock_that_ran_slow_is_timed_again_on_time(ros, monkeypatch):
    """The second try foresees the timing's cost on the host's clock if that was longer.

    A simulated clock runs slow on a busy host, then at real time: the first try cost 0.1 s
    of it (0.2 s of the host's), the second 0.3 s. Foreseen from the 0.1 s, the second try
    joined 0.25 s ahead and came late (the robot's reference jumps).
    """
    from nav_msgs.msg import Path as PathMessage
    from rclpy.time import Time
    from rosgraph_msgs.msg import Clock as ClockMessage
    from wmr_control.nodes import path_to_trajectory
    original, tries = path_to_trajectory.timed_plan, []
    timer = ros.add(path_to_trajectory.PathToTrajectory(context=ros.context, parameter_overrides=[
        Parameter('use_sim_time', value=True)]))
    planner = ros.node('planner_server')
    clock_pub = planner.create_publisher(ClockMessage, '/clock', 10)
    plan_pub = planner.create_publisher(PathMessage, 'plan', 10)

    def advance(ns, wall_s):
        """On the timing thread: the clock on by ``ns`` while the host's goes ``wall_s``."""
        ns += timer.get_clock().now().nanoseconds
        time.sleep(wall_s)
        clock_pub.publish(ClockMessage(clock=Time(nanoseconds=ns).to_msg()))
        deadline = time.monotonic() + 10.0
        while timer.get_clock().now().nanoseconds != ns and time.monotonic() < deadline:
            time.sleep(0.001)                     # the main thread's spin takes it in

    def slow_then_real_time(*args, **kwargs):
        tries.append(len(tries))
        if len(tries) == 2:
            advance(100_000_000, 0.2)
        elif len(tries) == 3:
            advance(300_000_000, 0.3)
        return original(*args, **kwargs)
    monkeypatch.setattr(path_to_trajectory, 'timed_plan', slow_then_real_time)
    assert ros.spin_until(lambda: plan_pub.get_subscription_count() > 0
                          and clock_pub.get_subscription_count() > 0)
    clock_pub.publish(ClockMessage(clock=Time(nanoseconds=10**9).to_msg()))
    assert ros.spin_until(lambda: timer.get_clock().now().nanoseconds == 10**9, 10.0)
    plan_pub.publish(plan_message(TO_THE_GOAL))
    assert ros.spin_until(lambda: timer.plans == 1, 10.0)
    start, first = timer.current
    under_way = start + 10**9
    clock_pub.publish(ClockMessage(clock=Time(nanoseconds=under_way).to_msg()))
    assert ros.spin_until(lambda: timer.get_clock().now().nanoseconds == under_way, 10.0)
    robot = first.sample(1.0)
    plan_pub.publish(plan_message([(robot.x_m, robot.y_m)] + TO_THE_GOAL[2:]))
    assert ros.spin_until(lambda: timer.plans == 2, 20.0)
    assert len(tries) == 3 and timer.late == 0
    assert timer.current[0] >= under_way + 400_000_000 + 50_000_000


def test_path_to_trajectory_takes_its_parameters(ros):
    """Every parameter with a value other than its default: the plan timed accordingly."""
    from nav_msgs.msg import Path as PathMessage
    from wmr_control.core.motor import MotorParams
    from wmr_control.core.path_timing import timed_path
    from wmr_control.core.robot import RobotParams
    from wmr_control.nodes.path_to_trajectory import PathToTrajectory
    timer = ros.add(PathToTrajectory(context=ros.context, parameter_overrides=[
        Parameter('corner', value=0.2), Parameter('margin', value=0.4),
        Parameter('max_v', value=0.3), Parameter('rate', value=50.0),
        Parameter('frame_id', value='map'), Parameter('robot.mass', value=14.0),
        Parameter('max_accel', value=0.5)]))
    planner = ros.node('planner_server')
    plan_pub = planner.create_publisher(PathMessage, 'plan', 10)
    trajectories = Collector(planner, MultiDOFJointTrajectory, 'trajectory', 10)
    assert ros.spin_until(lambda: plan_pub.get_subscription_count() > 0
                          and timer.trajectory_publisher.get_subscription_count() > 0)
    points = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]
    plan_pub.publish(plan_message(points, frame='map'))
    assert ros.spin_until(lambda: len(trajectories) == 1, 10.0)
    message = trajectories.last
    assert message.header.frame_id == 'map'
    expected = timed_path(points, RobotParams(mass_kg=14.0), MotorParams(), corner_m=0.2,
                          margin=0.4, max_v_m_s=0.3, max_accel_m_s2=0.5)
    assert timer.current[1].duration_s == pytest.approx(expected.duration_s, rel=1e-12)
    assert max(abs(a) for a in timer.current[1]._accel) == pytest.approx(0.5)   # max_accel
    times = [point.time_from_start.sec + point.time_from_start.nanosec * 1e-9
             for point in message.points]
    assert times[1] - times[0] == pytest.approx(0.02)                  # rate 50 Hz
    assert max(point.velocities[0].linear.x for point in message.points) == pytest.approx(0.3)
    # Read at start: a live change is refused, as by the other start-only nodes.
    assert not timer.set_parameters([Parameter('corner', value=0.5)])[0].successful


def test_trajectory_publisher_times_a_path_file_to_its_robot_parameters(ros, tmp_path):
    from wmr_control.core.robot import RobotParams
    from wmr_control.core.trajectory_catalog import make_trajectory
    from wmr_control.nodes.trajectory_publisher import TrajectoryPublisher
    file = tmp_path / 'plan.csv'
    file.write_text('x,y\n0,0\n2,0\n2,2\n')
    publisher = ros.add(TrajectoryPublisher(context=ros.context, parameter_overrides=[
        Parameter('trajectory', value=f'path:{file}'), Parameter('robot.mass', value=20.0),
        Parameter('robot.inertia', value=10.0)]))
    heavier = make_trajectory(f'path:{file}', robot=RobotParams(mass_kg=20.0,
                                                                inertia_kg_m2=10.0))
    assert publisher.trajectory.duration_s == pytest.approx(heavier.duration_s, rel=1e-12)
    assert publisher.trajectory.duration_s > make_trajectory(f'path:{file}').duration_s


def test_the_cmd_vel_parameters_reach_the_shaping_and_the_driver_gains(teleop):
    """cmd_vel.* with values other than their defaults: the duties are the core's for them."""
    chosen = [Parameter('cmd_vel.margin', value=0.5), Parameter('cmd_vel.jerk_time', value=0.0),
              Parameter('cmd_vel.k_p_v', value=15.0), Parameter('cmd_vel.k_p_w', value=12.0),
              Parameter('cmd_vel.k_i_v', value=0.0), Parameter('cmd_vel.k_i_w', value=40.0),
              Parameter('cmd_vel.link_delay', value=0.02)]
    controller = teleop.ros.add(DynamicController(context=teleop.ros.context,
                                                  parameter_overrides=chosen))
    # The link's delay (and no half period: these speeds are instants) behind the profile.
    assert controller.settings.reference.measurement_lag_s == 0.02
    driver = teleop.driver_ros.node('teleop_twist_keyboard')
    cmd_pub = driver.create_publisher(Twist, 'cmd_vel', 10)
    odom_pub = driver.create_publisher(Odometry, 'odom', 10)
    duty = Collector(driver, Float64MultiArray, 'wheel_duty', 100)
    torques = Collector(driver, JointState, 'wheel_torque', 1000)
    assert teleop.spin_until(lambda: cmd_pub.get_subscription_count() > 0
                             and odom_pub.get_subscription_count() > 0
                             and duty.hears(controller.duty_publisher)
                             and torques.hears(controller.torque_publisher), 10.0)
    driver.create_timer(0.01, lambda: odom_pub.publish(fill_odometry(
        Odometry(), driver.get_clock().now().nanoseconds, 'odom', 'base_link', (0.0, 0.0, 0.0),
        0.1, 0.05)))
    command = Twist()
    command.linear.x, command.angular.z = 0.25, 0.4
    cmd_pub.publish(command)
    assert teleop.spin_until(lambda: len(torques.messages) >= 20, 5.0)
    teleop.spin_for(0.05)
    cmd_pub.publish(Twist())       # then a stop command, and compare what came before it
    assert teleop.spin_until(lambda: len(duty.messages) == len(torques.messages), 2.0)
    count = 20
    stamps = [stamp_to_ns(message.header.stamp) for message in torques.messages[:count]]
    expected = expected_driver_duties(controller, stamps, 0.25, 0.4, 0.1, 0.05)
    for got, want in zip(duty.messages[:count], expected):
        assert list(got.data) == pytest.approx(want, abs=1e-12)
    with_defaults = expected_driver_duties(teleop.ros.add(DynamicController(
        context=teleop.ros.context, parameter_overrides=[Parameter('use_stamped', value=False)],
        namespace='defaults')), stamps, 0.25, 0.4, 0.1, 0.05)
    assert any(abs(a - b) > 1e-3 for got, default in zip(expected, with_defaults)
               for a, b in zip(got, default))
