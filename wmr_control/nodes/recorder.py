"""recorder: record topics of a running graph into a rosbag2-layout MCAP bag.

    recorder --ros-args -p bag:=out/run1                          # the pipeline's topics
    recorder --ros-args -p bag:=out/run1 -p "topics:=['/odom', '/cmd_vel']"

Messages are taken serialized (raw CDR, no decoding) and written with their receive time as
log time and their source timestamp as publish time; under ``use_sim_time`` on the graph's
time instead, as ``ros2 bag record --use-sim-time`` records (each message at its own stamp,
see ``Recorder._times``), so that a simulated run's log times and header stamps are one time
line (the layout's plots read either). Every
``flush_period`` seconds the current chunk is closed and written, so a recorder killed with
SIGKILL loses at most that much (``bag_recover`` makes a complete bag of the rest). SIGINT
or SIGTERM end the bag with its summary, indexes and metadata.yaml. A bag that cannot be
written is an error at start, or as soon as it happens; the recorder then stops (and the
tracker stops the robot).
"""

import importlib
import math
import struct
import sys
from typing import Callable, Dict, List, Optional, Tuple

from geometry_msgs.msg import Quaternion
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from wmr_control.errors import RecordingError, WmrError
from wmr_control.io.bag import (BagWriter, qos_dict, STRING_TYPE_HASH, tf_encoder, TF_TEXT,
                                TF_TYPE, TF_TYPE_HASH, TopicRecord, transform_message)
from wmr_control.ros import params as ros_params
from wmr_control.ros.convert import robot_urdf, stamp_to_ns, WHEEL_JOINTS
from wmr_control.ros.runtime import (BackgroundSpinner, init_context, lean_subscription,
                                     signals_stop, spin_nodes, start_error_message, StopRequest)

#: What the pipeline publishes: topic -> type. Transient-local ones are marked.
PIPELINE_TOPICS = {
    'reference': 'nav_msgs/msg/Odometry',
    'reference_accel': 'geometry_msgs/msg/AccelStamped',
    'reference_path': 'nav_msgs/msg/Path',
    'odom': 'nav_msgs/msg/Odometry',
    'ground_truth': 'nav_msgs/msg/Odometry',
    'joint_states': 'sensor_msgs/msg/JointState',
    'wheel_telemetry': 'sensor_msgs/msg/JointState',
    'firmware_time': 'sensor_msgs/msg/TimeReference',
    'cmd_vel': 'geometry_msgs/msg/TwistStamped',
    'cmd_accel': 'geometry_msgs/msg/AccelStamped',
    'tracking_error': 'geometry_msgs/msg/Vector3Stamped',
    'wheel_torque': 'sensor_msgs/msg/JointState',
    'wheel_duty': 'std_msgs/msg/Float64MultiArray',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    '/clock': 'rosgraph_msgs/msg/Clock',
}
TRANSIENT_LOCAL = {'reference', 'reference_accel', 'reference_path'}
UNSTAMPED_TYPES = {'std_msgs/msg/Float64MultiArray'}   # no header: wheel_duty

#: Written by the recorder itself: /tf from each odometry message (odom -> base_link), and
#: the robot's description once, so that a bag opened in a 3D viewer shows the robot moving.
DERIVED_TOPICS = {'/tf': TF_TYPE, '/robot_description': 'std_msgs/msg/String'}

SPECS = [
    ros_params.Spec('bag', '', 'bag folder to create (it must not exist)'),
    ros_params.Spec('topics', [''], 'topics to record; [] or [""]: all the pipeline publishes'),
    ros_params.Spec('flush_period', 0.5, 'close and write a chunk this often [s]: the most a '
                    'SIGKILL can lose', 0.01, 60.0),
    ros_params.Spec('tf', True, 'also write /tf (odom -> base_link, from odom) and '
                    '/robot_description (a URDF drawn to robot.*) when odom is recorded'),
] + ros_params.GEOMETRY_SPECS


def pipeline_type(topic: str) -> str:
    """Type of one of the pipeline's topics, named with or without the leading slash."""
    for candidate in (topic, topic.lstrip('/'), '/' + topic.lstrip('/')):
        if candidate in PIPELINE_TOPICS:
            return PIPELINE_TOPICS[candidate]
    raise RecordingError(f"recorder: {topic!r} is not one of the pipeline's topics "
                         f'({", ".join(PIPELINE_TOPICS)})')


def message_class(type_name: str):
    """Import the Python class of ``pkg/msg/Type``."""
    package, _, name = type_name.split('/')
    try:
        return getattr(importlib.import_module(f'{package}.msg'), name)
    except (ImportError, AttributeError):
        raise RecordingError(f'message type {type_name} is not installed') from None


def type_hash_text(type_hash) -> str:
    """RIHS01_<hex> as rclpy and rosbag2 print it."""
    return f'RIHS{type_hash.version:02d}_{bytes(type_hash.value).hex()}'


class Recorder(Node):
    """Subscribes to topics raw and writes them to a bag."""

    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        values = ros_params.declare_start_only(self, SPECS)
        if not values['bag']:
            raise RecordingError('recorder: set the bag folder, e.g. -p bag:=out/run1')
        self.on_failure: Callable[[str], None] = lambda reason: None
        self.failed: Optional[str] = None
        self.bag = BagWriter(values['bag'])
        wanted = [topic for topic in values['topics'] if topic]
        self._topics = {topic: pipeline_type(topic) for topic in wanted or PIPELINE_TOPICS}
        self._records: Dict[str, TopicRecord] = {}
        self.subscriptions_by_topic = {}
        for topic, type_name in self._topics.items():
            transient = topic.lstrip('/') in TRANSIENT_LOCAL
            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                             durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient
                                         else DurabilityPolicy.VOLATILE))
            self.subscriptions_by_topic[topic] = lean_subscription(
                self, message_class(type_name), topic, self._callback_for(topic), qos, raw=True)
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._latest_ns = 0    # under sim time: the newest wheel_torque stamp
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.flush_timer = self.create_timer(float(values['flush_period']),
                                             self.flush_callback, clock=self._steady)
        self._tf = None      # (record, encoder) once odometry comes, if asked for
        self._want_tf = bool(values['tf']) and any(
            topic.lstrip('/') == 'odom' for topic in self._topics)
        self._geometry = ros_params.geometry(values)
        self._base_frame = 'base_link'    # the odometry's child frame, once one came
        self.get_logger().info(f'recording {len(self._topics)} topics into {self.bag.path}')

    def _callback_for(self, topic: str):
        def callback(data, info):
            self.message_callback(topic, data, info)
            self._drain(topic)
        return callback

    def _drain(self, topic: str, most: int = 10000) -> None:
        # The middleware marks a subscription ready once per arrival, not per queued message,
        # so one message per wake would leave the rest queued behind it: take them all here,
        # the way rclpy's executor takes one (Subscription.handle.take_message).
        subscription = self.subscriptions_by_topic[topic]
        for _ in range(most):
            with subscription.handle:
                taken = subscription.handle.take_message(subscription.msg_type, True)
            if taken is None:
                return
            self.message_callback(topic, taken[0], taken[1])

    def ready(self, topics: List[str]) -> bool:
        """Tell whether each of ``topics`` has a publisher matched to our subscription."""
        return all(self.subscriptions_by_topic[topic].get_publisher_count() > 0
                   for topic in topics if topic in self.subscriptions_by_topic)

    def _register(self, topic: str) -> TopicRecord:
        name = self.resolve_topic_name(topic)
        publishers = self.get_publishers_info_by_topic(name)
        type_hash = type_hash_text(publishers[0].topic_type_hash) if publishers else ''
        offered = [qos_dict(info.qos_profile.reliability.name.lower(),
                            info.qos_profile.durability.name.lower(), info.qos_profile.depth)
                   for info in publishers]
        record = self.bag.add_topic(name, self._topics[topic], type_hash, offered)
        self._records[topic] = record
        return record

    def message_callback(self, topic: str, data: bytes, info) -> None:
        """Store one serialized message."""
        if self.failed or self.bag.closed:
            return
        try:
            record = self._records.get(topic) or self._register(topic)
            self.bag.write(record, data, *self._times(topic, data, info))
            if self._want_tf and topic.lstrip('/') == 'odom':
                self._write_tf(data, info)
            elif self._want_tf and topic.lstrip('/') == 'joint_states' and self._tf:
                self._write_wheels(data, info)
        except RecordingError as error:
            self._fail(str(error))

    def _times(self, topic: str, data: bytes, info) -> Tuple[int, int]:
        """Give a message's (log, publish) times [ns].

        Under simulated time, the message's own stamp (every pipeline type but wheel_duty
        begins with a header or a time): the recorder's clock, or the newest /clock it took,
        lags by up to 0.2 s when a run goes as fast as the CPU (each subscription keeps its
        own queue), while a stamp is the graph's time of the message exactly. wheel_duty has
        no header: it takes the newest wheel_torque stamp recorded (its own step's, or at
        most a step earlier). The publisher's
        clock is not known there: the publish time is the log time, as rosbag2's MCAP
        storage writes it.
        """
        if not self._sim_time:
            return info['received_timestamp'], info['source_timestamp']
        if self._topics.get(topic) in UNSTAMPED_TYPES:
            return self._latest_ns, self._latest_ns
        # CDR: a 4-byte encapsulation (its second byte 1: little endian), then int32 sec,
        # uint32 nanosec of the first field's time.
        sec, nanosec = struct.unpack_from('<iI' if data[1] == 1 else '>iI', data, 4)
        stamp = sec * 1_000_000_000 + nanosec
        if topic.lstrip('/') == 'wheel_torque':
            self._latest_ns = max(self._latest_ns, stamp)
        return stamp, stamp

    def _write_tf(self, data: bytes, info) -> None:
        """Write the odometry's pose as /tf (and, the first time, /robot_description)."""
        odometry = deserialize_message(data, Odometry)
        if self._tf is None:
            volatile = [qos_dict('reliable', 'volatile', 100)]
            self._tf = (self.bag.add_topic('/tf', TF_TYPE, TF_TYPE_HASH, volatile, TF_TEXT),
                        tf_encoder())
            description = self.bag.add_topic('/robot_description', 'std_msgs/msg/String',
                                             STRING_TYPE_HASH,
                                             [qos_dict('reliable', 'transient_local', 1)])
            urdf = robot_urdf(self._geometry, odometry.child_frame_id or 'base_link')
            self.bag.write(description, serialize_message(String(data=urdf)),
                           *self._times('odom', data, info))
        record, encode = self._tf
        pose = odometry.pose.pose
        self._base_frame = odometry.child_frame_id or 'base_link'
        message = transform_message(stamp_to_ns(odometry.header.stamp),
                                    odometry.header.frame_id, odometry.child_frame_id,
                                    pose.position.x, pose.position.y, pose.orientation)
        self.bag.write(record, encode(message), *self._times('odom', data, info))

    def _write_wheels(self, data: bytes, info) -> None:
        """Write each wheel's turn (joint_states' angle) as /tf: what robot_state_publisher would.

        The URDF's wheel joints are continuous; without their transforms a viewer of the
        bag (Foxglove) has no frame for the wheels.
        """
        joints = deserialize_message(data, JointState)
        record, encode = self._tf
        geometry, base = self._geometry, self._base_frame
        for name, angle in zip(joints.name, joints.position):
            side = {WHEEL_JOINTS[0]: 1.0, WHEEL_JOINTS[1]: -1.0}.get(name)
            if side is None or not math.isfinite(angle):
                continue
            turn = Quaternion(y=math.sin(0.5 * angle), w=math.cos(0.5 * angle))
            message = transform_message(
                stamp_to_ns(joints.header.stamp), base,
                f'{base}_{name.replace("_joint", "")}', 0.0, side * geometry.half_track_m,
                turn, z=geometry.wheel_radius_m)
            self.bag.write(record, encode(message), *self._times('joint_states', data, info))

    def flush_callback(self) -> None:
        """Close and write the current chunk."""
        if self.failed or self.bag.closed:
            return
        try:
            self.bag.flush()
        except RecordingError as error:
            self._fail(str(error))

    def _fail(self, reason: str) -> None:
        self.failed = reason
        self.get_logger().error(reason)
        self.on_failure(reason)

    def add_run_metadata(self, data: Dict[str, str]) -> None:
        """Store facts about the run (the tracker's configuration) in the bag."""
        if not self.failed and not self.bag.closed:
            try:
                self.bag.add_run_metadata(data)
            except RecordingError as error:
                self._fail(str(error))

    def finalize(self) -> None:
        """After everyone's last messages: summary, indexes, metadata.yaml."""
        try:
            self.bag.close()
        except RecordingError as error:
            self._fail(str(error))
        counts = {record.name: record.count for record in self._records.values()}
        self.get_logger().info(f'bag {self.bag.path} closed: {sum(counts.values())} messages')


#: Seconds between the recorder's rounds of taking messages (see BackgroundSpinner).
BATCH_S = 0.02


def recording_spinner(context, recorder: Recorder) -> BackgroundSpinner:
    """Start the recorder on its own thread and executor, taking messages in batches."""
    return BackgroundSpinner(context, recorder, batch_s=BATCH_S).start()


def main(args=None) -> int:
    """Entry point of `recorder`."""
    try:
        context = init_context(args)
    except WmrError as error:
        sys.stderr.write(f'recorder: error: {error}\n')
        return 2
    with signals_stop(StopRequest()) as stop:    # a signal while it starts stops it
        try:
            recorder = Recorder(context=context)
        except (WmrError, ParameterException) as error:
            sys.stderr.write(f'recorder: error: {start_error_message(error)}\n')
            context.try_shutdown()
            return 2
        recorder.on_failure = lambda reason: stop.set('recording failed')
        # Its own SingleThreadedExecutor (MessageInfo callbacks need it), in batches.
        spin_nodes(context, [], stop=stop, background=[recording_spinner(context, recorder)])
    if recorder.failed:
        sys.stderr.write(f'recorder: error: {recorder.failed}\n')
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
