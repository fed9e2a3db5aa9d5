"""The serial protocol's Python codec, against the vectors the C codec is tested with too."""

import struct
import zlib

from cobs import cobs
import numpy as np
import pytest

from bench.bench_fuzz import fuzz
from conftest import REPO
from wmr_control.errors import InvalidCommandError
from wmr_control.io import protocol
from wmr_control.io.protocol import (decode, decode_stream, encode, FrameDecoder, Hello,
                                     LinkMonitor, ProtocolError, SetDuty, Telemetry,
                                     wrapped_difference)

VECTORS = list(protocol.vectors(REPO / 'firmware' / 'protocol_vectors.txt'))


def test_crc_is_zlibs_crc32():
    assert protocol.crc32(b'123456789') == 0xCBF43926


@pytest.mark.parametrize('name, data, wire', [v for v in VECTORS if v[0].startswith('cobs')],
                         ids=lambda value: value if isinstance(value, str) else None)
def test_cobs_published_examples(name, data, wire):
    assert cobs.encode(data) + b'\x00' == wire


@pytest.mark.parametrize('name, payload, wire', [v for v in VECTORS if v[0].startswith('frame')],
                         ids=lambda value: value if isinstance(value, str) else None)
def test_frames_match_the_shared_vectors(name, payload, wire):
    assert wire[0] == 0 and wire[-1] == 0            # a delimiter before and after
    record = decode(wire[1:-1])
    assert record.payload() == payload
    assert encode(record) == wire


def test_every_message_type_has_a_vector():
    names = {type(decode(wire[1:-1])).__name__ for name, _, wire in VECTORS
             if name.startswith('frame')}
    assert names == {cls.__name__ for cls in protocol.RECORDS.values()}


def test_telemetry_layout_is_the_documented_one():
    record = Telemetry(1, micros=10, left_count=-2, right_count=3, left_duty=-100,
                       right_duty=200, flags=5, frame_errors=70000, last_duty_seq=7,
                       battery_mv=11900)
    body = struct.pack('<IiihhBIBH', 10, -2, 3, -100, 200, 5, 70000, 7, 11900)
    assert record.payload() == bytes([2, 0x82, 1, 24]) + body


def test_duty_is_scaled():
    assert SetDuty.from_duty(0, 0.25, -1.0) == SetDuty(0, 2500, -10000)


@pytest.mark.parametrize('left', [float('nan'), float('inf'), -float('inf'), 5.0, 1e300,
                                  -1.0001, '0.5', None])
def test_a_duty_that_is_not_finite_or_beyond_full_is_refused_not_clamped(left):
    with pytest.raises(InvalidCommandError, match='left duty must be a finite number in'):
        SetDuty.from_duty(0, left, 0.0)


def _framed(payload):
    return cobs.encode(payload + struct.pack('<I', zlib.crc32(payload)))


@pytest.mark.parametrize('frame, message', [
    (b'\x05\x01', 'COBS'),
    (cobs.encode(b'\x02\x01\x00\x00'), 'too short'),
    (_framed(bytes([2, 0x05, 0, 5, 1, 2, 3, 4])), 'length byte says 5, the frame carries 4'),
    (_framed(bytes([2, 0x7F, 0, 0])), 'unknown message type 0x7f'),
    (_framed(bytes([2, 0x01, 0, 3, 1, 2, 3])), 'SetDuty body is 3 bytes, expected 4'),
    (_framed(bytes([1, 0x05, 0, 4, 1, 2, 3, 4])), 'protocol version 1, this end speaks 2'),
    (cobs.encode(bytes([2, 0x05, 0, 4, 1, 2, 3, 4, 0, 0, 0, 0])), 'CRC'),
    (b'\x01' * 40, 'at most'),
])
def test_bad_frames_are_named(frame, message):
    with pytest.raises(ProtocolError, match=message):
        decode(frame)


def test_random_bytes_never_make_a_frame(rng):
    data = rng.integers(0, 256, 500_000, dtype=int).astype('uint8')
    data[rng.random(data.size) < 1 / 40] = 0
    records, errors = decode_stream(bytes(data))
    assert records == [] and errors > 1000


def test_a_half_frame_cannot_swallow_the_next_one():
    good = [wire for name, _, wire in VECTORS if name.startswith('frame')]
    decoder = FrameDecoder()
    # A frame cut off mid-way (a reset, a killed sender), then a whole one: the whole one's
    # leading delimiter ends the half frame, which is one error, and the whole one decodes.
    assert decoder.feed(good[0][:7] + good[1]) == [decode(good[1][1:-1])]
    assert decoder.errors == 1


def test_an_overlong_frame_is_one_error():
    decoder = FrameDecoder()
    assert decoder.feed(b'\x07' * 500) == []
    assert decoder.feed(b'\x07' * 500 + b'\x00') == [] and decoder.errors == 1


def test_one_million_mutated_frames_no_false_accept_on_either_decoder():
    # The C driver mutates and decodes; the Python decoder decodes the same bytes.
    result = fuzz(1_000_000, seed=20261213)
    assert result['trials'] == 1_000_000 and result['mutated'] > 990_000
    assert result['c_false_accepts'] == 0
    assert result['python_false_accepts'] == 0
    assert result['python_accepted'] == result['c_accepted'] > 0   # the two agree


@pytest.mark.parametrize('new, old, step', [(5, 3, 2), (3, 5, -2), (-2**31, 2**31 - 1, 1),
                                            (2**31 - 1, -2**31, -1), (0, 0xFFFFFFFF, 1)])
def test_counter_steps_survive_the_wrap(new, old, step):
    assert wrapped_difference(new, old) == step


def _telemetry(seq, micros, left=0, right=0, flags=0):
    return Telemetry(seq, micros=micros, left_count=left, right_count=right, flags=flags)


UNCONFIGURED = protocol.FLAG_UNCONFIGURED


def test_link_monitor_counts_loss_only_over_telemetry():
    monitor = LinkMonitor(Hello(0, boot_count=7))
    steps = [monitor.on_telemetry(_telemetry(seq, 1000 * seq, left=seq)) for seq in
             (254, 255, 0, 3)]
    assert monitor.lost_telemetry == 2 and monitor.resets == 0
    assert [step.continuous for step in steps] == [False, True, True, True]
    assert (steps[3].d_left, steps[3].dt_us) == (3 - 0, 3000)


def test_link_monitor_wraps_counts_and_micros():
    monitor = LinkMonitor(Hello(0, boot_count=7))
    monitor.on_telemetry(_telemetry(1, 0xFFFFFF00, left=2**31 - 2))
    step = monitor.on_telemetry(_telemetry(2, 0x100, left=-2**31 + 3))
    assert (step.d_left, step.dt_us) == (5, 0x200)


def test_frames_in_flight_while_configuring_are_not_a_reset():
    monitor = LinkMonitor(Hello(0, boot_count=7))
    monitor.configuration_sent()
    assert not monitor.on_telemetry(_telemetry(1, 10, flags=UNCONFIGURED)).reset
    assert not monitor.on_telemetry(_telemetry(2, 20, flags=UNCONFIGURED)).reset
    assert not monitor.on_telemetry(_telemetry(3, 30)).reset
    assert monitor.resets == 0


def test_a_reset_seen_in_telemetry_first_is_counted_once():
    monitor = LinkMonitor(Hello(0, boot_count=7))
    monitor.on_telemetry(_telemetry(10, 5_000_000, left=900))
    step = monitor.on_telemetry(_telemetry(0, 1000, left=0, flags=UNCONFIGURED))
    assert step.reset and not step.continuous and monitor.needs_configuration
    assert not monitor.on_hello(Hello(0, boot_count=8, reset_cause=protocol.RESET_WATCHDOG))
    assert monitor.resets == 1 and monitor.boot_count == 8
    assert monitor.lost_telemetry == 0          # a new boot's sequence is not a loss


def test_a_reset_seen_in_hello_first_is_counted_once():
    monitor = LinkMonitor(Hello(0, boot_count=7))
    monitor.on_telemetry(_telemetry(10, 5_000_000))
    assert monitor.on_hello(Hello(0, boot_count=8))
    monitor.configuration_sent()
    assert not monitor.on_telemetry(_telemetry(0, 1000, flags=UNCONFIGURED)).reset
    assert not monitor.on_hello(Hello(0, boot_count=8))
    assert monitor.resets == 1


def _simulated_link(rng, seconds, drift=200e-6, offset_ns=5_000_000_000, start_us=0):
    """Simulate a firmware whose clock runs (1 + drift) slow of the host's.

    It is pinged 4 times a second and sends telemetry every 10 ms that arrives its wire time
    plus 0.2 to 40 ms late (the spread of a USB serial link on a busy host).
    """
    clock = protocol.FirmwareClock()
    truths, stamps = [], []
    next_ping = 0.0
    for k in range(int(seconds * 100)):
        t = k * 0.01                                     # host seconds
        if t >= next_ping:
            next_ping += 0.25
            up = 15 * 86.806e-6 + rng.uniform(0.0, 1e-3)          # PING's wire time + ...
            down = 19 * 86.806e-6 + rng.uniform(0.0, 2e-3)        # PONG's wire time + ...
            answered = t + up
            micros = (start_us + int(answered / (1 + drift) * 1e6)) & 0xFFFFFFFF
            clock.on_pong(offset_ns + int(t * 1e9), offset_ns + int((answered + down) * 1e9),
                          micros)
        read = t + 0.004
        micros = (start_us + int(read / (1 + drift) * 1e6)) & 0xFFFFFFFF
        arrival = offset_ns + int((read + 35 * 86.806e-6 + 2e-4 + rng.exponential(0.004))
                                  * 1e9)
        stamps.append(clock.stamp_ns(micros, arrival))
        truths.append(offset_ns + read * 1e9)
    return clock, np.array(stamps, dtype=float), np.array(truths)


def test_firmware_clock_stamps_keep_the_firmware_period_and_the_true_time(rng):
    clock, stamps, truths = _simulated_link(rng, 20.0)
    steps_ms = np.diff(stamps) * 1e-6
    assert np.all(np.abs(steps_ms[100:] - 10.0) <= 0.5)   # after the first second
    assert np.abs(stamps[200:] - truths[200:]).max() < 1.5e6   # within 1.5 ms of the truth
    assert clock.reanchors == 0


def _uart_link(rng, seconds, latency_s, drift=300e-6):
    """Simulate the firmware's one UART: a PONG waits behind the telemetry frame being sent.

    Telemetry (35 bytes) every 10 ms, a ping 4 times a second, each way the host's latency
    0.1 ms plus an exponential of mean ``latency_s``. Give the published stamps and the
    firmware's micros of every frame.
    """
    byte_s = 86.806e-6
    clock, published = protocol.FirmwareClock(), protocol.MonotonicStamps()
    offset_ns = 5_000_000_000
    stamps, micros = [], []
    next_ping, uart_free = 0.05, 0.0
    for k in range(int(seconds * 100)):
        read = k * 0.01 + 0.004
        uart_free = max(read, uart_free) + 35 * byte_s
        arrival = uart_free + 1e-4 + rng.exponential(latency_s)
        if next_ping < read + 0.01:
            sent, next_ping = next_ping, next_ping + 0.25
            answered = sent + 1e-4 + rng.exponential(latency_s) + 15 * byte_s
            uart_free = max(answered, uart_free) + 19 * byte_s
            clock.on_pong(offset_ns + int(sent * 1e9),
                          offset_ns + int((uart_free + 1e-4 + rng.exponential(latency_s))
                                          * 1e9),
                          int(answered / (1 + drift) * 1e6))
        micros.append(int(read / (1 + drift) * 1e6))
        stamps.append(published(clock.stamp_ns(micros[-1], offset_ns + int(arrival * 1e9))))
    return np.array(stamps, dtype=float), np.array(micros, dtype=float)


@pytest.mark.parametrize('latency_s', [3e-4, 1e-3, 3e-3])
def test_published_steps_are_the_firmware_steps_to_half_a_millisecond(rng, latency_s):
    """A PONG late behind a frame must not make the mapping late, then clamped back."""
    stamps, micros = _uart_link(rng, 30.0, latency_s)
    errors_ms = np.abs(np.diff(stamps) * 1e-6 - np.diff(micros) * 1e-3)
    assert errors_ms[100:].max() <= 0.5         # after the first second


def test_firmware_clock_survives_the_micros_wrap(rng):
    clock, stamps, truths = _simulated_link(rng, 12.0, start_us=0xFFFFFFFF - 5_000_000)
    steps_ms = np.diff(stamps) * 1e-6
    assert np.all(np.abs(steps_ms[100:] - 10.0) <= 0.5)
    assert np.abs(stamps[200:] - truths[200:]).max() < 1.5e6


def test_a_stamp_never_comes_after_the_frame_arrived():
    clock = protocol.FirmwareClock()
    clock.on_pong(0, 4_000_000, 2_000)
    clock.on_pong(250_000_000, 254_000_000, 252_000)
    wire_ns = len(protocol.encode(Telemetry(0))) * 86_806
    # The mapping says the frame was read at 400 ms, but it arrived at 300 ms: it was read
    # at least its wire time before that, and the mapping moves back.
    assert clock.stamp_ns(400_000, 300_000_000) == 300_000_000 - wire_ns
    assert clock.clamped == 1 and clock.reanchors == 0
    # A frame arriving far later than its stamp (a stall of the host) re-anchors.
    assert clock.stamp_ns(410_000, 900_000_000) == 900_000_000 - wire_ns
    assert clock.reanchors == 1


def test_monotonic_stamps_never_go_back_and_slew_a_correction_in(rng):
    """Raw stamps 10 ms apart with jitter, back-steps up to 1.9 ms, repeats and a jump."""
    raw = np.cumsum(rng.normal(10e6, 0.3e6, 2000)).astype(np.int64)
    steps_back = rng.choice(len(raw), 60, replace=False)
    raw[steps_back] -= rng.integers(10_000_000, 11_900_000, 60)     # 0.0-1.9 ms behind
    raw[1000] = raw[999]                                            # the same stamp twice
    raw[1500:] += 20_000_000                                        # a 20 ms re-anchoring
    stamps = protocol.MonotonicStamps()
    out = np.array([stamps(int(value)) for value in raw])
    assert np.all(np.diff(out) >= 1000)                 # strictly later, every one
    assert stamps.corrected > 0
    # Slewed, not stepped: each interval is within 10 % of the raw one it stands for, or the
    # minimum step where the raw one was not positive.
    raw_steps, out_steps = np.diff(raw), np.diff(out)
    forward = raw_steps > 0
    assert np.all(out_steps[forward] >= 0.9 * raw_steps[forward] - 1)
    assert np.all(out_steps[forward] <= 1.1 * raw_steps[forward] + 1)
    # And they rejoin the raw stamps: at the end nothing is left to work off.
    np.testing.assert_array_equal(out[-100:], raw[-100:])


def test_monotonic_stamps_pass_good_stamps_through_unchanged():
    stamps = protocol.MonotonicStamps()
    raw = [10**9 + 10_000_000 * k for k in range(100)]
    assert [stamps(value) for value in raw] == raw and stamps.corrected == 0


@pytest.mark.parametrize('before, after, boots', [
    (5, 6, 1), (5, 8, 3), (0xFFFFFFFF, 1, 2),          # one, three, across the wrap
    (7, 7, 1), (9, 2, 1), (3, 500_000, 1),              # none seen, back, a leap: one at least
])
def test_boots_between_counts_the_resets_a_boot_count_says(before, after, boots):
    assert protocol.boots_between(before, after) == boots
