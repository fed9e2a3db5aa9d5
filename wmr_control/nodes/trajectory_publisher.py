"""trajectory_publisher: the reference, sampled at a fixed rate, and the whole path once.

Publishes ``trajectory`` (trajectory_msgs/MultiDOFJointTrajectory, what kinematic_controller
reads: each tick the samples that fell due, header stamp = the trajectory's t = 0), the same
samples as ``reference`` (nav_msgs/Odometry: pose, v_r, w_r) and ``reference_accel``
(geometry_msgs/AccelStamped: v_r_dot, w_r_dot) for bags, analyze and viewers, and
``reference_path`` (nav_msgs/Path, transient local). Each sample is published ``lookahead``
seconds before its stamp, so a controller that receives odometry stamped t already holds the
reference for t (or the two samples around it) and never waits for it.
"""

import math
import sys
from typing import Any, Dict, Optional

from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_control.core.trajectories import Trajectory
from wmr_control.core.trajectory_catalog import make_trajectory
from wmr_control.ros import params as ros_params
from wmr_control.ros.convert import path_message, reference_messages, trajectory_message
from wmr_control.ros.runtime import lean_publisher, run_node
from wmr_control.ros.scheduling import REALTIME_PRIORITY

SPECS = [
    ros_params.Spec('trajectory', 'figure8', 'reference: square, figure8, circle, excitation '
                    '(for identify), csv:FILE (timed waypoints t,x,y) or path:FILE (waypoints '
                    'x,y, timed to be the fastest the motors follow)'),
    ros_params.Spec('time_scale', 1.0, 'figure8: stretch time by this factor', 1e-3, 1e3),
    ros_params.Spec('duration', 0.0, "length of the reference [s]; 0: the trajectory's own",
                    0.0, 1e6),
    ros_params.Spec('rate', 100.0, 'samples per second [Hz]', 1.0, 1000.0),
    ros_params.Spec('lookahead', 0.1, 'publish each sample this long before its stamp [s]',
                    0.0, 10.0),
    ros_params.Spec('start_time', -1.0,
                    "clock time of the trajectory's t = 0 [s]; negative: when the node starts "
                    '(start_delay after it)', -1.0, 1e10),
    ros_params.Spec('start_delay', 0.0, "start_time negative: the trajectory's t = 0 this long "
                    'after the node has started (its trajectory built) [s]', 0.0, 600.0),
    ros_params.Spec('frame_id', 'odom', 'frame of the reference poses', read_only=True),
    ros_params.FRAME_PREFIX,
    REALTIME_PRIORITY,
    ros_params.Spec('path_spacing', 0.5, 'time between poses of reference_path [s]', 1e-3,
                    1e3),
] + ros_params.ROBOT_SPECS + ros_params.MOTOR_SPECS   # path:FILE is timed to the model


def reference_qos(lookahead_s: float, rate_hz: float) -> QoSProfile:
    """Give the QoS of reference and reference_accel: reliable, transient local, deep."""
    depth = max(50, int(math.ceil(2 * lookahead_s * rate_hz)) + 10)
    return QoSProfile(depth=depth, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                      reliability=ReliabilityPolicy.RELIABLE)


def build_trajectory(values: Dict[str, Any]) -> Trajectory:
    """Build the trajectory the parameters describe (raises TrajectoryError if they don't).

    The robot.* and motor.* values (their defaults where absent) are the model a
    ``path:FILE`` is timed to.
    """
    duration = float(values['duration']) or None
    model = {spec.name: spec.default for spec in ros_params.ROBOT_SPECS + ros_params.MOTOR_SPECS}
    model.update({name: value for name, value in values.items() if name in model})
    return make_trajectory(values['trajectory'], time_scale=float(values['time_scale']),
                           duration_s=duration, robot=ros_params.robot_params(model),
                           motor=ros_params.motor_params(model))


class TrajectoryPublisher(Node):
    """Publishes the reference and its path."""

    def __init__(self, **kwargs):
        super().__init__('trajectory_publisher', **kwargs)
        ros_params.declare(self, SPECS)
        current = ros_params.values(self, SPECS)
        self.trajectory = build_trajectory(current)
        self._period_ns = int(round(1e9 / float(current['rate'])))
        self._lookahead_ns = int(round(float(current['lookahead']) * 1e9))
        self._frame_id = current['frame_prefix'] + current['frame_id']
        start = float(current['start_time'])
        # Taken after the build: timing a long path:FILE takes a while, which a fixed start on
        # a real robot's clock would lose.
        self._start_ns = (self.get_clock().now().nanoseconds
                          + int(round(float(current['start_delay']) * 1e9)) if start < 0
                          else int(round(start * 1e9)))
        self._next_index = 0
        self.add_on_set_parameters_callback(ros_params.validating_callback(
            self, SPECS, self._check_change, lambda _: None))

        # Transient local, deep enough for the look-ahead: a controller that subscribes late
        # (or after the first batch went out) still gets every sample it will need.
        ahead = reference_qos(float(current['lookahead']), float(current['rate']))
        # What the controller reads: the samples as a MultiDOFJointTrajectory, one stretch per
        # tick (the samples that fell due), each replacing the rest from its first point.
        self.trajectory_publisher = lean_publisher(self, MultiDOFJointTrajectory, 'trajectory',
                                                   ahead)
        # The same samples as Odometry + AccelStamped, for bags, analyze and viewers.
        self.reference_publisher = lean_publisher(self, Odometry, 'reference', ahead)
        self.accel_publisher = lean_publisher(self, AccelStamped, 'reference_accel', ahead)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        self.path_publisher = lean_publisher(self, Path, 'reference_path', latched)

        self._path_spacing_s = float(current['path_spacing'])
        self.publish_path(self._path_spacing_s)
        self.publish_due_callback()
        self.timer = self.create_timer(self._period_ns * 1e-9, self.publish_due_callback)
        self.get_logger().info(
            f'publishing {current["trajectory"]} ({self.trajectory.duration_s:.1f} s) at '
            f'{current["rate"]:g} Hz, {current["lookahead"]:g} s ahead')

    @staticmethod
    def _check_change(values: Dict[str, Any]) -> None:
        raise ValueError('trajectory_publisher parameters are read at start; restart the node '
                         'to change them')

    @property
    def start_ns(self) -> int:
        """Clock time of the trajectory's t = 0 [ns]."""
        return self._start_ns

    def start_at(self, start_ns: int) -> bool:
        """Move t = 0 earlier, to ``start_ns`` [ns], while no sample has gone out yet.

        For a robot whose start waits on something that may come sooner than its delay (the
        tracker: every node heard and the serial link up). Give whether it moved.
        """
        if self._next_index or start_ns >= self._start_ns:
            return False
        self._start_ns = start_ns
        self.publish_path(self._path_spacing_s)
        return True

    def _last_index(self) -> int:
        return int(math.floor(self.trajectory.duration_s * 1e9 / self._period_ns + 1e-9))

    def publish_due_callback(self) -> Optional[int]:
        """Publish every sample whose stamp is at most now + lookahead, once each."""
        horizon = self.get_clock().now().nanoseconds + self._lookahead_ns
        last_index = self._last_index()
        published = 0
        stretch = []
        # The newest sample due; at rest after the end only it is sent, not every one since
        # (with a start long past, start_time 0 on wall time say, they would be billions).
        newest_due = (horizon - self._start_ns) // self._period_ns
        while True:
            if self._next_index > last_index:
                self._next_index = max(self._next_index, newest_due)
            # After the end the reference holds its last pose at rest, one sample per tick.
            stamp = self._start_ns + self._next_index * self._period_ns
            if stamp > horizon:
                break
            t = min(self._next_index, last_index) * self._period_ns * 1e-9
            sample = self.trajectory.sample(t)
            if self._next_index > last_index:
                sample = sample._replace(v_m_s=0.0, w_rad_s=0.0, v_dot_m_s2=0.0,
                                         w_dot_rad_s2=0.0)
            odometry, accel = reference_messages(sample, stamp, self._frame_id)
            # The point's time from t = 0 is its stamp's, also at rest after the end.
            stretch.append(sample._replace(t_s=(stamp - self._start_ns) * 1e-9))
            self.accel_publisher.publish(accel)
            self.reference_publisher.publish(odometry)
            self._next_index += 1
            published += 1
        if stretch:
            self.trajectory_publisher.publish(trajectory_message(stretch, self._start_ns,
                                                                 self._frame_id))
        return published

    def publish_path(self, spacing_s: float) -> None:
        """Publish the whole reference as a latched nav_msgs/Path."""
        self.path_publisher.publish(path_message(self.trajectory.path(spacing_s),
                                                 max(self._start_ns, 0), self._frame_id))


def main(args=None) -> int:
    """Run the trajectory_publisher node."""
    return run_node(TrajectoryPublisher, args)


if __name__ == '__main__':
    sys.exit(main())
