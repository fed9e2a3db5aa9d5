"""kinematic_controller: odometry + trajectory -> commanded (v, w) by Kanayama's law.

The reference comes as trajectory_msgs/MultiDOFJointTrajectory on ``trajectory`` (header
stamp = the trajectory's t = 0; each point: the tracked point's pose, (v, w) and their rates
at time_from_start), from trajectory_publisher or any planner; a new message replaces what
was held from its first point on. Each odometry message is answered by one command with the
same stamp, computed against the trajectory sampled at that stamp (see ReferenceBuffer):
``cmd_accel`` (geometry_msgs/AccelStamped, the command's time derivative, the computed-torque
feedforward), then ``cmd_vel``
(geometry_msgs/TwistStamped, or Twist with ``use_stamped: false``), then ``tracking_error``
(geometry_msgs/Vector3Stamped: x = e_x [m], y = e_y [m], z = e_theta [rad], robot frame).

No odometry for ``odom_timeout`` seconds, or no reference covering it: a zero command, and a
warning once (not once per cycle); it resumes by itself.

With ``external_pose`` (a topic of geometry_msgs/PoseStamped, PoseWithCovarianceStamped or
nav_msgs/Odometry, whichever its publishers use: motion capture, AMCL, a localizer), the
pose it tracks is the odometry's moved into the external frame by a transform that follows
each external pose with a lag of ``external_pose.time_constant`` (core/pose_fusion.py): the
odometry's smoothness, the external frame's lack of drift, and no jump.
"""

import collections
import sys
from typing import Any, Dict, Optional, Tuple

from geometry_msgs.msg import AccelStamped, Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.event_handler import QoSRequestedIncompatibleQoSInfo, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, qos_policy_name_from_kind, QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_control.core.kanayama import KanayamaController, KanayamaGains, tracking_error
from wmr_control.core.pose_fusion import FusionParams, interpolate_pose, PoseCorrection
from wmr_control.core.reference_buffer import ReferenceBuffer
from wmr_control.core.robot import offset_pose, TRACKED_POINTS
from wmr_control.core.trajectories import ReferenceSample
from wmr_control.errors import InvalidCommandError, InvalidParameterError
from wmr_control.ros import params as ros_params
from wmr_control.ros.convert import (external_pose, ns_to_stamp, odometry_pose,
                                     odometry_velocity, POSE_TYPES, stamp_to_ns,
                                     trajectory_samples)
from wmr_control.ros.runtime import (FollowingSubscription, lean_publisher, lean_subscription,
                                     run_node)
from wmr_control.ros.scheduling import REALTIME_PRIORITY

SPECS = [
    ros_params.Spec('k_x', 10.0, 'Kanayama gain on the along-track error [1/s]', 1e-6, 1e4),
    ros_params.Spec('k_y', 64.0, 'Kanayama gain on the cross-track error [1/m^2]', 1e-6, 1e6),
    ros_params.Spec('k_theta', 16.0, 'Kanayama gain on the heading error [1/m]', 1e-6, 1e4),
    ros_params.Spec('tracked_point', 'P', 'point that follows the reference: P, the axle '
                    'midpoint, or C, the centre of mass (the paper)', choices=TRACKED_POINTS),
    ros_params.Spec('robot.com_offset', 0.05, 'distance from P forward to C [m]', -10.0, 10.0),
    ros_params.Spec('odom_timeout', 0.5, 'odometry older than this stops the output [s]', 1e-3,
                    60.0),
    ros_params.Spec('use_stamped', True, 'publish TwistStamped on cmd_vel (false: Twist)',
                    read_only=True),
    ros_params.Spec('frame_id', 'base_link', 'frame of cmd_vel and tracking_error',
                    read_only=True),
    ros_params.Spec('external_pose', '', 'topic of an external pose to track in (PoseStamped, '
                    'PoseWithCovarianceStamped or Odometry: motion capture, AMCL, a localizer), '
                    'fused with the odometry; empty: the odometry alone', read_only=True),
    ros_params.Spec('external_pose.time_constant', 1.0, 'lag with which the tracked pose '
                    'follows the external one [s]; 0: at once (a raw correction, with jumps)',
                    0.0, 600.0),
    ros_params.FRAME_PREFIX,
    REALTIME_PRIORITY,
]

#: How much odometry to keep for matching an external pose's stamp [ns].
POSE_HISTORY_NS = 2 * 10 ** 9


#: Odometry and reference stamps further apart than this are on different clocks: a run's
#: sim time starts near 0, wall time is decades past the epoch.
CLOCK_MISMATCH_NS = 3600 * 10 ** 9


class Settings:
    """The node's validated configuration."""

    def __init__(self, values: Dict[str, Any]):
        ros_params.check_choices(SPECS, values)
        self.gains = KanayamaGains(float(values['k_x']), float(values['k_y']),
                                   float(values['k_theta']))
        self.offset_m = (float(values['robot.com_offset'])
                         if values['tracked_point'] == 'C' else 0.0)
        self.odom_timeout_ns = int(float(values['odom_timeout']) * 1e9)
        if self.odom_timeout_ns <= 0:
            raise InvalidParameterError('odom_timeout must be > 0')
        self.fusion = FusionParams(float(values['external_pose.time_constant']))


class KinematicController(Node):
    """Kanayama's law between odometry and cmd_vel."""

    def __init__(self, **kwargs):
        super().__init__('kinematic_controller', **kwargs)
        ros_params.declare(self, SPECS)
        current = ros_params.values(self, SPECS)
        self.settings = Settings(current)
        self.controller = KanayamaController(self.settings.gains)
        self._use_stamped = bool(current['use_stamped'])
        self._frame_id = current['frame_prefix'] + current['frame_id']
        self.references = ReferenceBuffer()
        self.rejected_trajectories = 0
        self.clock_mismatch = False   # told once, cleared when the clocks agree again
        self._pending: Optional[Odometry] = None
        self._last_odom_ns: Optional[int] = None
        self._last_answered_ns: Optional[int] = None
        self._stopped = True
        self.shutting_down = False
        self.commands_sent = 0
        self.external_ignored = 0
        self.add_on_set_parameters_callback(ros_params.validating_callback(
            self, [spec for spec in SPECS if not spec.read_only],
            Settings, self._apply))

        self.accel_publisher = lean_publisher(self, AccelStamped, 'cmd_accel', 10)
        self.cmd_publisher = lean_publisher(self, TwistStamped if self._use_stamped else Twist,
                                            'cmd_vel', 10)
        self.error_publisher = lean_publisher(self, Vector3Stamped, 'tracking_error', 10)
        # Two readers of one topic: a transient-local one gets what a latched publisher (the
        # trajectory_publisher) sent before we joined, and a volatile one matches a planner
        # publishing with the default QoS, which a transient-local reader would not (DDS
        # refuses a reader more durable than its writer). A message both deliver is taken once.
        self._latched_reader = self.create_subscription(
            MultiDOFJointTrajectory, 'trajectory', self.trajectory_callback,
            QoSProfile(depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                       reliability=ReliabilityPolicy.RELIABLE),
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        # Only the volatile reader says when a writer cannot match (a best-effort one): the
        # transient-local one refuses every default-QoS planner by design.
        self._volatile_reader = self.create_subscription(
            MultiDOFJointTrajectory, 'trajectory', self.volatile_trajectory_callback,
            QoSProfile(depth=1000, durability=DurabilityPolicy.VOLATILE,
                       reliability=ReliabilityPolicy.RELIABLE),
            event_callbacks=SubscriptionEventCallbacks(
                incompatible_qos=self.incompatible_qos_callback))
        self._seen_trajectories: 'collections.OrderedDict[tuple, None]' = \
            collections.OrderedDict()
        lean_subscription(self, Odometry, 'odom', self.odom_callback, 10)
        # The external pose: the odometry's poses of the last seconds, to match its stamps.
        self.correction: Optional[PoseCorrection] = None
        self._odometry_poses: 'collections.deque[Tuple[int, tuple]]' = collections.deque()
        if current['external_pose']:
            self.correction = PoseCorrection(self.settings.fusion)
            self.external_subscription = FollowingSubscription(
                self, current['external_pose'], POSE_TYPES, self.external_pose_callback, 10)
        self.watchdog = self.create_timer(0.05, self.watchdog_callback)
        # Said now, also because rclpy's first log call in a process takes some 100 ms
        # (dynamic_controller): paid here, not by the odometry after the first command.
        self.get_logger().info('waiting for odom and a trajectory')

    def _apply(self, settings: Settings) -> None:
        self.settings = settings
        self.controller = KanayamaController(settings.gains)
        if self.correction is not None:
            self.correction.params = settings.fusion

    def external_pose_callback(self, msg) -> None:
        """Move the odometry -> external transform toward this pose (at its stamp)."""
        stamp = stamp_to_ns(msg.header.stamp)
        poses = self._odometry_poses
        if not poses or not poses[0][0] <= stamp <= poses[-1][0] + self.settings.odom_timeout_ns:
            self.external_ignored += 1
            return     # no odometry of its time to compare it with (too old, or from ahead)
        # The odometry's pose at the external pose's stamp: the nearest one before it and
        # after it, interpolated.
        before = max((entry for entry in poses if entry[0] <= stamp), key=lambda e: e[0])
        after = next((entry for entry in poses if entry[0] >= stamp), before)
        share = 0.0 if after[0] == before[0] else (stamp - before[0]) / (after[0] - before[0])
        odometry = interpolate_pose(before[1], after[1], share)
        self.correction.update(stamp * 1e-9, external_pose(msg), odometry)

    def incompatible_qos_callback(self, event: QoSRequestedIncompatibleQoSInfo) -> None:
        """Say that a trajectory publisher cannot reach us, and why."""
        policy = qos_policy_name_from_kind(event.last_policy_kind)
        self.get_logger().warning(
            f'a publisher of trajectory offers a QoS this node cannot read ({policy} '
            'incompatible; it reads reliable, volatile or transient local): its plans will '
            f'not arrive ({event.total_count} such publishers so far)')

    def _first_time(self, msg: MultiDOFJointTrajectory) -> bool:
        """Tell whether this message was not taken already (by the other reader)."""
        points = msg.points
        key = (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
               len(points),
               tuple((point.time_from_start.sec, point.time_from_start.nanosec)
                     for point in (points[:1] + points[-1:])))
        if key in self._seen_trajectories:
            return False
        self._seen_trajectories[key] = None
        if len(self._seen_trajectories) > 64:
            self._seen_trajectories.popitem(last=False)
        return True

    def volatile_trajectory_callback(self, msg: MultiDOFJointTrajectory) -> None:
        """Take a stretch from the volatile reader, unless the latched one has them all.

        The volatile reader matches every publisher, the latched one the latched publishers
        only: when both match as many, each message is the latched reader's too, in order
        (history first), so this copy is dropped before it can arrive ahead of the history.
        """
        if self._volatile_reader.get_publisher_count() <= \
                self._latched_reader.get_publisher_count():
            return
        self.trajectory_callback(msg)

    def trajectory_callback(self, msg: MultiDOFJointTrajectory) -> None:
        """Take a stretch of trajectory (it replaces the rest from its first point on)."""
        if not self._first_time(msg):
            return
        try:
            points = trajectory_samples(msg)
        except InvalidCommandError as error:
            self.rejected_trajectories += 1
            self.get_logger().error(f'trajectory refused: {error}')
            return
        if not points:
            return
        self.references.replace_from(points)
        self._resume(points[-1][0])

    def _resume(self, stamp: int) -> None:
        if self._pending is not None and stamp >= stamp_to_ns(self._pending.header.stamp):
            pending, self._pending = self._pending, None
            self._control(pending)

    def odom_callback(self, msg: Odometry) -> None:
        """Answer the measurement with a command stamped like it."""
        if self.shutting_down:
            return  # after stop(): nothing may follow the zero command
        stamp = stamp_to_ns(msg.header.stamp)
        if stamp == self._last_answered_ns:
            return  # the same measurement again (a re-sent odometry): answered already
        if self._last_answered_ns is not None and stamp < self._last_answered_ns:
            self.get_logger().warning('odometry went back in time (a restarted simulation?): '
                                      'forgetting the old reference samples')
            self.references = ReferenceBuffer()
            # And the old poses, which no external pose of the new time could match.
            self._odometry_poses.clear()
        self._last_answered_ns = stamp
        self._last_odom_ns = self.get_clock().now().nanoseconds
        if self.correction is not None:
            self._odometry_poses.append((stamp, odometry_pose(msg)))
            while self._odometry_poses[0][0] < stamp - POSE_HISTORY_NS:
                self._odometry_poses.popleft()
        if self._pending is not None:
            # The reference for the older one never came: answer it with what there is.
            pending, self._pending = self._pending, None
            self._control(pending, force=True)
        self._control(msg)

    def _reference_for(self, stamp: int, force: bool) -> Tuple[Optional[ReferenceSample], bool]:
        sample = self.references.at(stamp)
        if sample is None and not force:
            return None, True  # wait for the trajectory to cover it
        if sample is not None:
            return sample, False
        latest = self.references.latest_stamp_before(stamp)
        if latest is not None and stamp - latest <= self.settings.odom_timeout_ns:
            return self.references.latest_before(stamp), False
        return None, False

    def _control(self, msg: Odometry, force: bool = False) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        newest = self.references.newest_ns()
        if newest is not None and abs(stamp - newest) > CLOCK_MISMATCH_NS:
            # Sim time against wall time: no reference will ever cover this odometry.
            if not self.clock_mismatch:
                self.get_logger().error(
                    f'odometry is stamped {stamp * 1e-9:.3f} s and the reference '
                    f'{newest * 1e-9:.3f} s: they are on different clocks (sim time and wall '
                    'time). Set use_sim_time the same on every node of the pipeline (true '
                    'with sim_plant, false with serial_bridge); commanding zero until then')
                self.clock_mismatch = True
            self._stop('odometry and reference on different clocks')
            return
        if self.clock_mismatch:
            self.get_logger().info('odometry and reference now on the same clock')
            self.clock_mismatch = False
        reference, wait = self._reference_for(stamp, force)
        if reference is None:
            if wait:
                self._pending = msg
            else:
                self._stop('no reference covers the odometry stamped '
                           f'{stamp * 1e-9:.3f} s; is trajectory_publisher running?')
            return
        pose = odometry_pose(msg)
        if self.correction is not None:
            pose = self.correction.apply(pose)
        v, w = odometry_velocity(msg)
        tracked = offset_pose(pose, self.settings.offset_m)
        error = tracking_error(tracked, reference.pose)
        v_c, w_c = self.controller.command(error, reference)
        v_c_dot, w_c_dot = self.controller.command_rate(error, reference, v, w,
                                                        self.settings.offset_m)
        self._publish(stamp, v_c, w_c, v_c_dot, w_c_dot)
        if self._stopped:      # after the command is out: a log call takes a while
            self.get_logger().info('odometry and reference present: commanding')
            self._stopped = False
        error_msg = Vector3Stamped()
        error_msg.header.stamp = ns_to_stamp(stamp)
        error_msg.header.frame_id = self._frame_id
        error_msg.vector.x, error_msg.vector.y, error_msg.vector.z = (float(e) for e in error)
        self.error_publisher.publish(error_msg)

    def _publish(self, stamp_ns: int, v: float, w: float, v_dot: float, w_dot: float) -> None:
        accel = AccelStamped()
        accel.header.stamp = ns_to_stamp(stamp_ns)
        accel.header.frame_id = self._frame_id
        accel.accel.linear.x = float(v_dot)
        accel.accel.angular.z = float(w_dot)
        self.accel_publisher.publish(accel)
        if self._use_stamped:
            command = TwistStamped()
            command.header = accel.header
            twist = command.twist
        else:
            command = twist = Twist()
        twist.linear.x = float(v)
        twist.angular.z = float(w)
        self.cmd_publisher.publish(command)
        self.commands_sent += 1

    def _stop(self, why: str) -> None:
        if not self._stopped:
            self.get_logger().warning(f'{why}: commanding zero velocity')
            self._stopped = True
        self._publish(self.get_clock().now().nanoseconds, 0.0, 0.0, 0.0, 0.0)

    def watchdog_callback(self) -> None:
        """Zero command (once) when odometry has gone stale."""
        if self._last_odom_ns is None or self._stopped:
            return
        age = self.get_clock().now().nanoseconds - self._last_odom_ns
        if age > self.settings.odom_timeout_ns:
            self._stop(f'no odometry for {age * 1e-9:.2f} s')

    def stop(self) -> None:
        """On shutdown: a last zero command."""
        self.shutting_down = True
        self._stopped = False
        self._stop('shutting down')


def main(args=None) -> int:
    """Run the kinematic_controller node."""
    return run_node(KinematicController, args)


if __name__ == '__main__':
    sys.exit(main())
