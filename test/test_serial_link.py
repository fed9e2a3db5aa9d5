"""The bridge's link to the port: no stale command queues on the way to the motors.

A port stand-in records what is written and can play a stalled reader (an output buffer that
never drains); the link's writer thread is not started, so each step is the test's own.
"""

import logging
import time

from wmr_control import protocol
from wmr_control.serial_bridge import SerialLink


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


def test_a_flood_of_duties_leaves_one_on_the_wire_and_the_newest_waiting():
    """1000 duties in a burst (a 1 kHz publisher's second, at once): the wire's pace goes out."""
    port = FakePort()
    link = connected_link(port)
    start = time.monotonic_ns()
    for k in range(1000):
        link.send_duty(duty(k % 256, k / 1000.0))
    elapsed_ns = time.monotonic_ns() - start
    assert port.frames[0].left == 0                                  # the first, at once
    assert len(port.frames) <= 1 + elapsed_ns // link._duty_interval_ns
    assert link.dropped_duties == 1000 - len(port.frames) - 1       # one waits, the newest
    wait_for_the_wire(link)
    assert link._send_pending_duty()
    assert port.frames[-1].left == duty(0, 0.999).left
    assert link._pending_duty is None


def test_duties_go_out_at_half_the_wire_at_most():
    port = FakePort()
    link = connected_link(port)
    frame_s = len(protocol.encode(duty(0, 0.5))) * 10 / 115200
    start = time.monotonic()
    while time.monotonic() - start < 0.2:
        link.send_duty(duty(1, 0.5))
        link._send_pending_duty()
    sent_per_s = len(port.frames) / (time.monotonic() - start)
    assert sent_per_s <= 1.0 / (2.0 * frame_s) * 1.05
    assert sent_per_s >= 1.0 / (2.0 * frame_s) * 0.5      # and the wire is still used


def test_a_stalled_reader_gets_no_more_duties_and_then_only_the_newest():
    port = FakePort()
    link = connected_link(port)
    link.send_duty(duty(1, 0.1))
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
    link.stop(protocol.SetDuty(3, 0, 0))
    assert port.discarded == 1 and link._pending_duty is None
    assert [(frame.left, frame.right) for frame in port.frames] == [
        (duty(0, 0.8).left, duty(0, 0.8).right), (0, 0)]
