"""sim_plant: the simulated robot as a ROS node, and the graph's clock.

Subscribes to ``wheel_duty`` (std_msgs/Float64MultiArray, [left, right] in [-1, 1]) for the
dynamic model, or to ``cmd_vel`` (Twist or TwistStamped) with ``model: kinematic``
(configuration a, the ideal velocity plant). Publishes ``/clock``, ``odom``
(nav_msgs/Odometry, odom -> base_link, pose of P and body twist, REP 103/105), the same pose
on ``/tf`` (``enable_odom_tf``), ``robot_description`` (latched URDF) and ``joint_states``
(sensor_msgs/JointState of left_wheel_joint and right_wheel_joint: angle [rad], speed
[rad/s], drive torque [N m]), and ``wheel_telemetry`` as serial_bridge does (position =
encoder counts, effort = the duty applied over the step that ended at the stamp), and
``ground_truth`` (nav_msgs/Odometry: the plant's true pose of P and twist at the odometry's
stamp, which a robot does not have; with ``measurement: truth`` it equals ``odom``).
The robot moves on its true wheels (``truth.*``: radii and track that may differ from the
nominal ``robot.*`` its encoder odometry counts with), so ``odom`` drifts as a robot's does.

Time: the node owns the simulated clock and steps it by 1/rate, at ``real_time_factor`` times
wall speed (0: as fast as the controllers answer). With ``lockstep`` (the default) it steps
only once the command answering its last odometry has arrived, so the loop is the same
sampled-data system as ``study run``: the ROS plumbing adds sampling, nothing else. A command
that does not come within ``lockstep_timeout`` wall seconds makes it publish its state again,
then (after a second timeout) step with zero duty and warn once (before the first command
ever, only say so at INFO: the controllers may still be starting).
"""

import math
import sys
from typing import Any, Dict, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMessage
from sensor_msgs.msg import JointState, TimeReference
from std_msgs.msg import Float64MultiArray

from wmr_control.core.odometry import encoder_covariances, EncoderOdometry
from wmr_control.core.supervisor import FeedbackSupervisor
from wmr_control.errors import InvalidParameterError
from wmr_control.ros import params as ros_params
from wmr_control.ros.convert import fill_odometry, ns_to_stamp, robot_urdf, WHEEL_JOINTS
from wmr_control.ros.runtime import (lean_publisher, lean_subscription, OdometryOutputs, run_node,
                                     TwistSubscription)
from wmr_control.ros.supervision import FaultLatch
from wmr_sim.closed_loop import IdealVelocityPlant, MEASUREMENTS
from wmr_sim.plant import (EncoderParams, Plant, PlantParams, TrueGeometry, WIRING_FAULTS,
                           WiringFault)

MODELS = ('dynamic', 'kinematic')

SPECS = [
    ros_params.Spec('model', 'dynamic', 'dynamic: rigid body + motors driven by wheel_duty; '
                    'kinematic: ideal velocity plant driven by cmd_vel', choices=MODELS),
    ros_params.Spec('rate', 100.0, 'simulation steps per simulated second [Hz]', 1.0, 10000.0),
    ros_params.Spec('real_time_factor', 1.0,
                    'simulated seconds per wall second; 0: as fast as possible', 0.0, 1000.0),
    ros_params.Spec('lockstep', True, 'wait for the command answering each odometry'),
    ros_params.Spec('lockstep_timeout', 1.0, 'wall seconds to wait for it [s]', 1e-3, 60.0),
    ros_params.Spec('cmd_timeout', 0.5, 'without lockstep: commands older than this (simulated '
                    'seconds) give zero duty [s]', 1e-3, 60.0),
    ros_params.Spec('start.x', 0.0, 'start position of P, x [m]', -1e6, 1e6),
    ros_params.Spec('start.y', 0.0, 'start position of P, y [m]', -1e6, 1e6),
    ros_params.Spec('start.theta', 0.0, 'start heading [rad]', -10.0, 10.0),
    ros_params.Spec('encoder.counts_per_rev', 3200, 'encoder counts per wheel turn', 1,
                    10_000_000),
    ros_params.Spec('encoder.noise', 0.0, 'wheel angle noise before quantisation, std [rad]',
                    0.0, 10.0),
    ros_params.Spec('seed', 0, 'seed of the noise generator', 0, 2**31 - 1),
    ros_params.Spec('measurement', 'truth', 'what odom reports: truth, or encoder odometry',
                    choices=MEASUREMENTS),
    ros_params.Spec('max_substep', 0.001, 'largest RK4 sub-step [s]', 1e-6, 1.0),
    # The simulated robot's true wheels: it moves on these, its odometry counts with the
    # nominal robot.wheel_radius and robot.half_track, as a robot's does.
    ros_params.Spec('truth.right_wheel_radius', 0.0, "the right wheel's true radius [m]; 0: "
                    'robot.wheel_radius', 0.0, 10.0),
    ros_params.Spec('truth.left_wheel_radius', 0.0, "the left wheel's true radius [m]; 0: "
                    'robot.wheel_radius', 0.0, 10.0),
    ros_params.Spec('truth.half_track', 0.0, 'the true effective half track [m]; 0: '
                    'robot.half_track', 0.0, 100.0),
    ros_params.Spec('publish_clock', True, 'publish /clock (the graph runs on sim time)'),
    ros_params.Spec('autostart', True, 'start stepping at once (the tracker starts it after '
                    'discovery)'),
    ros_params.Spec('odom_frame', 'odom', 'frame of the odometry pose'),
    ros_params.Spec('base_frame', 'base_link', 'frame of the robot'),
    ros_params.FRAME_PREFIX,
    ros_params.ENABLE_ODOM_TF,
    ros_params.Spec('supervisor', True, 'the model watches each wheel, as serial_bridge does: '
                    'a fault stops the motors until ~/clear_fault'),
    # A robot as users wire it: one fault of wmr_sim.plant.WiringFault.
    ros_params.Spec('fault.kind', 'none', 'a wiring fault of the simulated robot',
                    choices=('none',) + WIRING_FAULTS),
    ros_params.Spec('fault.wheel', 'left', 'the wheel it concerns', choices=('right', 'left')),
    ros_params.Spec('fault.from', 0.0, 'simulated time it begins at [s]', 0.0, 1e9),
] + ros_params.ROBOT_SPECS + ros_params.MOTOR_SPECS


def simulated_plant(values: Dict[str, Any]) -> Tuple[PlantParams, EncoderParams,
                                                     Tuple[WiringFault, ...]]:
    """Give the simulated robot that sim_plant's parameter ``values`` describe.

    Its body and motors (robot.*, motor.*), true wheels (truth.*), encoders (encoder.*) and
    wiring fault (fault.*): what sim_plant simulates and `study run --plant-params` too.
    """
    robot = ros_params.robot_params(values)
    truth = TrueGeometry(float(values['truth.right_wheel_radius']),
                         float(values['truth.left_wheel_radius']),
                         float(values['truth.half_track']))
    encoder = EncoderParams(int(values['encoder.counts_per_rev']), float(values['encoder.noise']))
    faults = () if values['fault.kind'] == 'none' else (WiringFault(
        values['fault.kind'], values['fault.wheel'], float(values['fault.from'])),)
    return PlantParams(robot, ros_params.motor_params(values), truth=truth), encoder, faults


class SimPlant(Node):
    """The simulated robot."""

    def __init__(self, **kwargs):
        super().__init__('sim_plant', **kwargs)
        if self.get_parameter('use_sim_time').value:
            raise InvalidParameterError('sim_plant owns the simulated clock: do not set '
                                        'use_sim_time on it')
        ros_params.declare(self, SPECS)
        values = ros_params.values(self, SPECS)
        ros_params.check_choices(SPECS, values)
        self.add_on_set_parameters_callback(ros_params.validating_callback(
            self, SPECS, self._refuse, lambda _: None))
        self._build(values)

        self.clock_publisher = lean_publisher(self, ClockMessage, '/clock', 10)
        self.odom_publisher = lean_publisher(self, Odometry, 'odom', 10)
        self.truth_publisher = lean_publisher(self, Odometry, 'ground_truth', 10)
        self.outputs = OdometryOutputs(self, bool(values['enable_odom_tf']),
                                       robot_urdf(self.robot, self.base_frame))
        self.joint_publisher = lean_publisher(self, JointState, 'joint_states', 10)
        self.telemetry_publisher = lean_publisher(self, JointState, 'wheel_telemetry', 10)
        self.firmware_time_publisher = lean_publisher(self, TimeReference, 'firmware_time', 10)
        self.diagnostics_publisher = lean_publisher(self, DiagnosticArray, '/diagnostics', 10)
        self.latch = FaultLatch(self, FeedbackSupervisor(
            self.robot, self.motor, self.encoder.counts_per_rev)
            if values['supervisor'] and not self.kinematic else None, self._fault_changed)
        if self.kinematic:
            self.cmd_vel_subscription = TwistSubscription(self, 'cmd_vel',
                                                          self.cmd_vel_callback, 10)
        else:
            lean_subscription(self, Float64MultiArray, 'wheel_duty', self.wheel_duty_callback,
                              10)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        rtf = float(values['real_time_factor'])
        period = self.dt_ns * 1e-9 / rtf if rtf > 0 else 0.05
        self.step_timer = self.create_timer(period, self.step_timer_callback,
                                            clock=self._steady)
        self.started = False
        # What a user checks first when a run looks wrong: which robot, how fast, which pose.
        self.get_logger().info(
            f"{values['model']} plant, {1e9 / self.dt_ns:g} Hz, "
            f"{'real time x%g' % rtf if rtf > 0 else 'as fast as possible'}, odom from "
            f"{values['measurement']}, start (x, y, theta) = ({values['start.x']:g}, "
            f"{values['start.y']:g}, {values['start.theta']:g}); robot: "
            f'{ros_params.dataclass_summary(self.robot)}')
        if values['autostart']:
            self.start()

    @staticmethod
    def _refuse(values: Dict[str, Any]) -> None:
        raise ValueError('sim_plant parameters are read at start; restart the node to change '
                         'them')

    def _build(self, values: Dict[str, Any]) -> None:
        params, self.encoder, faults = simulated_plant(values)
        self.robot, self.motor = params.robot, params.motor
        self.kinematic = values['model'] == 'kinematic'
        self.dt_ns = int(round(1e9 / float(values['rate'])))
        self.real_time = float(values['real_time_factor']) > 0
        self.lockstep = bool(values['lockstep'])
        if not self.real_time and not self.lockstep:
            raise InvalidParameterError('real_time_factor 0 (as fast as possible) needs '
                                        'lockstep: true')
        self.lockstep_timeout_ns = int(float(values['lockstep_timeout']) * 1e9)
        self.cmd_timeout_ns = int(float(values['cmd_timeout']) * 1e9)
        self.publish_clock = bool(values['publish_clock'])
        self.odom_frame = values['frame_prefix'] + values['odom_frame']
        self.base_frame = values['frame_prefix'] + values['base_frame']
        start = ros_params.pose_param(values, 'start')
        if self.kinematic:
            self.plant = IdealVelocityPlant(start)
        else:
            self.plant = Plant(params, start, self.encoder, float(values['max_substep']),
                               seed=int(values['seed']), faults=faults)
        self.odometry: Optional[EncoderOdometry] = None
        self._applied = (0.0, 0.0)
        self._ticks = (0, 0) if self.kinematic else self.plant.encoder_ticks()
        self.covariances = None          # the truth: exact
        if values['measurement'] == 'encoders' and not self.kinematic:
            self.odometry = EncoderOdometry(self.robot, self.encoder.counts_per_rev, start)
            self.odometry.reset(start, self._ticks)
            self.covariances = encoder_covariances(self.robot, self.encoder.counts_per_rev,
                                                   self.encoder.angle_noise_std_rad,
                                                   self.dt_ns * 1e-9)
        self.step_index = 0
        self.command = (0.0, 0.0)
        self._command_sim_ns: Optional[int] = None
        self._answered = False
        self._waiting_since_ns = 0
        self._republished = False
        self._warned_timeout = False
        self._told_waiting = False

    @property
    def now_ns(self) -> int:
        """Simulated time [ns]."""
        return self.step_index * self.dt_ns

    def start(self) -> None:
        """Publish the initial state; stepping starts from here."""
        self.started = True
        self._publish_state()

    # Commands ---------------------------------------------------------------------------

    def wheel_duty_callback(self, msg: Float64MultiArray) -> None:
        """Duty for the next step: data = [left, right]."""
        if len(msg.data) != 2 or not all(math.isfinite(value) for value in msg.data):
            self.get_logger().warning(f'ignoring wheel_duty {list(msg.data)!r}: expected two '
                                      'finite numbers [left, right]', throttle_duration_sec=5.0)
            return
        left, right = msg.data
        self._take((right, left))

    def cmd_vel_callback(self, msg) -> None:
        """Velocity for the next step (kinematic model): Twist or TwistStamped."""
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        v, w = twist.linear.x, twist.angular.z
        if not (math.isfinite(v) and math.isfinite(w)):
            self.get_logger().warning('ignoring a non-finite cmd_vel', throttle_duration_sec=5.0)
            return
        self._take((v, w))

    def _take(self, command) -> None:
        # After a fault the motors stay at zero; the clock still steps on each answer.
        self.command = (0.0, 0.0) if self.latch.hold() else command
        self._command_sim_ns = self.now_ns
        self._answered = True
        if self.started and self.lockstep and not self.real_time:
            self._step()

    # Time -------------------------------------------------------------------------------

    def step_timer_callback(self) -> None:
        """Advance one step (real time), or watch the lockstep timeout (as fast as possible)."""
        if not self.started:
            return
        if self.lockstep and not self._answered:
            waited = self._steady.now().nanoseconds - self._waiting_since_ns
            if waited < self.lockstep_timeout_ns:
                return
            if not self._republished:
                # The odometry may have gone out before anyone listened: say it again.
                self._republished = True
                self._waiting_since_ns = self._steady.now().nanoseconds
                self._publish_state()
                return
            if self._command_sim_ns is None:
                # Before the first command ever the controllers are still starting (a launch
                # takes seconds under load): nothing is wrong yet, so no warning. Stepping
                # on gives them new odometry to answer (each answers a stamp once).
                if not self._told_waiting:
                    self.get_logger().info('no wheel command yet (the controllers are still '
                                           'starting?): stepping with zero until one comes')
                    self._told_waiting = True
            elif not self._warned_timeout:
                self.get_logger().warning(
                    f'no wheel command for {waited * 1e-9:.1f} s of wall time: stepping with '
                    'zero (warned once)')
                self._warned_timeout = True
            self.command = (0.0, 0.0)
        elif not self.lockstep and self._command_sim_ns is not None and \
                self.now_ns - self._command_sim_ns > self.cmd_timeout_ns:
            self.command = (0.0, 0.0)
        if self.lockstep and not self.real_time and self._answered:
            return  # stepped already, in the command callback
        self._step()

    def _step(self) -> None:
        dt = self.dt_ns * 1e-9
        self.plant.step(dt, *self.command)
        self.step_index += 1
        self._republished = False
        self._applied = self.command
        if not self.kinematic:
            self._ticks = self.plant.encoder_ticks()   # one reading a step, noise included
            scale = 2.0 * math.pi / self.encoder.counts_per_rev
            self.latch.update(self.now_ns * 1e-9, self._applied,
                              (self._ticks[0] * scale, self._ticks[1] * scale))
        if self.odometry is not None:
            self.odometry.update(self._ticks, dt)
        self._publish_state()

    def _publish_state(self) -> None:
        stamp_ns = self.now_ns
        stamp = ns_to_stamp(stamp_ns)
        if self.publish_clock:
            self.clock_publisher.publish(ClockMessage(clock=stamp))
        if self.kinematic:
            true_pose, true_v, true_w = self.plant.pose_p, self.plant.v, self.plant.w
        else:
            true_pose, (true_v, true_w) = self.plant.pose_p, self.plant.body_velocity
        truth = fill_odometry(Odometry(), stamp_ns, self.odom_frame, self.base_frame, true_pose,
                              true_v, true_w)
        if self.odometry is not None:
            odometry = fill_odometry(Odometry(), stamp_ns, self.odom_frame, self.base_frame,
                                     self.odometry.pose, self.odometry.v, self.odometry.w,
                                     self.covariances)
        else:
            odometry = fill_odometry(Odometry(), stamp_ns, self.odom_frame, self.base_frame,
                                     true_pose, true_v, true_w, self.covariances)
        self.odom_publisher.publish(odometry)
        self.truth_publisher.publish(truth)
        self.outputs.publish(odometry)
        if not self.kinematic:
            joints = JointState()
            joints.header.stamp = stamp
            joints.name = list(WHEEL_JOINTS)
            right_angle, left_angle = self.plant.wheel_angles_rad
            right_speed, left_speed = self.plant.wheel_speeds_rad_s
            right_torque, left_torque = self.plant.last_drive_torques_N_m
            joints.position = [left_angle, right_angle]
            joints.velocity = [left_speed, right_speed]
            joints.effort = [left_torque, right_torque]
            self.joint_publisher.publish(joints)
            # What the serial bridge publishes from the firmware: encoder counts, and the
            # duty applied over the step that ended here.
            raw = JointState()
            raw.header.stamp = stamp
            raw.name = list(WHEEL_JOINTS)
            right_ticks, left_ticks = self._ticks
            raw.position = [float(left_ticks), float(right_ticks)]
            raw.effort = [min(max(float(self._applied[1]), -1.0), 1.0),
                          min(max(float(self._applied[0]), -1.0), 1.0)]
            self.telemetry_publisher.publish(raw)
            # As serial_bridge: the robot's own clock beside the stamp (here one and the same).
            self.firmware_time_publisher.publish(TimeReference(
                header=raw.header, time_ref=stamp, source='sim_plant'))
        self._answered = False
        self._waiting_since_ns = self._steady.now().nanoseconds

    def _fault_changed(self) -> None:
        """At a fault the motors at zero at once; at a fault and a clear, /diagnostics."""
        if self.latch.fault is not None:
            self.command = (0.0, 0.0)
        array = DiagnosticArray(status=[self.latch.status('sim_plant: supervisor')])
        array.header.stamp = ns_to_stamp(self.now_ns)
        self.diagnostics_publisher.publish(array)

    def stop(self) -> None:
        """On shutdown the simulated motors get zero."""
        self.command = (0.0, 0.0)


def main(args=None) -> int:
    """Run the sim_plant node."""
    return run_node(SimPlant, args)


if __name__ == '__main__':
    sys.exit(main())
