"""The serial protocol between the host and the Arduino firmware (docs/PROTOCOL.md).

Pure: bytes in, typed records out, and back; pyserial lives only in the serial_bridge node.
A frame on the wire is COBS(payload + CRC-16) followed by one 0x00 byte, where

    payload = version:u8, type:u8, seq:u8, body (little-endian fields, per type)
    CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over the payload, appended little-endian.

The firmware's C codec (firmware/protocol.c) implements the same; both are tested against
firmware/protocol_vectors.txt.
"""

from dataclasses import dataclass, fields
import struct
from typing import ClassVar, Dict, Iterable, List, Optional, Tuple, Type

from wmr_control.errors import WmrError

PROTOCOL_VERSION = 1
MAX_PAYLOAD = 32
DUTY_SCALE = 10000          # duty travels as int16 in [-10000, 10000]

FLAG_WATCHDOG = 0x01        # no valid command within the watchdog timeout: motors off
FLAG_ESTOP = 0x02           # e-stop engaged: motors off until released
FLAG_FRAME_ERROR = 0x04     # a malformed frame arrived since the last telemetry


class ProtocolError(WmrError, ValueError):
    """A frame that is not valid: bad COBS, CRC, version, type or length."""


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (check value of b'123456789': 0x29B1)."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: the result has no 0x00 byte."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of cobs_encode; raises ProtocolError on a malformed block."""
    out = bytearray()
    index = 0
    while index < len(data):
        code = data[index]
        end = index + code
        if code == 0 or end > len(data):
            raise ProtocolError('COBS: a block code points past the end of the frame')
        block = data[index + 1:end]
        if 0 in block:
            raise ProtocolError('COBS: a zero byte inside a block')
        out += block
        index = end
        if code < 255 and index < len(data):
            out.append(0)
    return bytes(out)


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
        """version, type, seq and the body."""
        return struct.pack('<BBB' + self.FORMAT, PROTOCOL_VERSION, self.TYPE, self.seq & 0xFF,
                           *self.body())


@dataclass(frozen=True)
class SetDuty(Record):
    """Host -> robot: PWM duty per wheel, in 1/10000 (sign = direction)."""

    TYPE: ClassVar[int] = 0x01
    FORMAT: ClassVar[str] = 'hh'
    left: int = 0
    right: int = 0

    @staticmethod
    def from_duty(seq: int, left: float, right: float) -> 'SetDuty':
        """Clamp duties in [-1, 1] and scale them to the wire's integers."""
        def scale(duty):
            return int(round(max(-1.0, min(1.0, duty)) * DUTY_SCALE))
        return SetDuty(seq, scale(left), scale(right))


@dataclass(frozen=True)
class SetTelemetryRate(Record):
    """Host -> robot: telemetry frames per second (0: off)."""

    TYPE: ClassVar[int] = 0x02
    FORMAT: ClassVar[str] = 'H'
    rate_hz: int = 100


@dataclass(frozen=True)
class SetWatchdog(Record):
    """Host -> robot: motors off if no valid command comes for this long [ms]."""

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
    """Host -> robot: answered by Pong with the same token."""

    TYPE: ClassVar[int] = 0x05
    FORMAT: ClassVar[str] = 'I'
    token: int = 0


@dataclass(frozen=True)
class HelloRequest(Record):
    """Host -> robot: please say Hello (when the port opened without a reset)."""

    TYPE: ClassVar[int] = 0x06


@dataclass(frozen=True)
class Hello(Record):
    """Robot -> host, after a reset or on request: who it is and how it is set."""

    TYPE: ClassVar[int] = 0x81
    FORMAT: ClassVar[str] = 'BHHB'
    protocol_version: int = PROTOCOL_VERSION
    telemetry_hz: int = 100
    watchdog_ms: int = 200
    driver: int = 0  # 0: TB6612FNG, 1: L298N


@dataclass(frozen=True)
class Telemetry(Record):
    """Robot -> host: encoder counts, time, applied duty, status."""

    TYPE: ClassVar[int] = 0x82
    FORMAT: ClassVar[str] = 'IiihhBHB'
    micros: int = 0
    left_count: int = 0
    right_count: int = 0
    left_duty: int = 0
    right_duty: int = 0
    flags: int = 0
    frame_errors: int = 0
    last_command_seq: int = 0


@dataclass(frozen=True)
class Pong(Record):
    """Robot -> host: the answer to Ping."""

    TYPE: ClassVar[int] = 0x85
    FORMAT: ClassVar[str] = 'I'
    token: int = 0


RECORDS: Dict[int, Type[Record]] = {cls.TYPE: cls for cls in (
    SetDuty, SetTelemetryRate, SetWatchdog, EStop, Ping, HelloRequest, Hello, Telemetry, Pong)}


def encode(record: Record) -> bytes:
    """Encode ``record`` as the bytes on the wire, delimiter included."""
    payload = record.payload()
    return cobs_encode(payload + struct.pack('<H', crc16(payload))) + b'\x00'


def decode(frame: bytes) -> Record:
    """Decode one frame (COBS bytes without the delimiter) into a record."""
    data = cobs_decode(frame)
    if len(data) < 5:
        raise ProtocolError(f'frame too short ({len(data)} bytes)')
    payload, (crc,) = data[:-2], struct.unpack('<H', data[-2:])
    if crc16(payload) != crc:
        raise ProtocolError('CRC mismatch')
    version, kind, seq = payload[0], payload[1], payload[2]
    if version != PROTOCOL_VERSION:
        raise ProtocolError(f'protocol version {version}, this end speaks {PROTOCOL_VERSION}')
    cls = RECORDS.get(kind)
    if cls is None:
        raise ProtocolError(f'unknown message type 0x{kind:02x}')
    size = struct.calcsize('<' + cls.FORMAT)
    if len(payload) - 3 != size:
        raise ProtocolError(f'{cls.__name__} body is {len(payload) - 3} bytes, expected {size}')
    return cls(seq, *struct.unpack('<' + cls.FORMAT, payload[3:]))


class FrameDecoder:
    """Split a byte stream into records; count (and skip) what is malformed."""

    def __init__(self, max_frame: int = 2 * MAX_PAYLOAD):
        self.max_frame = max_frame
        self._buffer = bytearray()
        self.errors = 0
        self._overflow = False

    def feed(self, data: bytes) -> List[Record]:
        """Take ``data``; give the records it completes, in order."""
        records = []
        for byte in data:
            if byte != 0:
                if len(self._buffer) < self.max_frame:
                    self._buffer.append(byte)
                else:
                    self._overflow = True
                continue
            if self._buffer or self._overflow:
                record = self._finish()
                if record is not None:
                    records.append(record)
        return records

    def _finish(self) -> Optional[Record]:
        frame, overflow = bytes(self._buffer), self._overflow
        self._buffer.clear()
        self._overflow = False
        if overflow:
            self.errors += 1
            return None
        try:
            return decode(frame)
        except ProtocolError:
            self.errors += 1
            return None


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
