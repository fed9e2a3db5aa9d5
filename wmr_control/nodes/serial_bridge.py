"""serial_bridge: the ROS side of the Arduino robot (firmware/, docs/PROTOCOL.md).

Subscribes to ``wheel_duty`` (std_msgs/Float64MultiArray, [left, right]) and sends it to the
firmware; publishes, at the telemetry rate, ``odom`` (nav_msgs/Odometry, from the encoder
counts; its pose also on ``/tf`` with ``enable_odom_tf``), ``robot_description`` (latched
URDF), ``joint_states`` and ``wheel_telemetry`` (sensor_msgs/JointState: position = each wheel's
encoder counts, effort = the mean duty applied over the interval, in [-1, 1]), stamped
with the time the firmware read its counts (its clock mapped onto the host's),
``firmware_time`` (sensor_msgs/TimeReference: the same stamp, and time_ref = the firmware's
own clock since its boot), ``battery`` (sensor_msgs/BatteryState: voltage, when the firmware
measures it), and ``/diagnostics`` (link state, firmware resets, refused
commands, frame errors on both ends, lost telemetry, ping round-trip time, clock mapping).

A wheel_duty that is not two finite numbers in [-1, 1] is refused, counted and never sent.
The ``wiring.*`` parameters (what `bringup` finds) undo a robot's wiring: a reversed motor or
encoder, swapped motors or encoders; everything above is by wheel, never by channel.
A good one is written to the port at once, on the thread that received it (the port has a
lock), so it reaches the UART within a couple of milliseconds. Reading runs on a thread of
its own, so the executor never waits for the port. On a dead link (unplugged, no telemetry
for ``link_timeout``) it reports, keeps the node alive, and reopens the port every
``reconnect_period`` until it answers. A firmware reset (a new boot count in HELLO, or
telemetry that says UNCONFIGURED) is logged, counted at WARN and answered by sending the
settings again; the odometry re-baselines on the new counts, so the pose does not jump. On
shutdown it sends zero duty until the firmware says it acted on it (0.5 s at most), and only
then closes the port. The firmware's own watchdog stops the motors no later than
``watchdog_ms`` after the last wheel_duty, whatever else the bridge keeps sending.
"""

import collections
import dataclasses
from dataclasses import dataclass
import math
import sys
import threading
import time
from typing import Any, Dict, List, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import BatteryState, JointState, TimeReference
from std_msgs.msg import Float64MultiArray

from wmr_control.core.odometry import encoder_covariances, EncoderOdometry
from wmr_control.core.robot import body_to_wheels
from wmr_control.core.supervisor import FeedbackSupervisor, WheelFault
from wmr_control.core.wiring import Wiring
from wmr_control.errors import InvalidCommandError
from wmr_control.io import protocol
from wmr_control.ros import params as ros_params
from wmr_control.ros.convert import fill_odometry, ns_to_stamp, robot_urdf, WHEEL_JOINTS
from wmr_control.ros.runtime import lean_publisher, lean_subscription, OdometryOutputs, run_node
from wmr_control.ros.scheduling import REALTIME_PRIORITY
from wmr_control.ros.supervision import FaultLatch

SPECS = [
    ros_params.Spec('port', '/dev/ttyACM0', 'serial port of the Arduino'),
    ros_params.Spec('baud', 115200, 'baud rate (the firmware uses 115200)', 1200, 2_000_000),
    ros_params.Spec('telemetry_rate', 100, 'telemetry frames per second asked of the firmware',
                    1, 250),
    ros_params.Spec('watchdog_ms', 200, 'firmware watchdog: motors at zero no later than this '
                    'long after the last wheel_duty [ms]', 20, 1000),
    ros_params.Spec('stop_mode', 'brake', 'what zero duty does at the driver (PWM+DIR boards '
                    'can only brake)', choices=protocol.STOP_MODES),
    ros_params.Spec('encoder.counts_per_rev', 1600, 'encoder counts per wheel turn at the '
                    "firmware's decoding (x2: 1600, x4: 3200 for a 64 CPR motor encoder behind "
                    '50:1)', 1, 10_000_000),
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
    ros_params.FRAME_PREFIX,
    REALTIME_PRIORITY,
    ros_params.ENABLE_ODOM_TF,
    ros_params.Spec('warn_hold', 10.0, '/diagnostics stays at WARN this long after a reset, a '
                    'refused command, a NACK or lost telemetry [s]', 0.0, 3600.0),
    ros_params.Spec('supervisor', True, 'the model watches each wheel: feedback that cannot be '
                    'true (reversed, no counts, too fast) stops the motors until ~/clear_fault'),
]
#: How the wheels are wired to the firmware's channels (`bringup` finds it and writes these):
#: undone here, so the controllers, the odometry and the supervisor see the wheels.
WIRING_SPECS = [
    ros_params.Spec('wiring.motors_swapped', False, 'the left motor channel drives the right '
                    'wheel and the right channel the left'),
    ros_params.Spec('wiring.encoders_swapped', False, 'the left encoder channel counts the '
                    'right wheel and the right channel the left'),
] + [spec for wheel in ('left', 'right') for spec in (
    ros_params.Spec(f'wiring.{wheel}_motor_reversed', False, f'a positive duty turns the {wheel} '
                    'wheel backwards (its motor leads reversed)'),
    ros_params.Spec(f'wiring.{wheel}_encoder_reversed', False, f'the {wheel} wheel turning '
                    'forwards counts down (its encoder A and B reversed)'))]
#: A link that came up more than FLAPPING_UPS times in FLAPPING_WINDOW_S [s] is an ERROR.
FLAPPING_UPS = 5
FLAPPING_WINDOW_S = 60.0
# The whole model: the odometry counts with the geometry, the supervisor predicts with all.
SPECS += WIRING_SPECS + ros_params.ROBOT_SPECS + ros_params.MOTOR_SPECS


@dataclass(frozen=True)
class Connected:
    """In the link's inbox: the link came up, the firmware said this HELLO."""

    hello: protocol.Hello


class SerialLink:
    """The port, its reading thread, and writes from any thread under one lock.

    No stale command can queue on the way to the motors. At most one duty is on its way: the
    next goes once the firmware's telemetry has echoed the last one's seq (what the OS
    reports is not enough: a pty's out_waiting is always 0), or once ``LOST_AFTER``
    telemetry frames came without it (it did not arrive whole: counted in ``lost_duties``).
    Duties also go out at most every ``DUTY_SPACING`` frame times of the wire (at ``baud``:
    half its capacity at most), and only while the port's output buffer is empty where the
    driver can tell. A newer duty that comes meanwhile takes the place of the one waiting
    (newest wins, the older counted in ``dropped_duties``) and a writer thread sends it when
    its time comes. A write can then not block. Other records (pings, settings) are skipped,
    and counted in ``skipped_writes``, when the buffer holds more than ``OUTPUT_BACKLOG``
    bytes. The output is discarded on every (re)connection and before the last zero duty at
    stop, which goes out until the firmware's telemetry says it acted on it (bounded) before
    the port closes.
    """

    OUTPUT_BACKLOG = 64
    DUTY_SPACING = 2.0
    LOST_AFTER = 3

    def __init__(self, port: str, baud: int, hello_timeout_s: float, link_timeout_s: float,
                 reconnect_period_s: float, on_connect, logger):
        self.port, self.baud = port, baud
        self.hello_timeout_s = hello_timeout_s
        self.link_timeout_s = link_timeout_s
        self.reconnect_period_s = reconnect_period_s
        self.on_connect = on_connect
        self.logger = logger
        self.inbox = collections.deque(maxlen=10000)
        self.decoder = protocol.FrameDecoder()
        self.connected = False
        self.connections = 0
        self.last_error = ''
        self._port = None
        self._pending_duty: Optional[protocol.Record] = None
        self._next_duty_ns = 0
        self._duty_interval_ns = int(self.DUTY_SPACING * len(protocol.encode(
            protocol.SetDuty(0, 0, 0))) * 10 * 1e9 / baud)   # 10 bits a byte on the wire
        self.dropped_duties = 0
        self.lost_duties = 0
        self.skipped_writes = 0
        # The seq of the duty written and not yet echoed, and the telemetry frames since.
        self._in_flight: Optional[int] = None
        self._telemetry_since_write = 0
        self._write_lock = threading.Lock()
        self._duty_waiting = threading.Condition(self._write_lock)
        # The seq of the last SET_DUTY the firmware says it acted on (its telemetry's).
        self._acted = threading.Condition()
        self.acted_duty_seq: Optional[int] = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='serial-link', daemon=True)
        self._writer = threading.Thread(target=self._write_pending, name='serial-duty',
                                        daemon=True)

    def start(self) -> None:
        """Start the reading and the duty-writing threads."""
        self._thread.start()
        self._writer.start()

    def send(self, record: protocol.Record) -> bool:
        """Write a record to the port now; False (not sent) while the link is down or busy."""
        with self._write_lock:
            port = self._port if self.connected else None
            if port is None:
                return False
            if self._backlog(port) > self.OUTPUT_BACKLOG:
                self.skipped_writes += 1
                return False
            return self._write(port, record)

    def send_duty(self, record: protocol.Record) -> None:
        """Send a duty now if the wire is free, else keep it (newest wins) until it is."""
        with self._write_lock:
            if self._pending_duty is not None:
                self.dropped_duties += 1
            self._pending_duty = record
            if not self._send_pending_duty():
                self._duty_waiting.notify()

    def _send_pending_duty(self) -> bool:
        """Under the lock: write the waiting duty if its time has come; True if none waits."""
        port = self._port if self.connected else None
        if self._pending_duty is None:
            return True
        now = time.monotonic_ns()
        if port is None or now < self._next_duty_ns or self._in_flight is not None or \
                self._backlog(port) > 0:
            return False
        record, self._pending_duty = self._pending_duty, None
        self._next_duty_ns = now + self._duty_interval_ns
        if self._write(port, record):
            self._in_flight, self._telemetry_since_write = record.seq, 0
        return True

    def _write_pending(self) -> None:
        """Run the duty-writing thread: send a waiting duty when the wire is free for it."""
        with self._write_lock:
            while not self._stop.is_set():
                if self._send_pending_duty() or self._in_flight is not None:
                    self._duty_waiting.wait(0.1)     # until the next waits, or the echo came
                else:
                    delay = (self._next_duty_ns - time.monotonic_ns()) * 1e-9
                    self._duty_waiting.wait(min(max(delay, 0.0005), 0.01))

    @staticmethod
    def _backlog(port) -> int:
        try:
            return port.out_waiting
        except (OSError, AttributeError):
            return 0

    def _write(self, port, record: protocol.Record) -> bool:
        """Under the lock: write one frame; a failure drops the link, and says why once."""
        try:
            port.write(protocol.encode(record))
        except Exception as error:  # noqa: B902 - any other port error: the link is down
            if type(error).__name__ == 'SerialTimeoutException':
                # pyserial's write timeout: a stalled thread, not a lost link (the frame may
                # even be out). Counted; the link stays up while telemetry comes.
                self.skipped_writes += 1
                return False
            self.last_error = f'write failed: {error}'
            self.connected = False
            self.logger.warning(f'serial link {self.port}: {self.last_error}; reconnecting')
            return False
        return True

    def _run(self) -> None:
        import serial  # only here: the node's I/O thread is the one place pyserial is used
        while not self._stop.is_set():
            try:
                with serial.Serial(self.port, self.baud, timeout=0.01, write_timeout=0.1) as port:
                    try:
                        self._session(port)
                    except (serial.SerialException, OSError) as error:
                        self._say(error)      # its cause, before the link reads down
                    finally:
                        # Down before the port closes: no write may reach a closed port (it
                        # would say the drop a second time, with a false cause).
                        with self._write_lock:
                            self.connected = False
                            self._port = None
            except (serial.SerialException, OSError) as error:
                self._say(error)              # the port would not open, or not close
            with self._write_lock:
                self.connected = False
                self._port = None
            self._stop.wait(self.reconnect_period_s)

    def _say(self, error: Exception) -> None:
        """Keep why the link is not up; log it when it was up or the reason is new."""
        if self.connected or self.last_error != str(error):
            self.logger.warning(f'serial link {self.port}: {error}; retrying every '
                                f'{self.reconnect_period_s:g} s')
        self.last_error = str(error)

    def _handshake(self, port) -> protocol.Hello:
        port.reset_input_buffer()
        port.reset_output_buffer()        # nothing from an earlier connection goes out
        port.write(protocol.encode(protocol.HelloRequest(0)))
        deadline = time.monotonic() + self.hello_timeout_s
        asked_again = False
        while time.monotonic() < deadline and not self._stop.is_set():
            for record in self.decoder.feed(port.read(256)):
                if isinstance(record, protocol.Hello):
                    return record
            if not asked_again and time.monotonic() > deadline - self.hello_timeout_s / 2:
                port.write(protocol.encode(protocol.HelloRequest(0)))  # an Uno was booting
                asked_again = True
        raise OSError(f'no HELLO from the firmware within {self.hello_timeout_s:g} s')

    def _session(self, port) -> None:
        hello = self._handshake(port)
        if hello.protocol_version != protocol.PROTOCOL_VERSION:
            raise OSError(f'firmware speaks protocol {hello.protocol_version}, this bridge '
                          f'{protocol.PROTOCOL_VERSION}: flash the matching firmware')
        with self._write_lock:
            self._pending_duty = None         # a duty from before the link was up is stale
            self._in_flight = None
            for record in self.on_connect(hello):
                port.write(protocol.encode(record))
            self._port = port
            self.connected = True
        self.connections += 1
        self.last_error = ''
        self.logger.info(
            f'serial link {self.port} up: driver {protocol.DRIVERS.get(hello.driver, "?")}, '
            f'x{hello.encoder_decoding} encoders, boot {hello.boot_count} '
            f'({", ".join(protocol.reset_causes(hello.reset_cause))} reset)')
        last_heard = time.monotonic()
        while not self._stop.is_set() and self.connected:
            # Block for the first byte only, then take what is waiting: a read of a fixed
            # size would wait out its timeout and stamp every arrival up to 10 ms late.
            data = port.read(1)
            if data and port.in_waiting:
                data += port.read(port.in_waiting)
            if data:
                records = self.decoder.feed(data)
                if records:
                    now = time.monotonic_ns()
                    self.inbox.extend((now, record) for record in records)
                    telemetry = [record for record in records
                                 if isinstance(record, protocol.Telemetry)]
                    if telemetry:
                        last_heard = time.monotonic()
                    for frame in telemetry:
                        self.heard_acted(frame.last_duty_seq)
            # Whatever else comes (pongs, garbage), only telemetry keeps the link up.
            if time.monotonic() - last_heard > self.link_timeout_s:
                raise OSError(f'no telemetry for {self.link_timeout_s:g} s')
        if not self._stop.is_set():
            raise OSError(self.last_error or 'link lost')

    def heard_acted(self, duty_seq: int) -> None:
        """Take the seq of the last SET_DUTY the firmware acted on, from a telemetry frame."""
        with self._write_lock:
            if self._in_flight is not None:
                if duty_seq == self._in_flight:
                    self._in_flight = None
                else:
                    self._telemetry_since_write += 1
                    if self._telemetry_since_write >= self.LOST_AFTER:
                        self._in_flight = None
                        self.lost_duties += 1
                if self._in_flight is None:
                    self._duty_waiting.notify()
        with self._acted:
            self.acted_duty_seq = duty_seq
            self._acted.notify_all()

    def stop(self, last: Optional[protocol.Record] = None, confirm_s: float = 0.5) -> bool:
        """Discard what is still to go out, send ``last`` if the link is up, end the threads.

        A SET_DUTY ``last`` (the stop's zero) is sent again every 50 ms until the firmware's
        telemetry says it acted on it, for ``confirm_s`` at most, and only then is the port
        closed: a write the OS took is not one the firmware read (a busy host, a pty).
        Give whether the firmware confirmed it.
        """
        with self._write_lock:
            self._pending_duty = None
            port = self._port if self.connected else None
            if port is not None:
                try:
                    port.reset_output_buffer()
                except (OSError, AttributeError):
                    pass                       # closed under us: nothing is queued then
                if last is not None:
                    self._write(port, last)
        confirmed = port is not None and isinstance(last, protocol.SetDuty) and \
            self._confirm(last, confirm_s)
        with self._write_lock:
            self._stop.set()
            self._duty_waiting.notify()
        for thread in (self._thread, self._writer):
            if thread.is_alive():
                thread.join(timeout=2.0)
        return confirmed

    def _confirm(self, duty: protocol.SetDuty, timeout_s: float) -> bool:
        """Wait for the firmware to act on ``duty``, sending it again every 50 ms; bounded."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._acted:
                if self._acted.wait_for(lambda: self.acted_duty_seq == duty.seq,
                                        min(0.05, max(deadline - time.monotonic(), 0.0))):
                    return True
            if time.monotonic() >= deadline:
                return False
            with self._write_lock:
                if not self.connected or self._port is None:
                    return False
                self._write(self._port, duty)


class SerialBridge(Node):
    """wheel_duty -> firmware; firmware telemetry -> odom, joint_states, diagnostics."""

    def __init__(self, **kwargs):
        super().__init__('serial_bridge', **kwargs)
        ros_params.declare(self, SPECS)
        values = ros_params.values(self, SPECS)
        ros_params.check_choices(SPECS, values)
        self.values = values
        self.robot = ros_params.geometry(values)
        self.counts_per_rev = int(values['encoder.counts_per_rev'])
        self.wiring = Wiring(**{spec.name.split('.', 1)[1]: bool(values[spec.name])
                                for spec in WIRING_SPECS})
        self.odometry = EncoderOdometry(self.robot, self.counts_per_rev,
                                        ros_params.pose_param(values, 'start'))
        self.monitor: Optional[protocol.LinkMonitor] = None
        self._counted = {'resets': 0, 'lost_telemetry': 0}
        self.clock = protocol.FirmwareClock()
        self._clock_counted = (0, 0)    # reanchors and clamps of the boots before this one
        self.stamps = protocol.MonotonicStamps()    # one for the node's life: across reconnects
        self._seq = 0
        self.stats: Dict[str, Any] = {'telemetry': 0, 'lost_telemetry': 0, 'firmware_resets': 0,
                                      'reset_seen_after_frames': None,
                                      'rejected_commands': 0, 'nacks': 0, 'rtt_ms': None,
                                      'clock_reanchors': 0, 'clock_clamped': 0,
                                      'stamps_corrected': 0,
                                      'firmware_frame_errors': 0, 'flags': 0,
                                      'reconnections': 0}
        self._last_trouble: Dict[str, float] = {}
        self._ups: List[float] = []      # when the link came up, over the last minute
        self._ping_sent: Dict[int, int] = {}
        self.link = SerialLink(values['port'], int(values['baud']),
                               float(values['hello_timeout']), float(values['link_timeout']),
                               float(values['reconnect_period']), self._connected,
                               self.get_logger())
        self.add_on_set_parameters_callback(ros_params.validating_callback(
            self, SPECS, self._refuse, lambda _: None))

        self.odom_publisher = lean_publisher(self, Odometry, 'odom', 10)
        self.outputs = OdometryOutputs(self, bool(values['enable_odom_tf']), robot_urdf(
            self.robot, values['frame_prefix'] + values['base_frame']))
        self.joint_publisher = lean_publisher(self, JointState, 'joint_states', 10)
        self.telemetry_publisher = lean_publisher(self, JointState, 'wheel_telemetry', 10)
        self.firmware_time_publisher = lean_publisher(self, TimeReference, 'firmware_time', 10)
        self.battery_publisher = lean_publisher(self, BatteryState, 'battery', 10)
        self.diagnostics_publisher = lean_publisher(self, DiagnosticArray, '/diagnostics', 10)
        # Each one is checked (a refused one counted); the link keeps only the newest to send.
        lean_subscription(self, Float64MultiArray, 'wheel_duty', self.wheel_duty_callback, 10)
        self.latch = FaultLatch(self, FeedbackSupervisor(
            ros_params.robot_params(values), ros_params.motor_params(values),
            self.counts_per_rev) if values['supervisor'] else None, self._fault_changed)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.inbox_timer = self.create_timer(0.002, self.inbox_callback, clock=steady)
        self.diagnostics_timer = self.create_timer(1.0, self.diagnostics_callback, clock=steady)
        self.ping_timer = self.create_timer(0.25, self.ping_callback, clock=steady)
        self.link.start()

    @staticmethod
    def _refuse(values):
        raise ValueError('serial_bridge parameters are read at start; restart the node')

    def _configuration(self):
        """Give what the firmware is told on every (re)connection and after every reset.

        SET_WATCHDOG comes last: it is the one that clears the firmware's UNCONFIGURED flag.
        """
        return [protocol.SetTelemetryRate(self._next_seq(), int(self.values['telemetry_rate'])),
                protocol.SetStopMode(self._next_seq(),
                                     protocol.STOP_MODES.index(self.values['stop_mode'])),
                protocol.SetWatchdog(self._next_seq(), int(self.values['watchdog_ms']))]

    def _connected(self, hello: protocol.Hello):
        """On the link thread, at each connection: the settings to send, and word of it.

        The connection itself is taken in order with what was received (``_take_connection``
        on the executor's thread), so no counter is touched from two threads.
        """
        self.link.inbox.append((time.monotonic_ns(), Connected(hello)))
        return self._configuration()

    def _take_connection(self, hello: protocol.Hello) -> None:
        """Take a new connection: a monitor of its own; counters and the clock carry on."""
        previous, self.monitor = self.monitor, protocol.LinkMonitor(hello)
        self.monitor.configuration_sent()
        self._counted = {'resets': 0, 'lost_telemetry': 0}   # of this monitor, in stats
        self._ping_sent.clear()
        now = time.monotonic()
        if previous is not None:
            self._trouble('reconnections')      # WARN for warn_hold, as a reset is
        self._ups = [up for up in self._ups if now - up <= FLAPPING_WINDOW_S] + [now]
        if previous is not None and hello.boot_count == previous.boot_count:
            return     # the same boot: its clock ran on, and time_ref with it
        self._reset_clock()
        if previous is not None:
            # Every reset while the link was down: the boot count says how many.
            self._trouble('firmware_resets', protocol.boots_between(previous.boot_count,
                                                                    hello.boot_count))
            self.get_logger().warning(
                f'the firmware has reset while the link was down (boot {previous.boot_count} '
                f'-> {hello.boot_count}, {", ".join(protocol.reset_causes(hello.reset_cause))} '
                'reset): the settings were sent again; the odometry continues from its last '
                'pose')

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _reset_clock(self) -> None:
        """Start the clock mapping again (a new boot), its counters carried on in stats."""
        self._clock_counted = (self._clock_counted[0] + self.clock.reanchors,
                               self._clock_counted[1] + self.clock.clamped)
        self.clock.reset()

    def _trouble(self, counter: str, amount: int = 1) -> None:
        self.stats[counter] += amount
        self._last_trouble[counter] = time.monotonic()

    def wheel_duty_callback(self, msg: Float64MultiArray) -> None:
        """Send the duty [left, right]; anything but two finite numbers in [-1, 1] is refused."""
        try:
            if len(msg.data) != 2:
                raise InvalidCommandError(f'expected two duties [left, right], got '
                                          f'{len(msg.data)}')
            record = protocol.SetDuty.from_duty(self._next_seq(), msg.data[0], msg.data[1])
        except InvalidCommandError as error:
            self._trouble('rejected_commands')
            self.get_logger().warning(f'wheel_duty {list(msg.data)!r} refused, not sent: '
                                      f'{error}', throttle_duration_sec=5.0)
            return
        if self.latch.hold():
            return                               # latched: the motors stay at zero
        if not self.wiring.identity:
            record = protocol.SetDuty.from_duty(record.seq, *self.wiring.channel_duties(
                msg.data[0], msg.data[1]))
        self.link.send_duty(record)

    @property
    def fault(self) -> Optional[WheelFault]:
        """The wheel fault that holds the motors at zero, if any."""
        return self.latch.fault

    def _fault_changed(self) -> None:
        """At a fault: zero duty at once. At a fault and a clear: /diagnostics at once."""
        if self.fault is not None:
            self.link.send_duty(protocol.SetDuty(self._next_seq(), 0, 0))
        self.diagnostics_callback()

    def inbox_callback(self) -> None:
        """Turn what the link thread received into messages."""
        while self.link.inbox:
            received_ns, record = self.link.inbox.popleft()
            if isinstance(record, Connected):
                self._take_connection(record.hello)
            elif self.monitor is None:
                continue                     # nothing is known of the firmware yet
            elif isinstance(record, protocol.Telemetry):
                self._telemetry(wheel_telemetry(self.wiring, record), received_ns)
            elif isinstance(record, protocol.Hello):
                if self.monitor.on_hello(record):
                    self._firmware_reset(record)
            elif isinstance(record, protocol.Pong):
                sent = self._ping_sent.pop(record.token, None)
                if sent is not None:
                    self.stats['rtt_ms'] = (received_ns - sent) * 1e-6
                    self.clock.on_pong(sent, received_ns, record.micros)
            elif isinstance(record, protocol.Nack):
                self._trouble('nacks')
                self.get_logger().error(
                    f'the firmware refused message type 0x{record.refused_type:02x} (seq '
                    f'{record.refused_seq}): '
                    f'{protocol.NACK_REASONS.get(record.reason, record.reason)}')

    def _firmware_reset(self, hello: Optional[protocol.Hello]) -> None:
        """Handle a reset mid-session: say so, count it, send the settings again."""
        # Counted over every connection: this monitor's resets that stats does not have yet.
        self._trouble('firmware_resets', self.monitor.resets - self._counted['resets'])
        self._counted['resets'] = self.monitor.resets
        # 0: seen in its HELLO, 1: in the first telemetry frame of the new boot.
        self.stats['reset_seen_after_frames'] = self.monitor.telemetry_this_boot
        cause = ('unknown cause (asking for its HELLO)' if hello is None else
                 ', '.join(protocol.reset_causes(hello.reset_cause)) + ' reset, boot '
                 f'{hello.boot_count}')
        self.get_logger().warning(f'the firmware has reset ({cause}): sending the settings '
                                  'again; the odometry continues from its last pose')
        self._reset_clock()   # its micros() started again
        self._ping_sent.clear()
        for record in self._configuration():
            self.link.send(record)
        if hello is None:
            self.link.send(protocol.HelloRequest(self._next_seq()))
        self.monitor.configuration_sent()

    def _on_node_clock(self, monotonic_ns: int) -> int:
        """Move a time of the host's monotonic clock [ns] onto the node's clock [ns].

        The node's clock is read between two monotonic reads, the tightest pair of three: a
        thread switch between two bare reads would shift the stamp by its length (ms).
        """
        pairs = []
        for _ in range(3):
            before = time.monotonic_ns()
            now_ns = self.get_clock().now().nanoseconds
            pairs.append((time.monotonic_ns() - before, now_ns - before))
        spread_ns, since_ns = min(pairs)
        return monotonic_ns + since_ns - spread_ns // 2

    def _telemetry(self, record: protocol.Telemetry, received_ns: int) -> None:
        monitor = self.monitor
        step = monitor.on_telemetry(record)
        if step.reset:
            self._firmware_reset(None)
        # When the firmware read the counts, on the host's monotonic clock, then on the
        # node's clock (system or simulated time).
        read_ns = self.clock.stamp_ns(record.micros, received_ns)
        self.stats['clock_reanchors'] = self._clock_counted[0] + self.clock.reanchors
        self.stats['clock_clamped'] = self._clock_counted[1] + self.clock.clamped
        # Never back, whatever the mapping or the host clock did: a correction is slewed in.
        stamp = self.stamps(self._on_node_clock(read_ns))
        self.stats['stamps_corrected'] = self.stamps.corrected
        stats = self.stats
        stats['telemetry'] += 1
        lost = monitor.lost_telemetry - self._counted['lost_telemetry']
        if lost:
            self._trouble('lost_telemetry', lost)
            self._counted['lost_telemetry'] = monitor.lost_telemetry
        stats['firmware_frame_errors'] = record.frame_errors
        stats['flags'] = record.flags
        if step.continuous and step.dt_us > 0:
            self.odometry.advance(step.d_right, step.d_left, step.dt_us * 1e-6)
        self._supervise(record, step)
        covariances = None
        if step.continuous and step.dt_us > 0:
            covariances = encoder_covariances(self.odometry.robot, self.counts_per_rev, 0.0,
                                              step.dt_us * 1e-6)
        odometry = fill_odometry(
            Odometry(), stamp, self.values['frame_prefix'] + self.values['odom_frame'],
            self.values['frame_prefix'] + self.values['base_frame'],
            self.odometry.pose, self.odometry.v, self.odometry.w, covariances)
        self.odom_publisher.publish(odometry)
        self.outputs.publish(odometry)
        joints = JointState()
        joints.header.stamp = ns_to_stamp(stamp)
        joints.name = list(WHEEL_JOINTS)
        scale = 2.0 * math.pi / self.counts_per_rev
        joints.position = [record.left_count * scale, record.right_count * scale]
        right_speed, left_speed = body_to_wheels(self.robot, self.odometry.v, self.odometry.w)
        joints.velocity = [left_speed, right_speed]
        self.joint_publisher.publish(joints)
        raw = JointState()
        raw.header.stamp = joints.header.stamp
        raw.name = list(WHEEL_JOINTS)
        raw.position = [float(record.left_count), float(record.right_count)]
        raw.effort = [record.left_duty / protocol.DUTY_SCALE,
                      record.right_duty / protocol.DUTY_SCALE]
        self.telemetry_publisher.publish(raw)
        # The firmware's own time of this frame (the time the robot's physics runs on), beside
        # the host time it was mapped to: what identify fits on.
        firmware_time = TimeReference()
        firmware_time.header.stamp = joints.header.stamp
        firmware_time.time_ref = ns_to_stamp(self.clock.firmware_us * 1000)
        firmware_time.source = f'wmr_firmware boot {monitor.boot_count}'
        self.firmware_time_publisher.publish(firmware_time)
        if record.battery_mv:                       # 0: the firmware does not measure it
            battery = BatteryState(voltage=record.battery_mv * 1e-3, present=True)
            battery.header.stamp = joints.header.stamp
            battery.current = battery.charge = battery.capacity = float('nan')
            battery.design_capacity = battery.percentage = float('nan')
            self.battery_publisher.publish(battery)

    def _supervise(self, record: protocol.Telemetry, step: protocol.TelemetryStep) -> None:
        """Give the frame's duties and counts to the supervisor, on the firmware's clock."""
        if not step.continuous:
            self.latch.rebase()              # no step from the frame before to judge
        scale = 2.0 * math.pi / self.counts_per_rev
        self.latch.update(
            self.clock.firmware_us * 1e-6,
            (record.right_duty / protocol.DUTY_SCALE, record.left_duty / protocol.DUTY_SCALE),
            (record.right_count * scale, record.left_count * scale),
            record.battery_mv * 1e-3 if record.battery_mv else None)

    def ping_callback(self) -> None:
        """Ping four times a second: the round trips map the firmware's clock to ours."""
        token = self._next_seq()
        self._ping_sent = {key: sent for key, sent in self._ping_sent.items()
                           if time.monotonic_ns() - sent < 2_000_000_000}
        self._ping_sent[token] = time.monotonic_ns()
        self.link.send(protocol.Ping(self._next_seq(), token))

    def diagnostics_callback(self) -> None:
        """Link state and counters once a second."""
        status = DiagnosticStatus(name='serial_bridge: link', hardware_id=self.values['port'])
        flags = self.stats['flags']
        hold = float(self.values['warn_hold'])
        recent = [name for name, when in self._last_trouble.items()
                  if time.monotonic() - when <= hold]
        ups = [up for up in self._ups if time.monotonic() - up <= FLAPPING_WINDOW_S]
        if self.fault is not None:
            status = self.latch.status(status.name, status.hardware_id)
        elif len(ups) > FLAPPING_UPS:
            status.level = DiagnosticStatus.ERROR
            status.message = (f'link flapping: up {len(ups)} times in the last '
                              f'{FLAPPING_WINDOW_S:g} s (a loose cable, a device that '
                              'answers HELLO but sends no telemetry, a host too busy to read)')
        elif not self.link.connected:
            status.level, status.message = DiagnosticStatus.ERROR, 'link down: ' + \
                (self.link.last_error or 'connecting')
        elif flags & protocol.FLAG_ESTOP:
            status.level, status.message = DiagnosticStatus.WARN, 'motors off: e-stop'
        elif recent:
            status.level = DiagnosticStatus.WARN
            status.message = 'link up; in the last {:g} s: {}'.format(
                hold, ', '.join(sorted(recent)))
        elif flags & protocol.FLAG_WATCHDOG:
            status.level = DiagnosticStatus.OK
            status.message = 'link up; motors off (no wheel_duty)'
        else:
            status.level, status.message = DiagnosticStatus.OK, 'link up'
        values = dict(self.stats, dropped_duties=self.link.dropped_duties,
                      lost_duties=self.link.lost_duties,
                      skipped_writes=self.link.skipped_writes, connected=self.link.connected,
                      connections=self.link.connections,
                      host_frame_errors=self.link.decoder.errors, held_by_fault=self.latch.held)
        if self.monitor is not None:
            values.update(boot_count=self.monitor.boot_count,
                          reset_cause=','.join(protocol.reset_causes(self.monitor.reset_cause)))
        status.values = [KeyValue(key=key, value=str(value)) for key, value in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_publisher.publish(array)

    def stop(self) -> None:
        """On shutdown: zero duty to the motors, confirmed by the firmware, then close the port."""
        connected = self.link.connected
        if not self.link.stop(protocol.SetDuty(self._next_seq(), 0, 0)) and connected:
            self.get_logger().warning(
                'the firmware did not confirm the zero duty within 0.5 s: its watchdog stops '
                f'the motors within watchdog_ms ({self.values["watchdog_ms"]} ms)')


def wheel_telemetry(wiring: Wiring, record: protocol.Telemetry) -> protocol.Telemetry:
    """Give a telemetry frame by wheel: its channels' counts and duties through ``wiring``."""
    if wiring.identity:
        return record
    left_count, right_count = wiring.wheel_counts(record.left_count, record.right_count)
    left_duty, right_duty = wiring.wheel_duties(record.left_duty, record.right_duty)
    return dataclasses.replace(record, left_count=left_count, right_count=right_count,
                               left_duty=int(left_duty), right_duty=int(right_duty))


def main(args=None) -> int:
    """Run the serial_bridge node."""
    return run_node(SerialBridge, args)


if __name__ == '__main__':
    sys.exit(main())
