"""Conversions between ROS messages and the core's plain values (no node logic here)."""

import math
from typing import List, Sequence, Tuple

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import (AccelStamped, PoseStamped, PoseWithCovarianceStamped,
                               Quaternion, Transform, TransformStamped, Twist)
from nav_msgs.msg import Odometry, Path
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from wmr_control.core.robot import Pose
from wmr_control.core.trajectories import ReferenceSample
from wmr_control.errors import InvalidCommandError

#: Joint names of the wheels, in the order of every wheel array this package publishes.
WHEEL_JOINTS = ('left_wheel_joint', 'right_wheel_joint')
#: The one joint of a trajectory message: the robot's tracked point, moving in the plane.
TRAJECTORY_JOINT = 'base_link'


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


#: The message types an external pose topic may carry (read as its publishers send them).
POSE_TYPES = (PoseStamped, PoseWithCovarianceStamped, Odometry)


def external_pose(msg) -> Pose:
    """(x, y, theta) of a PoseStamped, PoseWithCovarianceStamped (AMCL's) or Odometry."""
    pose = msg.pose.pose if hasattr(msg.pose, 'pose') else msg.pose
    return (pose.position.x, pose.position.y, quaternion_to_yaw(pose.orientation))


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


def odometry_transform(msg: Odometry) -> TransformStamped:
    """Give the odometry's pose as the transform frame_id -> child_frame_id, same stamp."""
    transform = TransformStamped()
    transform.header = msg.header
    transform.child_frame_id = msg.child_frame_id
    position = msg.pose.pose.position
    transform.transform.translation.x = position.x
    transform.transform.translation.y = position.y
    transform.transform.translation.z = position.z
    transform.transform.rotation = msg.pose.pose.orientation
    return transform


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


def path_message(samples: Sequence[ReferenceSample], start_ns: int, frame_id: str) -> Path:
    """Give the samples as a nav_msgs/Path, each pose stamped start_ns + its t (for viewers)."""
    path = Path()
    path.header.frame_id = frame_id
    path.header.stamp = ns_to_stamp(start_ns)
    for sample in samples:
        pose = PoseStamped()
        pose.header.frame_id = frame_id
        pose.header.stamp = ns_to_stamp(start_ns + int(sample.t_s * 1e9))
        pose.pose.position.x = float(sample.x_m)
        pose.pose.position.y = float(sample.y_m)
        pose.pose.orientation = yaw_to_quaternion(sample.theta_rad)
        path.poses.append(pose)
    return path


def trajectory_message(samples: Sequence[ReferenceSample], start_ns: int,
                       frame_id: str) -> MultiDOFJointTrajectory:
    """Encode reference samples as one MultiDOFJointTrajectory (the planner's form).

    header.stamp is the trajectory's t = 0 (``start_ns``); each point's time_from_start is
    its sample's t. The one joint, ``base_link``, carries the tracked point's pose in
    ``frame_id`` (transforms[0]: x, y and yaw), its body velocities (velocities[0]: linear.x
    = v, angular.z = w) and their rates (accelerations[0]).
    """
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = ns_to_stamp(start_ns)
    msg.header.frame_id = frame_id
    msg.joint_names = [TRAJECTORY_JOINT]
    for sample in samples:
        point = MultiDOFJointTrajectoryPoint()
        transform = Transform()
        transform.translation.x = float(sample.x_m)
        transform.translation.y = float(sample.y_m)
        transform.rotation = yaw_to_quaternion(sample.theta_rad)
        velocity, acceleration = Twist(), Twist()
        velocity.linear.x, velocity.angular.z = float(sample.v_m_s), float(sample.w_rad_s)
        acceleration.linear.x = float(sample.v_dot_m_s2)
        acceleration.angular.z = float(sample.w_dot_rad_s2)
        point.transforms, point.velocities = [transform], [velocity]
        point.accelerations = [acceleration]
        nanoseconds = int(round(sample.t_s * 1e9))
        point.time_from_start = Duration(sec=nanoseconds // 1_000_000_000,
                                         nanosec=nanoseconds % 1_000_000_000)
        msg.points.append(point)
    return msg


def trajectory_samples(msg: MultiDOFJointTrajectory) -> List[Tuple[int, ReferenceSample]]:
    """Decode a MultiDOFJointTrajectory into (clock stamp [ns], sample), in time order.

    Velocities and accelerations may be left out (zero then); a point's stamp is
    header.stamp + time_from_start. Raises InvalidCommandError on anything that cannot be
    tracked: no joint, points out of time order, non-finite values.
    """
    if not msg.joint_names and msg.points:
        raise InvalidCommandError('trajectory has points but no joint: name one joint '
                                  f'({TRAJECTORY_JOINT}) whose transforms are the poses')
    start_ns = stamp_to_ns(msg.header.stamp)
    result, previous = [], None
    for index, point in enumerate(msg.points):
        if not point.transforms:
            raise InvalidCommandError(f'trajectory point {index} has no transform')
        offset_ns = point.time_from_start.sec * 1_000_000_000 + point.time_from_start.nanosec
        if previous is not None and offset_ns <= previous:
            raise InvalidCommandError(
                f'trajectory point {index} is at {offset_ns * 1e-9:.3f} s, not after the one '
                f'before ({previous * 1e-9:.3f} s): time_from_start must increase')
        previous = offset_ns
        transform = point.transforms[0]
        velocity = point.velocities[0] if point.velocities else Twist()
        acceleration = point.accelerations[0] if point.accelerations else Twist()
        values = (offset_ns * 1e-9, transform.translation.x, transform.translation.y,
                  quaternion_to_yaw(transform.rotation), velocity.linear.x,
                  velocity.angular.z, acceleration.linear.x, acceleration.angular.z)
        if not all(math.isfinite(value) for value in values):
            raise InvalidCommandError(f'trajectory point {index} has a non-finite value')
        result.append((start_ns + offset_ns, ReferenceSample(*values)))
    return result


def robot_urdf(robot, base_frame: str = 'base_link') -> str:
    """Give a URDF of the robot drawn to its parameters, for viewers (Foxglove's 3D panel).

    ``base_frame`` is the axle midpoint P on the ground; the body is a box spanning the wheel
    track, the wheels are cylinders of the wheel radius at +-L, and two spheres mark P (blue)
    and the centre of mass C, ``com_offset`` ahead (red). The wheel joints are continuous
    about y, named as joint_states names them: robot_state_publisher turns the wheels in
    RViz, and the recorder writes their transforms into a bag; the rest is fixed.
    """
    r, half_track, offset = robot.wheel_radius_m, robot.half_track_m, robot.com_offset_m
    length = max(2.0 * abs(offset) + 4.0 * r, 1.2 * half_track)
    body = (f'<link name="{base_frame}"><visual><origin xyz="{offset / 2.0:.6g} 0 {r:.6g}"/>'
            f'<geometry><box size="{length:.6g} {1.6 * half_track:.6g} {r:.6g}"/></geometry>'
            '<material name="body"><color rgba="0.55 0.6 0.7 0.6"/></material></visual></link>')
    parts = ['<robot name="wmr">', body]
    for side, y in (('left', half_track), ('right', -half_track)):
        parts.append(f'<link name="{base_frame}_{side}_wheel"><visual><origin rpy="1.5708 0 0"/>'
                     f'<geometry><cylinder radius="{r:.6g}" length="{0.4 * r:.6g}"/></geometry>'
                     '<material name="wheel"><color rgba="0.1 0.1 0.1 1"/></material></visual>'
                     '</link>')
        parts.append(f'<joint name="{side}_wheel_joint" type="continuous">'
                     f'<parent link="{base_frame}"/><child link="{base_frame}_{side}_wheel"/>'
                     f'<origin xyz="0 {y:.6g} {r:.6g}"/><axis xyz="0 1 0"/></joint>')
    for name, x, color in (('P', 0.0, '0.1 0.3 0.9 1'), ('C', offset, '0.9 0.1 0.1 1')):
        parts.append(f'<link name="{base_frame}_point_{name}"><visual><geometry>'
                     f'<sphere radius="{0.3 * r:.6g}"/></geometry><material name="point_{name}">'
                     f'<color rgba="{color}"/></material></visual></link>')
        parts.append(f'<joint name="point_{name}_joint" type="fixed">'
                     f'<parent link="{base_frame}"/><child link="{base_frame}_point_{name}"/>'
                     f'<origin xyz="{x:.6g} 0 {2.0 * r:.6g}"/></joint>')
    parts.append('</robot>')
    return '\n'.join(parts) + '\n'
