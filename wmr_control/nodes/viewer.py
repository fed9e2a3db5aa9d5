"""viewer: the running robot, live in Foxglove, with no ROS install on the viewing side.

    viewer --ros-args -p port:=8765     # joins any running graph
    tracker --ros-args -p viewer:=8765  # the same, in the tracker's process

Serves the Foxglove WebSocket protocol (the ``foxglove-sdk`` package): open the Foxglove app,
connect to ws://localhost:8765, import config/foxglove_layout.json. Channels:
  /tf            foxglove.FrameTransforms: odom -> base_link, from the odometry
  /robot         foxglove.SceneUpdate: the body, the wheels, P (blue) and C (red), drawn to
                 robot.wheel_radius, robot.half_track, robot.com_offset, locked to base_link
                 (it moves with /tf)
  /paths         foxglove.SceneUpdate in odom: the reference path and the path driven so far
  /odom, /reference, /cmd_vel, /tracking_error, /wheel_torque, /wheel_duty,
  /wheel_telemetry, /diagnostics
                 JSON named and shaped as the ROS messages (nav_msgs/msg/Odometry, ...:
                 pose.pose.position.x, twist.linear.x, vector.x, effort[0], data[0],
                 status[0].level, ...), each with header.stamp as {sec, nsec}, the form the
                 app's timestamp methods read, so the same layout plots bags and live
The server declares the ``time`` capability and broadcasts the graph's time (the odometry's
stamps: simulated time on sim_plant); every channel's log time is that time, the scene's
too. Each channel sends at most ``rate`` messages a second (by the messages' own stamps);
the scene every second of wall time, for clients that join late. The SDK keeps a bounded
backlog per client and drops a slow client's oldest messages, so no client can hold up the
control loop. The SDK accepts clients that offer the ``foxglove.sdk.v1`` subprotocol (the
Foxglove app; Lichtblick from its December 2025 releases): docs/INTERFACES.md.
"""

import json
import math
import sys
from typing import Dict, List, Optional

from diagnostic_msgs.msg import DiagnosticArray
import foxglove
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import (Color, CubePrimitive, CylinderPrimitive, FrameTransform,
                               FrameTransforms, LinePrimitive, LinePrimitiveLineType, Point3,
                               Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive,
                               Timestamp, Vector3)
from geometry_msgs.msg import TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from wmr_control.core.robot import RobotParams
from wmr_control.errors import InvalidParameterError
from wmr_control.ros import params as ros_params
from wmr_control.ros.convert import stamp_to_ns
from wmr_control.ros.runtime import lean_subscription, run_node

SPECS = [
    ros_params.Spec('port', 8765, 'WebSocket port: Foxglove connects to ws://HOST:PORT', 1,
                    65535, read_only=True),
    ros_params.Spec('host', '127.0.0.1', 'address to listen on (0.0.0.0: every interface)',
                    read_only=True),
    ros_params.Spec('rate', 50.0, 'most messages a second on each channel [Hz]', 0.1, 1000.0),
    ros_params.Spec('path_points', 5000, 'points of the driven path kept (the oldest go)', 10,
                    1000000),
] + ros_params.GEOMETRY_SPECS

#: What the viewer serves: topic -> schema name (JSON ones carry the ROS field names).
VIEWER_TOPICS = {'/tf': 'foxglove.FrameTransforms', '/robot': 'foxglove.SceneUpdate',
                 '/paths': 'foxglove.SceneUpdate', '/odom': 'nav_msgs/msg/Odometry',
                 '/reference': 'nav_msgs/msg/Odometry',
                 '/cmd_vel': 'geometry_msgs/msg/TwistStamped',
                 '/tracking_error': 'geometry_msgs/msg/Vector3Stamped',
                 '/wheel_torque': 'sensor_msgs/msg/JointState',
                 '/wheel_duty': 'std_msgs/msg/Float64MultiArray',
                 '/wheel_telemetry': 'sensor_msgs/msg/JointState',
                 '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}

#: The header every stamped JSON message carries (the app reads header.stamp.{sec,nsec}).
HEADER_PATHS = ('header.stamp.sec', 'header.stamp.nsec')


def _number_schema(*paths: str) -> Dict:
    """Give a JSON schema of nested objects ending in numbers ('a.b.c'; 'name[]' an array)."""
    schema: Dict = {'type': 'object', 'properties': {}}
    for path in paths:
        node = schema
        parts = path.split('.')
        for index, part in enumerate(parts):
            last = index == len(parts) - 1
            if part.endswith('[]'):
                node['properties'][part[:-2]] = {'type': 'array', 'items': {'type': 'number'}}
                break
            child = node['properties'].setdefault(
                part, {'type': 'number'} if last else {'type': 'object', 'properties': {}})
            node = child
    return schema


def _stamp(nanoseconds: int) -> Timestamp:
    return Timestamp(sec=nanoseconds // 1_000_000_000, nsec=nanoseconds % 1_000_000_000)


def _color(r: float, g: float, b: float, a: float = 1.0) -> Color:
    return Color(r=r, g=g, b=b, a=a)


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, rotation=None) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z),
                orientation=rotation or Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def robot_entity(robot: RobotParams, frame: str, stamp_ns: int = 0) -> SceneEntity:
    """Give the robot as a scene entity locked to its own frame (P on the ground at 0).

    Locked to ``frame``, it follows that frame's transform as it changes; an entity that is
    not locked keeps the place its frame had at ``stamp_ns``.
    """
    r, half_track, offset = robot.wheel_radius_m, robot.half_track_m, robot.com_offset_m
    length = max(2.0 * abs(offset) + 4.0 * r, 1.2 * half_track)
    # A cylinder's axis is its z: turned a quarter about x, it lies along y (the axle).
    axle = Quaternion(x=math.sin(math.pi / 4), y=0.0, z=0.0, w=math.cos(math.pi / 4))
    wheels = [CylinderPrimitive(pose=_pose(0.0, y, r, axle),
                                size=Vector3(x=2 * r, y=2 * r, z=0.4 * r), bottom_scale=1.0,
                                top_scale=1.0, color=_color(0.1, 0.1, 0.1))
              for y in (half_track, -half_track)]
    ball = Vector3(x=0.6 * r, y=0.6 * r, z=0.6 * r)
    points = [SpherePrimitive(pose=_pose(x, 0.0, 2.0 * r), size=ball, color=color)
              for x, color in ((0.0, _color(0.1, 0.3, 0.9)), (offset, _color(0.9, 0.1, 0.1)))]
    body = CubePrimitive(pose=_pose(offset / 2.0, 0.0, r),
                         size=Vector3(x=length, y=1.6 * half_track, z=r),
                         color=_color(0.55, 0.6, 0.7, 0.6))
    return SceneEntity(timestamp=_stamp(stamp_ns), frame_id=frame, id='robot',
                       frame_locked=True, cubes=[body], cylinders=wheels, spheres=points)


def path_entity(name: str, frame: str, points: List[tuple], color: Color,
                stamp_ns: int = 0) -> SceneEntity:
    """Give a path as a line strip entity in ``frame``."""
    line = LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose(), thickness=0.02,
                         points=[Point3(x=x, y=y, z=0.0) for x, y in points], color=color)
    return SceneEntity(timestamp=_stamp(stamp_ns), frame_id=frame, id=name, lines=[line])


def header_json(stamp_ns: int, frame_id: str = '') -> Dict:
    """Give a std_msgs/Header as the app reads it: the stamp as {sec, nsec}."""
    return {'stamp': {'sec': stamp_ns // 1_000_000_000, 'nsec': stamp_ns % 1_000_000_000},
            'frame_id': frame_id}


def _json_schema(name: str, schema: Dict) -> foxglove.Schema:
    """Name a JSON schema as the ROS message it mirrors (the app matches panels by name)."""
    return foxglove.Schema(name=name, encoding='jsonschema', data=json.dumps(schema).encode())


class Viewer(Node):
    """Serve the pipeline's state to Foxglove over its WebSocket protocol."""

    def __init__(self, **kwargs):
        super().__init__('viewer', **kwargs)
        values = ros_params.declare_start_only(self, SPECS)
        self.robot = ros_params.geometry(values)
        self.period_ns = int(1e9 / float(values['rate']))
        self.path_points = int(values['path_points'])
        self.frames = ('odom', 'base_link')
        self.driven: List[tuple] = []
        self.reference_path: List[tuple] = []
        self.sent: Dict[str, int] = {}        # topic -> stamp of the last message sent
        self.messages_sent = 0
        self.context_foxglove = foxglove.Context()
        try:
            self.server = foxglove.start_server(name='wmr_control', host=values['host'],
                                                port=int(values['port']),
                                                capabilities=[foxglove.Capability.Time],
                                                context=self.context_foxglove)
        except Exception as error:  # noqa: B902 - the SDK raises its own for a taken port
            raise InvalidParameterError(f"viewer: cannot serve on {values['host']}:"
                                        f"{values['port']}: {error}; choose another port") \
                from None
        self.port = self.server.port
        context = self.context_foxglove
        self.tf_channel = FrameTransformsChannel('/tf', context=context)
        self.robot_channel = SceneUpdateChannel('/robot', context=context)
        self.paths_channel = SceneUpdateChannel('/paths', context=context)
        odometry = _number_schema(*HEADER_PATHS, 'pose.pose.position.x', 'pose.pose.position.y',
                                  'pose.pose.orientation.z', 'pose.pose.orientation.w',
                                  'twist.twist.linear.x', 'twist.twist.angular.z')
        diagnostics = _number_schema(*HEADER_PATHS)
        diagnostics['properties']['status'] = {'type': 'array', 'items': {
            'type': 'object', 'properties': {
                'level': {'type': 'integer'}, 'name': {'type': 'string'},
                'message': {'type': 'string'}, 'hardware_id': {'type': 'string'},
                'values': {'type': 'array', 'items': {'type': 'object', 'properties': {
                    'key': {'type': 'string'}, 'value': {'type': 'string'}}}}}}}
        schemas = {
            '/odom': odometry, '/reference': odometry,
            '/cmd_vel': _number_schema(*HEADER_PATHS, 'twist.linear.x', 'twist.angular.z'),
            '/tracking_error': _number_schema(*HEADER_PATHS, 'vector.x', 'vector.y',
                                              'vector.z'),
            '/wheel_torque': _number_schema(*HEADER_PATHS, 'effort[]'),
            '/wheel_duty': _number_schema(*HEADER_PATHS, 'data[]'),
            '/wheel_telemetry': _number_schema(*HEADER_PATHS, 'position[]', 'effort[]'),
            '/diagnostics': diagnostics,
        }
        self.json_channels = {
            topic: foxglove.Channel(topic, schema=_json_schema(VIEWER_TOPICS[topic], schema),
                                    message_encoding='json', context=context)
            for topic, schema in schemas.items()}

        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        lean_subscription(self, Odometry, 'odom', self.odom_callback, 100)
        lean_subscription(self, Odometry, 'reference', self.reference_callback, QoSProfile(
            depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL,
            reliability=ReliabilityPolicy.RELIABLE))
        lean_subscription(self, Path, 'reference_path', self.reference_path_callback, latched)
        lean_subscription(self, TwistStamped, 'cmd_vel', self.cmd_vel_callback, 100)
        lean_subscription(self, Vector3Stamped, 'tracking_error', self.tracking_error_callback,
                          100)
        lean_subscription(self, JointState, 'wheel_torque', self.wheel_torque_callback, 100)
        lean_subscription(self, Float64MultiArray, 'wheel_duty', self.wheel_duty_callback, 100)
        lean_subscription(self, JointState, 'wheel_telemetry', self.wheel_telemetry_callback,
                          100)
        lean_subscription(self, DiagnosticArray, '/diagnostics', self.diagnostics_callback, 10)
        self._latest_ns = 0
        # The time line begins at the first odometry: nothing is logged before it (a latched
        # path comes first, and at time 0 it would sit apart from the run in a client).
        self._timed = False
        # The scene again every second of wall time: a client that joins late gets it.
        self.scene_timer = self.create_timer(1.0, self.scene_timer_callback,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"serving Foxglove on ws://{values['host']}:{self.port}")

    def _due(self, topic: str, stamp_ns: int) -> bool:
        last = self.sent.get(topic)
        if last is not None and 0 <= stamp_ns - last < self.period_ns:
            return False
        self.sent[topic] = stamp_ns
        return True

    def _send_json(self, topic: str, message: Dict, stamp_ns: int) -> None:
        self.json_channels[topic].log(json.dumps(message), log_time=stamp_ns)
        self.messages_sent += 1

    def odom_callback(self, msg: Odometry) -> None:
        """Move the robot (/tf), extend the driven path, and forward the odometry."""
        stamp = stamp_to_ns(msg.header.stamp)
        self._latest_ns = stamp
        first = not self._timed
        self._timed = True
        self.frames = (msg.header.frame_id or 'odom', msg.child_frame_id or 'base_link')
        position = msg.pose.pose.position
        self.driven.append((position.x, position.y))
        del self.driven[:-self.path_points]
        if not self._due('/odom', stamp):
            return
        self.server.broadcast_time(stamp)
        rotation = msg.pose.pose.orientation
        self.tf_channel.log(FrameTransforms(transforms=[FrameTransform(
            timestamp=_stamp(stamp), parent_frame_id=self.frames[0],
            child_frame_id=self.frames[1],
            translation=Vector3(x=position.x, y=position.y, z=0.0),
            rotation=Quaternion(x=rotation.x, y=rotation.y, z=rotation.z, w=rotation.w))]),
            log_time=stamp)
        self._send_json('/odom', _odometry_json(msg), stamp)
        if first:
            self.scene_timer_callback()     # the robot and a path that came before, now

    def reference_callback(self, msg: Odometry) -> None:
        """Forward the reference sample (for the v, w and x-y plots)."""
        stamp = stamp_to_ns(msg.header.stamp)
        if self._due('/reference', stamp):
            self._send_json('/reference', _odometry_json(msg), stamp)

    def reference_path_callback(self, msg: Path) -> None:
        """Keep the reference path; the scene shows it."""
        self.reference_path = [(pose.pose.position.x, pose.pose.position.y)
                               for pose in msg.poses]
        self.scene_timer_callback()

    def cmd_vel_callback(self, msg: TwistStamped) -> None:
        """Forward the command."""
        stamp = stamp_to_ns(msg.header.stamp)
        if self._due('/cmd_vel', stamp):
            self._send_json('/cmd_vel', {
                'header': header_json(stamp, msg.header.frame_id),
                'twist': {'linear': {'x': msg.twist.linear.x},
                          'angular': {'z': msg.twist.angular.z}}}, stamp)

    def tracking_error_callback(self, msg: Vector3Stamped) -> None:
        """Forward the tracking error."""
        stamp = stamp_to_ns(msg.header.stamp)
        if self._due('/tracking_error', stamp):
            vector = msg.vector
            self._send_json('/tracking_error', {
                'header': header_json(stamp, msg.header.frame_id),
                'vector': {'x': vector.x, 'y': vector.y, 'z': vector.z}}, stamp)

    def wheel_torque_callback(self, msg: JointState) -> None:
        """Forward the wheel torques (left, right)."""
        stamp = stamp_to_ns(msg.header.stamp)
        if self._due('/wheel_torque', stamp):
            self._send_json('/wheel_torque', {'header': header_json(stamp),
                                              'effort': [float(e) for e in msg.effort]}, stamp)

    def wheel_duty_callback(self, msg: Float64MultiArray) -> None:
        """Forward the wheel duties (left, right), at the latest odometry's stamp.

        The ROS message has no header; the live one is given the stamp it is logged at,
        which is what the layout's receiveTime reads in a bag and live alike.
        """
        stamp = self._latest_ns
        if self._timed and self._due('/wheel_duty', stamp):
            self._send_json('/wheel_duty', {'header': header_json(stamp),
                                            'data': [float(d) for d in msg.data]}, stamp)

    def wheel_telemetry_callback(self, msg: JointState) -> None:
        """Forward what the wheels did: angles and the duty applied over the step."""
        stamp = stamp_to_ns(msg.header.stamp)
        if self._due('/wheel_telemetry', stamp):
            self._send_json('/wheel_telemetry', {
                'header': header_json(stamp, msg.header.frame_id),
                'position': [float(q) for q in msg.position],
                'effort': [float(e) for e in msg.effort]}, stamp)

    def diagnostics_callback(self, msg: DiagnosticArray) -> None:
        """Forward /diagnostics as it is (the layout's diagnostics panel reads it)."""
        stamp = stamp_to_ns(msg.header.stamp) or self._latest_ns
        if not self._timed:
            return
        self._send_json('/diagnostics', {
            'header': header_json(stamp, msg.header.frame_id),
            'status': [{'level': _level(status.level), 'name': status.name,
                        'message': status.message, 'hardware_id': status.hardware_id,
                        'values': [{'key': kv.key, 'value': kv.value} for kv in status.values]}
                       for status in msg.status]}, stamp)

    def scene_timer_callback(self) -> None:
        """Send the robot and the paths (again: a client that joined late gets them)."""
        if not self._timed:
            return
        odom, base = self.frames
        stamp = self._latest_ns
        self.robot_channel.log(SceneUpdate(entities=[robot_entity(self.robot, base, stamp)]),
                               log_time=stamp)
        entities = [path_entity('driven', odom, list(self.driven), _color(0.1, 0.4, 0.9),
                                stamp)]
        if self.reference_path:
            entities.append(path_entity('reference', odom, self.reference_path,
                                        _color(0.2, 0.2, 0.2), stamp))
        self.paths_channel.log(SceneUpdate(entities=entities), log_time=stamp)
        self.messages_sent += 2

    def stop(self) -> None:
        """On shutdown: close the server (clients see it go)."""
        self.server.stop()


def _odometry_json(msg: Odometry) -> Dict:
    pose, twist = msg.pose.pose, msg.twist.twist
    return {'header': header_json(stamp_to_ns(msg.header.stamp), msg.header.frame_id),
            'child_frame_id': msg.child_frame_id,
            'pose': {'pose': {'position': {'x': pose.position.x, 'y': pose.position.y},
                              'orientation': {'z': pose.orientation.z,
                                              'w': pose.orientation.w}}},
            'twist': {'twist': {'linear': {'x': twist.linear.x},
                                'angular': {'z': twist.angular.z}}}}


def _level(level) -> int:
    """Give a DiagnosticStatus level as a number (rclpy gives the byte field as bytes)."""
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


def main(args=None) -> Optional[int]:
    """Run the viewer node."""
    return run_node(Viewer, args)


if __name__ == '__main__':
    sys.exit(main())
