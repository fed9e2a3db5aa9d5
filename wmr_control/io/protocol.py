"""The serial protocol between the host and the Arduino firmware (docs/PROTOCOL.md).

Pure: bytes in, typed records out, and back; pyserial lives only in the serial_bridge node.
A frame on the wire is

    0x00, COBS(payload + CRC-32 little-endian), 0x00
    payload = version:u8, type:u8, seq:u8, length:u8, body (little-endian fields, per type)

CRC-32/ISO-HDLC (zlib.crc32) over the payload. The leading 0x00 ends any half frame before
it. A frame is accepted only if its COBS decodes, its length byte matches both the frame's
size and its type's body length, its CRC matches and its version is this one. COBS and the
CRC come from kept libraries (the `cobs` package, zlib); the firmware's C codec
(firmware/wmr_firmware/protocol.c) implements the same, and both are tested against
firmware/protocol_vectors.txt and the same fuzzer.
"""

from collections import deque
from dataclasses import dataclass, fields
import itertools
import math
import struct
from typing import ClassVar, Deque, Dict, Iterable, List, Tuple, Type
import zlib

from cobs import cobs

from wmr_control.errors import InvalidCommandError, WmrError

PROTOCOL_VERSION = 2
HEADER = struct.Struct('<BBBB')   # version, type, seq, length
CRC = struct.Struct('<I')
MAX_BODY = 24
MAX_ENCODED = HEADER.size + MAX_BODY + CRC.size + 1
DUTY_SCALE = 10000                # duty travels as int16 in [-10000, 10000]

FLAG_WATCHDOG = 0x01        # no SET_DUTY within the watchdog timeout (and at boot): motors off
FLAG_ESTOP = 0x02           # e-stop engaged: motors off until released
FLAG_FRAME_ERROR = 0x04     # a malformed or robot-typed frame arrived since the last telemetry
FLAG_UNCONFIGURED = 0x08    # no SET_WATCHDOG since boot: the board has reset
FLAG_REPLY_DROPPED = 0x10   # a reply was dropped by the firmware's rate limit

RESET_POWER_ON, RESET_EXTERNAL, RESET_BROWN_OUT, RESET_WATCHDOG = 0x01, 0x02, 0x04, 0x08
DRIVERS = {0: 'TB6612FNG', 1: 'L298N', 2: 'PWM+DIR (Cytron MD10C/MDD10A)'}
NACK_REASONS = {1: 'out of range', 2: 'not supported by this driver'}
STOP_MODES = ('coast', 'brake')


class ProtocolError(WmrError, ValueError):
    """A frame that is not valid: bad COBS, length, CRC, version or type."""


def crc32(data: bytes) -> int:
    """CRC-32/ISO-HDLC of ``data`` (check value of b'123456789': 0xCBF43926)."""
    return zlib.crc32(data)


def boots_between(before: int, after: int) -> int:
    """Give how many times the board booted from boot count ``before`` to ``after``.

    The count is the HELLO's 32 bits, wrapping; one that went back or leapt (a wiped
    EEPROM, another board) is one boot at least.
    """
    jump = (after - before) & 0xFFFFFFFF
    return jump if 0 < jump < 1000 else 1


def reset_causes(cause: int) -> List[str]:
    """Names of the reset-cause bits of a HELLO (the AVR's MCUSR), 'unknown' if none."""
    names = [name for bit, name in ((RESET_POWER_ON, 'power-on'), (RESET_EXTERNAL, 'external'),
                                    (RESET_BROWN_OUT, 'brown-out'),
                                    (RESET_WATCHDOG, 'watchdog')) if cause & bit]
    return names or ['unknown']


@dataclass(frozen=True)
class Record:
    """Base of every message: ``seq`` wraps at 256."""

    TYPE: ClassVar[int] = -1
    FORMAT: ClassVar[str] = ''
    seq: int

    def body(self) -> Tuple:
        """Give the fields after seq, in FORMAT order."""
        return tuple(getattr(self, item.name) for item in fields(self) if item.name != 'seq')

    def payload(self) -> bytes:
        """version, type, seq, length and the body."""
        body = struct.pack('<' + self.FORMAT, *self.body())
        return HEADER.pack(PROTOCOL_VERSION, self.TYPE, self.seq & 0xFF, len(body)) + body


@dataclass(frozen=True)
class SetDuty(Record):
    """Host -> robot: PWM duty per wheel, in 1/10000 (sign = direction). Feeds the watchdog."""

    TYPE: ClassVar[int] = 0x01
    FORMAT: ClassVar[str] = 'hh'
    left: int = 0
    right: int = 0

    @staticmethod
    def from_duty(seq: int, left: float, right: float) -> 'SetDuty':
        """Scale duties in [-1, 1] to the wire's integers; anything else is refused.

        Raises InvalidCommandError for a non-finite duty or one outside [-1, 1]: a command
        that is not what its sender meant must not reach the motors, clamped or not.
        """
        for name, duty in (('left', left), ('right', right)):
            if not (isinstance(duty, (int, float)) and math.isfinite(duty)
                    and -1.0 <= duty <= 1.0):
                raise InvalidCommandError(
                    f'{name} duty must be a finite number in [-1, 1], got {duty!r}')
        return SetDuty(seq, int(round(left * DUTY_SCALE)), int(round(right * DUTY_SCALE)))


@dataclass(frozen=True)
class SetTelemetryRate(Record):
    """Host -> robot: telemetry frames per second (0: off, at most 250)."""

    TYPE: ClassVar[int] = 0x02
    FORMAT: ClassVar[str] = 'H'
    rate_hz: int = 100


@dataclass(frozen=True)
class SetWatchdog(Record):
    """Host -> robot: motors off if no SET_DUTY comes for this long [ms], 20 to 1000."""

    TYPE: ClassVar[int] = 0x03
    FORMAT: ClassVar[str] = 'H'
    timeout_ms: int = 200


@dataclass(frozen=True)
class EStop(Record):
    """Host -> robot: engage (1) or release (0) the e-stop."""

    TYPE: ClassVar[int] = 0x04
    FORMAT: ClassVar[str] = 'B'
    engage: int = 1


@dataclass(frozen=True)
class Ping(Record):
    """Host -> robot: answered by Pong with the same token (rate-limited)."""

    TYPE: ClassVar[int] = 0x05
    FORMAT: ClassVar[str] = 'I'
    token: int = 0


@dataclass(frozen=True)
class HelloRequest(Record):
    """Host -> robot: please say Hello (when the port opened without a reset)."""

    TYPE: ClassVar[int] = 0x06


@dataclass(frozen=True)
class SetStopMode(Record):
    """Host -> robot: what zero duty does, 0 coast or 1 brake."""

    TYPE: ClassVar[int] = 0x07
    FORMAT: ClassVar[str] = 'B'
    brake: int = 1


@dataclass(frozen=True)
class Hello(Record):
    """Robot -> host, after a reset or on request: who it is, how it is set, why it booted."""

    TYPE: ClassVar[int] = 0x81
    FORMAT: ClassVar[str] = 'BBBBBHHIH'
    protocol_version: int = PROTOCOL_VERSION
    driver: int = 2            # DRIVERS
    reset_cause: int = 0       # RESET_* bits (the AVR's MCUSR at boot)
    stop_mode: int = 1         # 0 coast, 1 brake
    encoder_decoding: int = 2  # 2: both edges of A, 4: both edges of both channels
    telemetry_hz: int = 100
    watchdog_ms: int = 200
    boot_count: int = 0        # incremented in EEPROM at every boot
    pwm_hz_10: int = 2000      # PWM frequency / 10


@dataclass(frozen=True)
class Telemetry(Record):
    """Robot -> host: encoder counts, time, duty, status. seq counts telemetry only.

    The duties are the mean applied over the interval since the previous frame.
    """

    TYPE: ClassVar[int] = 0x82
    FORMAT: ClassVar[str] = 'IiihhBIBH'
    micros: int = 0
    left_count: int = 0
    right_count: int = 0
    left_duty: int = 0
    right_duty: int = 0
    flags: int = 0
    frame_errors: int = 0      # malformed frames since boot, 32-bit, saturating
    last_duty_seq: int = 0     # seq of the last SET_DUTY acted on
    battery_mv: int = 0        # 0: not measured


@dataclass(frozen=True)
class Pong(Record):
    """Robot -> host: the answer to Ping, with the firmware's clock when it answered."""

    TYPE: ClassVar[int] = 0x85
    FORMAT: ClassVar[str] = 'II'
    token: int = 0
    micros: int = 0


@dataclass(frozen=True)
class Nack(Record):
    """Robot -> host: a setting was refused (NACK_REASONS) and not applied."""

    TYPE: ClassVar[int] = 0x86
    FORMAT: ClassVar[str] = 'BBB'
    refused_type: int = 0
    refused_seq: int = 0
    reason: int = 0


RECORDS: Dict[int, Type[Record]] = {cls.TYPE: cls for cls in (
    SetDuty, SetTelemetryRate, SetWatchdog, EStop, Ping, HelloRequest, SetStopMode, Hello,
    Telemetry, Pong, Nack)}
_BODY = {kind: struct.Struct('<' + cls.FORMAT) for kind, cls in RECORDS.items()}


def encode(record: Record) -> bytes:
    """Encode ``record`` as the bytes on the wire, both delimiters included."""
    payload = record.payload()
    return b'\x00' + cobs.encode(payload + CRC.pack(crc32(payload))) + b'\x00'


def decode(frame: bytes) -> Record:
    """Decode one frame (the COBS bytes between delimiters) into a record."""
    if len(frame) > MAX_ENCODED:
        raise ProtocolError(f'frame of {len(frame)} bytes, at most {MAX_ENCODED}')
    try:
        data = cobs.decode(frame)
    except cobs.DecodeError as error:
        raise ProtocolError(f'COBS: {error}') from None
    if len(data) < HEADER.size + CRC.size:
        raise ProtocolError(f'frame too short ({len(data)} bytes)')
    payload = data[:-CRC.size]
    version, kind, seq, length = HEADER.unpack_from(payload)
    if length != len(payload) - HEADER.size:
        raise ProtocolError(f'length byte says {length}, the frame carries '
                            f'{len(payload) - HEADER.size} body bytes')
    body = _BODY.get(kind)
    if body is None:
        raise ProtocolError(f'unknown message type 0x{kind:02x}')
    if length != body.size:
        raise ProtocolError(f'{RECORDS[kind].__name__} body is {length} bytes, '
                            f'expected {body.size}')
    if crc32(payload) != CRC.unpack_from(data, len(payload))[0]:
        raise ProtocolError('CRC mismatch')
    if version != PROTOCOL_VERSION:
        raise ProtocolError(f'protocol version {version}, this end speaks {PROTOCOL_VERSION}')
    return RECORDS[kind](seq, *body.unpack_from(payload, HEADER.size))


class FrameDecoder:
    """Split a byte stream into records; count (and skip) what is malformed."""

    def __init__(self):
        self._pending = b''
        self._overflow = False
        self.errors = 0

    def feed(self, data: bytes) -> List[Record]:
        """Take ``data``; give the records it completes, in order."""
        parts = data.split(b'\x00')
        records = []
        for part in parts[:-1]:            # each of these ends at a delimiter
            frame, overflow = self._pending + part, self._overflow
            self._pending, self._overflow = b'', False
            if overflow or len(frame) > MAX_ENCODED:
                self.errors += 1           # an overlong run is one error, however long
            elif frame:                    # (empty: a leading or idle delimiter)
                try:
                    records.append(decode(frame))
                except ProtocolError:
                    self.errors += 1
        if not self._overflow:
            self._pending += parts[-1]
            if len(self._pending) > MAX_ENCODED:
                self._pending, self._overflow = b'', True
        return records


def decode_stream(data: bytes) -> Tuple[List[Record], int]:
    """All records in ``data`` and the count of malformed frames."""
    decoder = FrameDecoder()
    return decoder.feed(data), decoder.errors


def vectors(path) -> Iterable[Tuple[str, bytes, bytes]]:
    """(name, payload, frame) rows of the shared test-vector file."""
    for line in open(path, encoding='utf-8'):
        line = line.split('#', 1)[0].strip()
        if line:
            name, payload, frame = line.split()
            yield name, bytes.fromhex(payload), bytes.fromhex(frame)


def wrapped_difference(new: int, old: int, bits: int = 32) -> int:
    """Give ``new - old`` for counters that wrap at 2**bits, as a signed number."""
    half = 1 << (bits - 1)
    return ((new - old + half) % (1 << bits)) - half


@dataclass(frozen=True)
class TelemetryStep:
    """What one telemetry frame means: the count and time steps since the previous frame.

    ``continuous`` is False on the first frame after a connection or a reset: then there is
    no previous frame of this boot to take a step from, and the odometry must re-baseline.
    """

    continuous: bool
    d_left: int = 0          # counts
    d_right: int = 0         # counts
    dt_us: int = 0           # firmware microseconds
    reset: bool = False      # this frame revealed a firmware reset


class LinkMonitor:
    """Follow the firmware through one connection: telemetry loss, resets, settings.

    Pure: fed the records in order, it says what they mean. A reset shows either as a HELLO
    with a new boot count, or as a telemetry frame that says UNCONFIGURED after the board had
    reported itself configured (the flag clears when SET_WATCHDOG arrives, so frames already
    in flight while the host configures still carry it: only a frame seen after a
    configured one counts). Either way it is counted once and ``needs_configuration`` says
    the settings must be sent again.
    """

    def __init__(self, hello: Hello):
        self.boot_count = hello.boot_count
        self.reset_cause = hello.reset_cause
        self.resets = 0
        self.telemetry = 0
        self.telemetry_this_boot = 0   # frames since the last reset (or the connection)
        self.lost_telemetry = 0
        self.needs_configuration = True
        self._configured = False
        self._counted_before_hello = False   # a reset seen in telemetry, its HELLO not yet
        self._previous: 'Telemetry | None' = None

    def configuration_sent(self) -> None:
        """Note that the host has just sent its settings."""
        self.needs_configuration = False

    def _reset(self) -> None:
        self.resets += 1
        self.telemetry_this_boot = 0
        self._configured = False
        self._previous = None
        self.needs_configuration = True

    def on_hello(self, hello: Hello) -> bool:
        """Take a HELLO; True if it reveals a reset not yet counted."""
        self.reset_cause = hello.reset_cause
        if hello.boot_count == self.boot_count:
            return False
        self.boot_count = hello.boot_count
        if self._counted_before_hello:
            self._counted_before_hello = False
            return False   # a telemetry frame already told us of this boot
        self._reset()
        return True

    def on_telemetry(self, record: Telemetry) -> TelemetryStep:
        """Take a telemetry frame; give its steps, or say that the board has reset."""
        self.telemetry += 1
        unconfigured = bool(record.flags & FLAG_UNCONFIGURED)
        reset = unconfigured and self._configured
        if reset:
            self._reset()
            self._counted_before_hello = True
        self.telemetry_this_boot += 1
        previous, self._previous = self._previous, record
        if not unconfigured:
            self._configured = True
        if previous is None:
            return TelemetryStep(continuous=False, reset=reset)
        self.lost_telemetry += (record.seq - previous.seq - 1) & 0xFF
        return TelemetryStep(True, wrapped_difference(record.left_count, previous.left_count),
                             wrapped_difference(record.right_count, previous.right_count),
                             wrapped_difference(record.micros, previous.micros) & 0xFFFFFFFF)


class FirmwareClock:
    """Map the firmware's micros() onto the host's clock, from ping round trips.

    Pure: fed each answered ping (host send and receive times, the firmware's micros in the
    PONG) and each telemetry frame's micros, it gives host-clock stamps [ns] for the moments
    the firmware read its counts. The 32-bit micros is unwrapped. The model is host =
    offset + (1 + drift) * firmware. The offset is the mean over the fastest round trips:
    the firmware read its clock after the PING's last byte reached it and before the PONG's
    first byte left, so between send + PING's wire time and receipt - PONG's wire time (the
    frames' lengths are fixed; ``byte_ns`` is one byte's time on the wire), and the middle of
    that window is the estimate; but never later than the last ``bound_frames`` telemetry
    frames allow (each was read by its arrival less its wire time), as a PONG queued behind
    a frame would make it. The drift is the slope of those frames' tightest arrivals (see
    ``_envelope_drift``), or of the round trips before the frames span a second, held within
    the tolerance of an Uno's ceramic resonator (0.5 %, ``MAX_DRIFT``). A new fit reaches
    the stamps gradually, at most ``max_slew_ns`` per stamp, so consecutive stamps keep the
    firmware's own intervals.

    Two bounds hold every stamp: a telemetry frame was read at least its own wire time
    before it arrived (a later stamp is moved back to that, counted in ``clamped``), and not
    more than ``max_lag_ns`` before (an earlier one re-anchors the mapping on the arrival).
    Before the first round trip the mapping starts that way, on the earliest-arriving
    frames; after it, ``reanchors`` counts each re-anchoring (a stall, a bad fit).
    """

    MAX_DRIFT = 0.005

    def __init__(self, byte_ns: int = 86_806, max_slew_ns: int = 100_000,
                 max_lag_ns: int = 50_000_000, samples: int = 16, bound_frames: int = 400):
        self.max_slew_ns = max_slew_ns
        self.bound_frames = bound_frames
        self.max_lag_ns = max_lag_ns
        self.samples = samples
        self._ping_wire_ns = len(encode(Ping(0))) * byte_ns
        self._pong_wire_ns = len(encode(Pong(0))) * byte_ns
        self._telemetry_wire_ns = len(encode(Telemetry(0))) * byte_ns
        self.reset()

    def reset(self) -> None:
        """Forget everything (the firmware has restarted its clock)."""
        self._last_raw: 'int | None' = None
        self._unwrapped = 0
        self._pings: List[Tuple[int, int, int]] = []   # (firmware us, host ns, rtt ns)
        # (firmware us, host ns it was read by at the latest) of the recent telemetry frames
        self._read_by: Deque[Tuple[int, int]] = deque(maxlen=self.bound_frames)
        self._offset_ns = 0.0                           # host = offset + (1 + drift) * fw
        self._drift = 0.0
        self._bias_ns = 0.0                             # still to be slewed away
        self.anchored = False
        self.fitted = False                             # a round trip has set the mapping
        self.reanchors = 0
        self.clamped = 0

    def _unwrap(self, micros: int) -> int:
        if self._last_raw is None:
            self._unwrapped = micros     # the firmware's clock since its boot, from the first
        else:
            self._unwrapped += wrapped_difference(micros, self._last_raw)
        self._last_raw = micros
        return self._unwrapped

    @property
    def firmware_us(self) -> int:
        """The firmware's clock at the last frame or PONG, unwrapped [us since its boot]."""
        return self._unwrapped

    def _base_ns(self, firmware_us: int) -> float:
        return self._offset_ns + (1.0 + self._drift) * firmware_us * 1000.0

    def _envelope_drift(self) -> 'float | None':
        """Give the drift the frames' arrivals show, or None before they span a second.

        Each frame was read by its arrival less its wire time, later by the host's latency;
        the least latency of many frames hardly varies, so the line through the tightest
        frame of the oldest quarter and that of the newest is the firmware's rate.
        """
        frames = self._read_by
        if len(frames) < 8 or frames[-1][0] - frames[0][0] < 1_000_000:
            return None
        quarter = len(frames) // 4
        old = min(itertools.islice(frames, quarter), key=lambda f: f[1] - f[0] * 1000.0)
        new = min(itertools.islice(frames, len(frames) - quarter, None),
                  key=lambda f: f[1] - f[0] * 1000.0)
        return ((new[1] - new[0] * 1000.0) - (old[1] - old[0] * 1000.0)) / (
            (new[0] - old[0]) * 1000.0)

    def on_pong(self, sent_ns: int, received_ns: int, micros: int) -> None:
        """Take an answered ping: the host's send and receive times, the PONG's micros."""
        firmware_us = self._unwrap(micros)
        earliest = sent_ns + self._ping_wire_ns
        latest = max(received_ns - self._pong_wire_ns, earliest)
        self._pings.append((firmware_us, (earliest + latest) // 2, received_ns - sent_ns))
        self._pings = self._pings[-self.samples:]
        fastest = min(rtt for _, _, rtt in self._pings)
        best = [(f, h) for f, h, rtt in self._pings if rtt <= fastest + 500_000]
        drift = self._envelope_drift()
        if drift is None and len(best) >= 2 and best[-1][0] - best[0][0] > 200_000:
            f0 = best[0][0]
            xs = [(f - f0) * 1000.0 for f, _ in best]
            ys = [h - f * 1000.0 for f, h in best]     # offset + drift * fw, per sample
            mean_x, mean_y = sum(xs) / len(xs), sum(ys) / len(ys)
            drift = (sum((x - mean_x) * (y - mean_y) for x, y in zip(xs, ys))
                     / sum((x - mean_x) ** 2 for x in xs))
        drift = self._drift if drift is None else min(max(drift, -self.MAX_DRIFT),
                                                      self.MAX_DRIFT)
        offset = sum(h - (1.0 + drift) * f * 1000.0 for f, h in best) / len(best)
        # No later than the recent frames' arrivals allow: a PONG that waited behind a frame
        # makes the fit late, and a clamp would then step the stamps back.
        offset = min([offset] + [latest - (1.0 + drift) * firmware_us * 1000.0
                                 for firmware_us, latest in self._read_by])
        if self.anchored:
            # Keep the stamps continuous: what the new fit moves is slewed in gradually.
            now_us = self._unwrapped
            self._bias_ns += self._base_ns(now_us) - (offset + (1.0 + drift) * now_us * 1000.0)
        self._offset_ns, self._drift = offset, drift
        self.anchored = self.fitted = True

    def stamp_ns(self, micros: int, received_ns: int) -> int:
        """Give the host time [ns] of a telemetry frame's micros, given when it arrived."""
        firmware_us = self._unwrap(micros)
        latest = received_ns - self._telemetry_wire_ns
        self._read_by.append((firmware_us, latest))
        if self.anchored:
            step = min(max(-self._bias_ns, -self.max_slew_ns), self.max_slew_ns)
            self._bias_ns += step
            stamp = self._base_ns(firmware_us) + self._bias_ns
            if stamp > latest:
                # Read before it was sent: the mapping runs late. Move it back that much.
                self._offset_ns -= stamp - latest
                self.clamped += 1
                return int(latest)
            if stamp >= received_ns - self.max_lag_ns:
                return int(stamp)
            self.reanchors += int(self.fitted)
        self._offset_ns = latest - (1.0 + self._drift) * firmware_us * 1000.0
        self._bias_ns = 0.0
        self.anchored = True
        return int(latest)


class MonotonicStamps:
    """Stamps that never go back: what the mapping corrects is slewed in, never stepped.

    Pure. Fed each raw stamp [ns] (FirmwareClock's, moved onto the node's clock), it gives
    one that is later than the last by at least ``min_step_ns``: a raw stamp at or before
    the last (a clamp, a re-anchoring, the host clock's own step) is moved just after it,
    and the difference is then worked off by at most ``slew`` of each raw interval, so
    consecutive stamps keep at least (1 - slew) of the raw intervals and rejoin the raw
    stamps. A raw jump forward is slewed the same way (at most 1 + slew of the interval).
    """

    def __init__(self, min_step_ns: int = 1000, slew: float = 0.1):
        self.min_step_ns = min_step_ns
        self.slew = slew
        self._last_raw: 'int | None' = None
        self._last: 'int | None' = None
        self.corrected = 0                 # how many stamps were moved off their raw value

    def __call__(self, raw_ns: int) -> int:
        """Give the stamp to publish for ``raw_ns``."""
        if self._last is None:
            stamp = raw_ns
        else:
            interval = max(raw_ns - self._last_raw, 0)
            offset = self._last - self._last_raw           # what is still to work off
            budget = int(self.slew * interval)
            offset -= min(max(offset, -budget), budget)
            stamp = max(raw_ns + offset, self._last + self.min_step_ns)
        self.corrected += int(stamp != raw_ns)
        self._last_raw, self._last = raw_ns, stamp
        return stamp
