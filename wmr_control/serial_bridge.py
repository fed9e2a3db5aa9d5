"""serial_bridge: the ROS side of the Arduino robot (firmware/, docs/PROTOCOL.md).

Subscribes to ``wheel_duty`` (std_msgs/Float64MultiArray, [left, right]) and sends it to the
firmware; publishes ``odom`` (nav_msgs/Odometry, from the encoder counts) and
``joint_states`` at the telemetry rate, and ``/diagnostics`` (link state, CRC/frame errors
on both ends, dropped telemetry, ping round-trip time).

All serial I/O runs on a thread of its own, so the executor never waits for the port. On a
dead link (unplugged, no telemetry for ``link_timeout``) it reports, keeps the node alive,
and reopens the port every ``reconnect_period`` until it answers. On shutdown it sends zero
duty. The firmware's own watchdog stops the motors if commands stop coming.
"""

import collections
import math
import threading
import time
from typing import Any, Dict, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from wmr_control import protocol, ros_params
from wmr_control.core.odometry import EncoderOdometry
from wmr_control.core.robot import RobotParams
from wmr_control.ros_convert import fill_odometry, ns_to_stamp, WHEEL_JOINTS
from wmr_control.ros_runtime import lean_publisher, lean_subscription, run_node

SPECS = [
    ros_params.Spec('port', '/dev/ttyACM0', 'serial port of the Arduino'),
    ros_params.Spec('baud', 115200, 'baud rate (the firmware uses 115200)', 1200, 2_000_000),
    ros_params.Spec('telemetry_rate', 100, 'telemetry frames per second asked of the firmware',
                    1, 500),
    ros_params.Spec('watchdog_ms', 200, 'firmware watchdog: motors off without commands [ms]',
                    10, 5000),
    ros_params.Spec('encoder.counts_per_rev', 1600, 'encoder counts per wheel turn (x2 '
                    'decoding of a 64 CPR motor encoder behind 50:1)', 1, 10_000_000),
    ros_params.Spec('start.x', 0.0, 'start position of P, x [m]', -1e6, 1e6),
    ros_params.Spec('start.y', 0.0, 'start position of P, y [m]', -1e6, 1e6),
    ros_params.Spec('start.theta', 0.0, 'start heading [rad]', -10.0, 10.0),
    ros_params.Spec('hello_timeout', 3.0, 'wait this long for the firmware after opening [s] '
                    '(an Uno resets when the port opens)', 0.1, 30.0),
    ros_params.Spec('link_timeout', 0.5, 'no telemetry for this long: the link is down [s]',
                    0.05, 30.0),
    ros_params.Spec('reconnect_period', 1.0, 'try to reopen the port this often [s]', 0.05,
                    60.0),
    ros_params.Spec('odom_frame', 'odom', 'frame of the odometry pose'),
    ros_params.Spec('base_frame', 'base_link', 'frame of the robot'),
]
SPECS += [spec for spec in ros_params.ROBOT_SPECS
          if spec.name in ('robot.wheel_radius', 'robot.half_track')]


class SerialLink:
    """The port and its thread: frames out from a queue, records in to a queue."""

    def __init__(self, port: str, baud: int, hello_timeout_s: float, link_timeout_s: float,
                 reconnect_period_s: float, on_connect, logger):
        self.port, self.baud = port, baud
        self.hello_timeout_s = hello_timeout_s
        self.link_timeout_s = link_timeout_s
        self.reconnect_period_s = reconnect_period_s
        self.on_connect = on_connect
        self.logger = logger
        self.inbox = collections.deque(maxlen=10000)
        self.outbox = collections.deque(maxlen=100)
        self.decoder = protocol.FrameDecoder()
        self.connected = False
        self.connections = 0
        self.last_error = ''
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='serial-link', daemon=True)

    def start(self) -> None:
        """Start the I/O thread."""
        self._thread.start()

    def send(self, record: protocol.Record) -> None:
        """Queue a record for the port (dropped while the link is down)."""
        if self.connected:
            self.outbox.append(protocol.encode(record))

    def _run(self) -> None:
        import serial  # only here: the node's I/O thread is the one place pyserial is used
        while not self._stop.is_set():
            try:
                with serial.Serial(self.port, self.baud, timeout=0.01, write_timeout=0.1) as port:
                    self._session(port)
            except (serial.SerialException, OSError) as error:
                if self.connected or self.last_error != str(error):
                    self.logger.warning(f'serial link {self.port}: {error}; retrying every '
                                        f'{self.reconnect_period_s:g} s')
                self.last_error = str(error)
            self.connected = False
            self._stop.wait(self.reconnect_period_s)

    def _session(self, port) -> None:
        port.reset_input_buffer()
        port.write(protocol.encode(protocol.HelloRequest(0)))
        deadline = time.monotonic() + self.hello_timeout_s
        hello = None
        while hello is None and time.monotonic() < deadline and not self._stop.is_set():
            for record in self.decoder.feed(port.read(256)):
                if isinstance(record, protocol.Hello):
                    hello = record
            if hello is None and time.monotonic() > deadline - self.hello_timeout_s / 2:
                port.write(protocol.encode(protocol.HelloRequest(0)))
        if hello is None:
            raise OSError(f'no HELLO from the firmware within {self.hello_timeout_s:g} s')
        if hello.protocol_version != protocol.PROTOCOL_VERSION:
            raise OSError(f'firmware speaks protocol {hello.protocol_version}, this bridge '
                          f'{protocol.PROTOCOL_VERSION}: flash the matching firmware')
        self.outbox.clear()
        for record in self.on_connect():
            port.write(protocol.encode(record))
        self.connected = True
        self.connections += 1
        self.last_error = ''
        self.logger.info(f'serial link {self.port} up (firmware driver {hello.driver})')
        last_heard = time.monotonic()
        while not self._stop.is_set():
            while self.outbox:
                port.write(self.outbox.popleft())
            data = port.read(512)
            if data:
                records = self.decoder.feed(data)
                if records:
                    last_heard = time.monotonic()
                    self.inbox.extend((time.monotonic_ns(), record) for record in records)
            elif time.monotonic() - last_heard > self.link_timeout_s:
                raise OSError(f'no telemetry for {self.link_timeout_s:g} s')

    def stop(self, last: Optional[protocol.Record] = None) -> None:
        """Send ``last`` if the link is up, then end the thread."""
        if last is not None:
            self.send(last)
            deadline = time.monotonic() + 0.5
            while self.outbox and self.connected and time.monotonic() < deadline:
                time.sleep(0.005)
        self._stop.set()
        self._thread.join(timeout=2.0)


class SerialBridge(Node):
    """wheel_duty -> firmware; firmware telemetry -> odom, joint_states, diagnostics."""

    def __init__(self, **kwargs):
        super().__init__('serial_bridge', **kwargs)
        ros_params.declare(self, SPECS)
        values = ros_params.values(self, SPECS)
        self.values = values
        self.robot = RobotParams(wheel_radius_m=float(values['robot.wheel_radius']),
                                 half_track_m=float(values['robot.half_track']))
        self.counts_per_rev = int(values['encoder.counts_per_rev'])
        self.odometry = EncoderOdometry(self.robot, self.counts_per_rev,
                                        ros_params.pose_param(values, 'start'))
        self._last_micros: Optional[int] = None
        self._last_seq: Optional[int] = None
        self._seq = 0
        self.stats: Dict[str, Any] = {'telemetry': 0, 'dropped_telemetry': 0, 'rtt_ms': None,
                                      'firmware_frame_errors': 0, 'flags': 0}
        self._ping_sent: Dict[int, int] = {}
        self.link = SerialLink(values['port'], int(values['baud']),
                               float(values['hello_timeout']), float(values['link_timeout']),
                               float(values['reconnect_period']), self._configuration,
                               self.get_logger())
        self.add_on_set_parameters_callback(ros_params.validating_callback(
            self, SPECS, self._refuse, lambda _: None))

        self.odom_publisher = lean_publisher(self, Odometry, 'odom', 10)
        self.joint_publisher = lean_publisher(self, JointState, 'joint_states', 10)
        self.diagnostics_publisher = lean_publisher(self, DiagnosticArray, '/diagnostics', 10)
        lean_subscription(self, Float64MultiArray, 'wheel_duty', self.wheel_duty_callback, 10)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.inbox_timer = self.create_timer(0.002, self.inbox_callback, clock=steady)
        self.diagnostics_timer = self.create_timer(1.0, self.diagnostics_callback, clock=steady)
        self.link.start()

    @staticmethod
    def _refuse(values):
        raise ValueError('serial_bridge parameters are read at start; restart the node')

    def _configuration(self):
        """Give what the firmware is told on every (re)connection."""
        self._last_micros = self._last_seq = None
        return [protocol.SetTelemetryRate(self._next_seq(), int(self.values['telemetry_rate'])),
                protocol.SetWatchdog(self._next_seq(), int(self.values['watchdog_ms']))]

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def wheel_duty_callback(self, msg: Float64MultiArray) -> None:
        """Send the duty [left, right] (clamped to [-1, 1]); non-finite ones are refused."""
        if len(msg.data) != 2 or not all(math.isfinite(value) for value in msg.data):
            self.get_logger().warning(f'ignoring wheel_duty {list(msg.data)!r}: expected two '
                                      'finite numbers [left, right]', throttle_duration_sec=5.0)
            return
        self.link.send(protocol.SetDuty.from_duty(self._next_seq(), msg.data[0], msg.data[1]))

    def inbox_callback(self) -> None:
        """Turn what the link thread received into messages."""
        while self.link.inbox:
            received_ns, record = self.link.inbox.popleft()
            if isinstance(record, protocol.Telemetry):
                self._telemetry(record)
            elif isinstance(record, protocol.Pong):
                sent = self._ping_sent.pop(record.token, None)
                if sent is not None:
                    self.stats['rtt_ms'] = (received_ns - sent) * 1e-6

    def _telemetry(self, record: protocol.Telemetry) -> None:
        stats = self.stats
        stats['telemetry'] += 1
        if self._last_seq is not None:
            stats['dropped_telemetry'] += (record.seq - self._last_seq - 1) & 0xFF
        self._last_seq = record.seq
        stats['firmware_frame_errors'] = record.frame_errors
        stats['flags'] = record.flags
        ticks = (record.right_count, record.left_count)
        if self._last_micros is None:
            self.odometry.reset(self.odometry.pose, ticks)
            dt = 0.0
        else:
            dt = ((record.micros - self._last_micros) & 0xFFFFFFFF) * 1e-6
        self._last_micros = record.micros
        if dt > 0.0:
            self.odometry.update(ticks, dt)
        stamp = self.get_clock().now().nanoseconds
        self.odom_publisher.publish(fill_odometry(
            Odometry(), stamp, self.values['odom_frame'], self.values['base_frame'],
            self.odometry.pose, self.odometry.v, self.odometry.w))
        joints = JointState()
        joints.header.stamp = ns_to_stamp(stamp)
        joints.name = list(WHEEL_JOINTS)
        scale = 2.0 * math.pi / self.counts_per_rev
        joints.position = [record.left_count * scale, record.right_count * scale]
        right_speed, left_speed = ((self.odometry.v + self.robot.half_track_m * self.odometry.w)
                                   / self.robot.wheel_radius_m,
                                   (self.odometry.v - self.robot.half_track_m * self.odometry.w)
                                   / self.robot.wheel_radius_m)
        joints.velocity = [left_speed, right_speed]
        self.joint_publisher.publish(joints)

    def diagnostics_callback(self) -> None:
        """Link state and counters once a second; a ping to measure the round trip."""
        token = self._next_seq()
        self._ping_sent = {token: time.monotonic_ns()}
        self.link.send(protocol.Ping(self._next_seq(), token))
        status = DiagnosticStatus(name='serial_bridge: link', hardware_id=self.values['port'])
        flags = self.stats['flags']
        if not self.link.connected:
            status.level, status.message = DiagnosticStatus.ERROR, 'link down: ' + \
                (self.link.last_error or 'connecting')
        elif flags & (protocol.FLAG_WATCHDOG | protocol.FLAG_ESTOP):
            status.level = DiagnosticStatus.WARN
            reason = 'e-stop' if flags & protocol.FLAG_ESTOP else 'firmware watchdog'
            status.message = f'motors off: {reason}'
        else:
            status.level, status.message = DiagnosticStatus.OK, 'link up'
        values = dict(self.stats, connected=self.link.connected,
                      connections=self.link.connections,
                      host_frame_errors=self.link.decoder.errors)
        status.values = [KeyValue(key=key, value=str(value)) for key, value in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_publisher.publish(array)

    def stop(self) -> None:
        """On shutdown: zero duty to the motors, then close the port."""
        self.link.stop(protocol.SetDuty(self._next_seq(), 0, 0))


def main(args=None) -> int:
    """Run the serial_bridge node."""
    return run_node(SerialBridge, args)


if __name__ == '__main__':
    main()
