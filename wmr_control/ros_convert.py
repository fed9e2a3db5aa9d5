"""Conversions between ROS messages and the core's plain values (no node logic here)."""

import math
from typing import Tuple

from builtin_interfaces.msg import Time
from geometry_msgs.msg import AccelStamped, Quaternion
from nav_msgs.msg import Odometry

from wmr_control.core.robot import Pose
from wmr_control.core.trajectories import ReferenceSample

#: Joint names of the wheels, in the order of every wheel array this package publishes.
WHEEL_JOINTS = ('left_wheel_joint', 'right_wheel_joint')


def yaw_to_quaternion(yaw_rad: float) -> Quaternion:
    """Give a rotation about z by ``yaw_rad`` (REP 103: counter-clockwise positive)."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2.0), w=math.cos(yaw_rad / 2.0))


def quaternion_to_yaw(q: Quaternion) -> float:
    """Yaw of a quaternion (the robot moves in the plane)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def stamp_to_ns(stamp: Time) -> int:
    """Convert a header stamp to integer nanoseconds (exact, for matching stamps)."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(nanoseconds: int) -> Time:
    """Integer nanoseconds as a header stamp."""
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def odometry_pose(msg: Odometry) -> Pose:
    """(x, y, theta) of an Odometry message's pose."""
    position = msg.pose.pose.position
    return (position.x, position.y, quaternion_to_yaw(msg.pose.pose.orientation))


def odometry_velocity(msg: Odometry) -> Tuple[float, float]:
    """(v, w) of an Odometry message's twist (in its child frame)."""
    return msg.twist.twist.linear.x, msg.twist.twist.angular.z


def fill_odometry(msg: Odometry, stamp_ns: int, frame_id: str, child_frame_id: str, pose: Pose,
                  v: float, w: float, covariances=None) -> Odometry:
    """Fill an Odometry message in place (pose in frame_id, twist in child_frame_id).

    ``covariances``: (pose, twist) diagonals of six, as core.odometry.encoder_covariances
    gives them; None leaves both matrices zero (a simulator's truth).
    """
    if covariances is not None:
        for matrix, diagonal in zip((msg.pose.covariance, msg.twist.covariance), covariances):
            for index, value in enumerate(diagonal):
                matrix[7 * index] = float(value)
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose.position.x = float(pose[0])
    msg.pose.pose.position.y = float(pose[1])
    msg.pose.pose.position.z = 0.0
    msg.pose.pose.orientation = yaw_to_quaternion(pose[2])
    msg.twist.twist.linear.x = float(v)
    msg.twist.twist.angular.z = float(w)
    return msg


def reference_messages(sample: ReferenceSample, stamp_ns: int,
                       frame_id: str) -> Tuple[Odometry, AccelStamped]:
    """Encode the reference as Odometry (pose, v_r, w_r) and AccelStamped (rates)."""
    odometry = fill_odometry(Odometry(), stamp_ns, frame_id, 'reference', sample.pose,
                             sample.v_m_s, sample.w_rad_s)
    accel = AccelStamped()
    accel.header = odometry.header
    accel.accel.linear.x = float(sample.v_dot_m_s2)
    accel.accel.angular.z = float(sample.w_dot_rad_s2)
    return odometry, accel


def reference_from_messages(odometry: Odometry, accel: AccelStamped) -> ReferenceSample:
    """Decode a ReferenceSample from the two reference messages (t is the stamp in seconds)."""
    x, y, theta = odometry_pose(odometry)
    v, w = odometry_velocity(odometry)
    return ReferenceSample(stamp_to_ns(odometry.header.stamp) * 1e-9, x, y, theta, v, w,
                           accel.accel.linear.x, accel.accel.angular.z)
