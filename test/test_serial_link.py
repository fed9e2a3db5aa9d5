"""The bridge's link to the port: no stale command queues on the way to the motors.

A port stand-in records what is written and can play a stalled reader (an output buffer that
never drains); the link's writer thread is not started, so each step is the test's own.
"""

import contextlib
import logging
import os
import pty
import select
import threading
import time
import tty

import pytest
from rclpy.parameter import Parameter

from ros_helpers import RosHarness
from wmr_control.io import protocol
from wmr_control.nodes.serial_bridge import Connected, SerialBridge, SerialLink


class FakePort:
    """What SerialLink uses of a pyserial port: write, out_waiting, reset_output_buffer."""

    def __init__(self):
        self.frames = []
        self.out_waiting = 0          # bytes the far end has not taken yet
        self.discarded = 0

    def write(self, frame: bytes) -> int:
        self.frames.extend(protocol.FrameDecoder().feed(frame))
        return len(frame)

    def reset_output_buffer(self) -> None:
        self.discarded += 1
        self.out_waiting = 0


def connected_link(port: FakePort) -> SerialLink:
    link = SerialLink('fake', 115200, 1.0, 0.5, 1.0, lambda hello: [],
                      logging.getLogger('test'))
    link._port, link.connected = port, True
    return link


def duty(seq: int, left: float) -> protocol.SetDuty:
    return protocol.SetDuty.from_duty(seq, left, -left)


def wait_for_the_wire(link: SerialLink) -> None:
    time.sleep(link._duty_interval_ns * 1e-9 * 1.5)


def echo(link: SerialLink, port: FakePort) -> None:
    """Play a telemetry frame from a firmware that acted on the last duty written."""
    link.heard_acted(port.frames[-1].seq)


def test_a_flood_of_duties_leaves_one_on_the_wire_and_the_newest_waiting():
    """1000 duties in a burst (a 1 kHz publisher's second, at once): one out, the newest next."""
    port = FakePort()
    link = connected_link(port)
    for k in range(1000):
        link.send_duty(duty(k % 256, k / 1000.0))
    assert [frame.left for frame in port.frames] == [0]            # the first, at once
    assert link.dropped_duties == 998                               # one waits, the newest
    wait_for_the_wire(link)
    assert not link._send_pending_duty()        # its time has come, but no echo of the first
    echo(link, port)
    assert link._send_pending_duty()
    assert port.frames[-1].left == duty(0, 0.999).left
    assert link._pending_duty is None


def test_duties_go_out_at_half_the_wire_at_most():
    """A firmware that echoes each duty at once: the wire's spacing is what holds them."""
    port = FakePort()
    link = connected_link(port)
    frame_s = len(protocol.encode(duty(0, 0.5))) * 10 / 115200
    start = time.monotonic()
    while time.monotonic() - start < 0.2:
        link.send_duty(duty(1, 0.5))
        link._send_pending_duty()
        echo(link, port)
    sent_per_s = len(port.frames) / (time.monotonic() - start)
    assert sent_per_s <= 1.0 / (2.0 * frame_s) * 1.05
    assert sent_per_s >= 1.0 / (2.0 * frame_s) * 0.5      # and the wire is still used


@pytest.mark.parametrize('rate_hz', [200, 1000])
def test_a_reader_stalled_behind_an_empty_looking_buffer_gets_one_duty_only(rate_hz):
    """A pty says 0 bytes waiting whatever it holds: the firmware's echo is what counts.

    Behind a stalled reader 51-88 duties queued on a pty and reached the firmware after the
    stall. Now one is on its way until telemetry echoes it, or until LOST_AFTER telemetry
    frames came without it (it did not arrive whole; counted).
    """
    port = FakePort()                      # out_waiting stays 0, as a pty's does
    link = connected_link(port)
    for k in range(int(0.3 * rate_hz)):    # 0.3 s of a driver at rate_hz, no telemetry
        link.send_duty(duty(k % 256, 0.2))
        link._next_duty_ns = 0             # as if the wire's spacing had passed each time
        link._send_pending_duty()
    assert len(port.frames) == 1
    for _ in range(SerialLink.LOST_AFTER - 1):
        link.heard_acted(250)              # telemetry again, echoing an older duty
        assert not link._send_pending_duty()
    link.heard_acted(250)
    assert link.lost_duties == 1 and link._send_pending_duty() and len(port.frames) == 2
    echo(link, port)
    link._next_duty_ns = 0
    link.send_duty(duty(7, 0.3))
    assert len(port.frames) == 3 and link.lost_duties == 1   # echoed: the next goes at once


def test_a_stalled_reader_gets_no_more_duties_and_then_only_the_newest():
    port = FakePort()
    link = connected_link(port)
    link.send_duty(duty(1, 0.1))
    echo(link, port)
    port.out_waiting = 15                     # the far end stopped reading
    for k in range(50):
        if k % 10 == 0:
            wait_for_the_wire(link)            # its time comes, but the buffer is not empty
        link.send_duty(duty(2, 0.2 + k / 100.0))
        link._send_pending_duty()
    assert len(port.frames) == 1              # nothing queued behind the stalled one
    port.out_waiting = 0                      # it reads again
    wait_for_the_wire(link)
    link._send_pending_duty()
    assert [frame.left for frame in port.frames] == [duty(0, 0.1).left, duty(0, 0.69).left]


def test_other_records_are_skipped_not_queued_behind_a_full_buffer():
    port = FakePort()
    link = connected_link(port)
    port.out_waiting = link.OUTPUT_BACKLOG + 1
    assert not link.send(protocol.Ping(1, 5))
    assert link.skipped_writes == 1 and port.frames == []


def test_stop_discards_what_is_still_to_go_and_sends_zero_last():
    port = FakePort()
    link = connected_link(port)
    link.send_duty(duty(1, 0.8))
    link.send_duty(duty(2, 0.9))              # waiting for the wire
    port.out_waiting = 30
    started = time.monotonic()
    # No telemetry says the firmware acted on it: sent again and again, for 0.5 s only.
    assert not link.stop(protocol.SetDuty(3, 0, 0))
    assert 0.5 <= time.monotonic() - started < 1.0
    assert port.discarded == 1 and link._pending_duty is None
    sent = [(frame.left, frame.right) for frame in port.frames]
    assert sent[0] == (duty(0, 0.8).left, duty(0, 0.8).right)
    assert len(sent) >= 5 and set(sent[1:]) == {(0, 0)}


def test_stop_closes_the_port_once_the_firmware_says_it_acted_on_the_zero():
    """A write the OS took is not one the firmware read: its telemetry's last_duty_seq is."""
    port = FakePort()
    link = connected_link(port)
    link.heard_acted(2)                            # an earlier duty's
    confirm = threading.Timer(0.3, lambda: link.heard_acted(3))
    started = time.monotonic()     # before the timer's start: the confirmation comes after
    confirm.start()
    assert link.stop(protocol.SetDuty(3, 0, 0))
    assert time.monotonic() - started >= 0.3          # not closed before it was confirmed
    sent = [(frame.seq, frame.left, frame.right) for frame in port.frames]
    assert len(sent) >= 2 and set(sent) == {(3, 0, 0)}   # sent again while unconfirmed


# The bridge node over a link fed by the test ---------------------------------------------

@pytest.fixture
def bridge(ros_domain):
    """Give a serial_bridge whose port never opens: the test feeds its inbox as a link would."""
    ros = RosHarness(ros_domain)
    node = ros.add(SerialBridge(context=ros.context, parameter_overrides=[
        Parameter('port', value='/nonexistent/tty'), Parameter('reconnect_period', value=60.0)]))
    yield node
    ros.close()


class Firmware:
    """What the firmware says, frame by frame, into the bridge's inbox."""

    def __init__(self, bridge):
        self.bridge = bridge
        self.seq = 0
        self.micros = 5_000_000           # it booted a while ago

    def feed(self, record) -> None:
        self.bridge.link.inbox.append((time.monotonic_ns(), record))
        self.bridge.inbox_callback()

    def connect(self, boot: int) -> None:
        self.feed(Connected(protocol.Hello(0, boot_count=boot)))

    def telemetry(self, frames: int = 1, skip: int = 0, flags: int = 0) -> None:
        for _ in range(frames):
            self.seq = (self.seq + 1 + skip) & 0xFF
            self.micros += 10_000
            self.feed(protocol.Telemetry(self.seq, micros=self.micros, flags=flags))
            skip = 0


COUNTERS = ('telemetry', 'lost_telemetry', 'firmware_resets', 'clock_reanchors',
            'clock_clamped')


def test_counters_count_every_event_across_connections_and_never_go_down(bridge):
    firmware = Firmware(bridge)
    seen = []

    def step(action):
        action()
        seen.append(tuple(bridge.stats[name] for name in COUNTERS))
    step(lambda: firmware.connect(1))
    step(lambda: firmware.telemetry(10))
    step(lambda: firmware.telemetry(1, skip=2))              # two frames lost
    step(lambda: firmware.feed(protocol.Hello(0, boot_count=2)))   # a reset, in its HELLO
    step(lambda: firmware.telemetry(5))
    step(lambda: firmware.connect(2))                        # reconnected: the same boot
    step(lambda: firmware.telemetry(5, skip=1))              # a new monitor: no step yet
    step(lambda: firmware.telemetry(3, skip=3))              # three more lost
    step(lambda: firmware.connect(3))                        # it reset while the link was down
    step(lambda: firmware.telemetry(4))
    step(lambda: firmware.telemetry(1, flags=protocol.FLAG_UNCONFIGURED))   # reset, seen first
    step(lambda: firmware.feed(protocol.Hello(0, boot_count=4)))            # ... in telemetry
    step(lambda: firmware.telemetry(2))
    step(lambda: firmware.connect(6))          # two resets while the link was down
    step(lambda: firmware.telemetry(2))
    for earlier, later in zip(seen, seen[1:]):
        assert all(b >= a for a, b in zip(earlier, later)), (earlier, later)
    assert bridge.stats['firmware_resets'] == 5
    assert bridge.stats['lost_telemetry'] == 2 + 3
    assert bridge.stats['telemetry'] == 10 + 1 + 5 + 5 + 3 + 4 + 1 + 2 + 2


def test_the_clock_counters_carry_on_across_resets(bridge):
    """clock_reanchors and clock_clamped count every boot's, not the last one's (383 -> 3)."""
    firmware = Firmware(bridge)
    firmware.connect(1)
    firmware.telemetry(3)
    bridge.clock.reanchors, bridge.clock.clamped = 383, 7     # what a long boot counted
    firmware.telemetry(1)
    counted = (bridge.stats['clock_reanchors'], bridge.stats['clock_clamped'])
    assert counted[0] >= 383 and counted[1] >= 7
    firmware.feed(protocol.Hello(0, boot_count=2))            # a reset: a new clock mapping
    firmware.telemetry(2)
    firmware.connect(4)                                       # two more, the link down
    firmware.telemetry(2)
    assert bridge.stats['clock_reanchors'] >= counted[0]
    assert bridge.stats['clock_clamped'] >= counted[1]
    assert bridge.stats['firmware_resets'] == 3


def test_a_reconnect_is_a_warning_and_a_flapping_link_an_error(bridge):
    """A device that answers HELLO but sends no telemetry comes up every 0.5 s: not OK."""
    from diagnostic_msgs.msg import DiagnosticStatus
    published = []
    bridge.diagnostics_publisher.publish = published.append
    bridge.link.connected = True                   # the test is the link: it is up
    firmware = Firmware(bridge)

    def status():
        bridge.diagnostics_callback()
        return published[-1].status[0]
    firmware.connect(1)
    firmware.telemetry(3)
    assert (status().level, status().message) == (DiagnosticStatus.OK, 'link up')
    firmware.connect(1)                            # down and up again, the same boot
    firmware.telemetry(1)
    assert status().level == DiagnosticStatus.WARN and 'reconnections' in status().message
    for _ in range(4):
        firmware.connect(1)
    assert status().level == DiagnosticStatus.ERROR
    assert status().message.startswith('link flapping: up 6 times in the last 60 s')
    assert {pair.key: pair.value for pair in status().values}['reconnections'] == '5'


def test_time_ref_is_the_firmware_clock_continuous_across_a_reconnect_of_one_boot(bridge):
    firmware = Firmware(bridge)
    firmware.connect(7)
    firmware.telemetry(3)
    assert bridge.clock.firmware_us == firmware.micros          # since its boot, not from 0
    firmware.connect(7)                                          # the same boot again
    firmware.telemetry(1)
    assert bridge.clock.firmware_us == firmware.micros
    firmware.micros = 1_000_000                                  # a new boot: its clock
    firmware.connect(8)
    firmware.telemetry(1)
    assert bridge.clock.firmware_us == firmware.micros


@contextlib.contextmanager
def _linked_to_a_pty_firmware(logger, each_turn):
    """Give a SerialLink up with a firmware stand-in on a pty; closed after the block.

    The stand-in answers HELLO and calls ``each_turn(master)`` every 5 ms at most.
    """
    master, slave = pty.openpty()
    tty.setraw(slave)
    link = SerialLink(os.ttyname(slave), 115200, 2.0, 0.3, 60.0, lambda hello: [], logger)
    done = threading.Event()

    def firmware():
        decoder = protocol.FrameDecoder()
        while not done.is_set():
            ready, _, _ = select.select([master], [], [], 0.005)
            if ready:
                for record in decoder.feed(os.read(master, 4096)):
                    if isinstance(record, protocol.HelloRequest):
                        os.write(master, protocol.encode(protocol.Hello(0)))
            each_turn(master)
    thread = threading.Thread(target=firmware, daemon=True)
    thread.start()
    link.start()
    try:
        deadline = time.monotonic() + 5.0
        while not link.connected and time.monotonic() < deadline:
            time.sleep(0.01)
        assert link.connected, link.last_error
        yield link
    finally:
        done.set()
        link.stop()
        thread.join(timeout=2)
        os.close(master)
        os.close(slave)


def test_the_link_is_down_when_no_telemetry_comes_whatever_else_does(monkeypatch):
    """A firmware that answers HELLO and pings but sends no telemetry (or garbage).

    Whoever reads the link down reads why: the cause is kept before ``connected`` falls
    (it once fell first, and /diagnostics could say a link down for no reason).
    """
    causes_when_down = []

    def seen(link, value):
        if link.__dict__.get('connected') and not value:
            causes_when_down.append(link.last_error)
        link.__dict__['connected'] = value
    monkeypatch.setattr(SerialLink, 'connected', property(
        lambda link: link.__dict__.get('connected', False), seen), raising=False)

    def chatter(master):
        os.write(master, protocol.encode(protocol.Pong(0, 1, 1)) + b'\x55\x13\x00')
    with _linked_to_a_pty_firmware(logging.getLogger('test'), chatter) as link:
        up = time.monotonic()
        while link.connected and time.monotonic() - up < 5.0:
            time.sleep(0.01)
        assert not link.connected and 'no telemetry for 0.3 s' in link.last_error
        assert time.monotonic() - up < 0.3 + 0.2
    assert causes_when_down and all('no telemetry for 0.3 s' in cause
                                    for cause in causes_when_down), causes_when_down


def test_one_drop_is_one_line_with_its_true_cause_however_fast_duties_come(monkeypatch):
    """The firmware falls silent while duties stream at 1 kHz: the drop is said once.

    The port is closed only after the link is marked down, so no duty reaches a closed port
    ("write failed: ... Bad file descriptor" once followed each drop). A close that takes a
    while (a busy host) holds that window open for 50 ms here.
    """
    import serial
    closing = threading.Event()

    class SlowToClose(serial.Serial):
        def close(self):
            super().close()
            if self.fd is None and not closing.is_set():
                closing.set()
                time.sleep(0.05)
    monkeypatch.setattr(serial, 'Serial', SlowToClose)
    said = []

    class Said(logging.Handler):
        def emit(self, record):
            said.append(record.getMessage())
    logger = logging.getLogger('test.one_drop')
    logger.addHandler(Said())
    logger.propagate = False
    silent = threading.Event()
    seq = [0]

    def telemetry(master):
        if not silent.is_set():
            seq[0] = (seq[0] + 1) & 0xFF
            os.write(master, protocol.encode(protocol.Telemetry(seq[0])))
    with _linked_to_a_pty_firmware(logger, telemetry) as link:
        silent.set()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not (closing.is_set() and not link.connected):
            link.send_duty(duty(1, 0.2))
            time.sleep(0.001)
        for _ in range(100):                 # on through the close and after it
            link.send_duty(duty(1, 0.2))
            time.sleep(0.001)
    assert closing.is_set()
    drops = [line for line in said if 'retrying' in line or 'reconnecting' in line]
    assert len(drops) == 1 and 'no telemetry for 0.3 s' in drops[0], said
    assert not [line for line in said if 'write failed' in line], said


def test_a_wheel_counting_against_its_duty_stops_the_motors_until_clear_fault(ros_domain):
    """The bridge's supervisor, fed the telemetry of a robot whose left encoder is reversed.

    The zero goes out at once, the fault is on /diagnostics (ERROR, naming the wheel), every
    wheel_duty after it is held back, and ~/clear_fault lets them through again.
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger
    from ros_helpers import Collector
    from wmr_sim.plant import EncoderParams, Plant, PlantParams, WiringFault

    ros = RosHarness(ros_domain)
    try:
        node = ros.add(SerialBridge(context=ros.context, parameter_overrides=[
            Parameter('port', value='/nonexistent/tty'),
            Parameter('reconnect_period', value=60.0)]))
        sent = []
        node.link.send_duty = sent.append          # what would go to the firmware
        probe = ros.node('probe')
        diagnostics = Collector(probe, DiagnosticArray, '/diagnostics')
        clear = probe.create_client(Trigger, '/serial_bridge/clear_fault')
        assert ros.spin_until(lambda: clear.service_is_ready(), 10.0)
        firmware = Firmware(node)
        firmware.connect(1)
        plant = Plant(PlantParams(), encoder=EncoderParams(1600),
                      faults=[WiringFault('encoder_reversed', 'left')])

        def drive(duty, frames, until_a_fault=False):
            for _ in range(frames):
                if until_a_fault and node.fault is not None:
                    return
                node.wheel_duty_callback(Float64MultiArray(data=[duty, duty]))
                plant.step(0.01, duty, duty)
                right, left = plant.encoder_ticks()
                firmware.seq = (firmware.seq + 1) & 0xFF
                firmware.micros += 10_000
                scaled = int(round(duty * protocol.DUTY_SCALE))
                firmware.feed(protocol.Telemetry(
                    firmware.seq, micros=firmware.micros, left_count=left, right_count=right,
                    left_duty=scaled, right_duty=scaled))
        drive(0.5, 30, until_a_fault=True)
        assert node.fault is not None and (node.fault.kind, node.fault.wheel) == \
            ('reversed', 'left')
        assert node.fault.t_s - 5.0 <= 0.1                  # 100 ms of firmware time at most
        zero = sent[-1]
        assert isinstance(zero, protocol.SetDuty) and zero.left == zero.right == 0
        held = len(sent)
        drive(0.5, 10)
        assert len(sent) == held and node.latch.held == 10

        def error_named():
            return any(status.level == DiagnosticStatus.ERROR and 'left wheel: reversed'
                       in status.message for message in diagnostics.messages
                       for status in message.status)
        assert ros.spin_until(error_named, 5.0)
        answer = clear.call_async(Trigger.Request())
        assert ros.spin_until(answer.done, 5.0)
        assert answer.result().success and 'left wheel' in answer.result().message
        assert node.fault is None
        plant.faults = ()                                   # rewired
        drive(0.5, 30)
        assert len(sent) > held and node.fault is None
    finally:
        ros.close()
