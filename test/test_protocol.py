"""The serial protocol's Python codec, against the vectors the C codec is tested with too."""

import struct

import pytest

from conftest import REPO
from wmr_control import protocol
from wmr_control.protocol import (cobs_decode, cobs_encode, crc16, decode, decode_stream,
                                  encode, FrameDecoder, ProtocolError, SetDuty, Telemetry)

VECTORS = list(protocol.vectors(REPO / 'firmware' / 'protocol_vectors.txt'))


def test_crc16_is_ccitt_false():
    assert crc16(b'123456789') == 0x29B1
    assert crc16(b'') == 0xFFFF


@pytest.mark.parametrize('name, data, wire', [v for v in VECTORS if v[0].startswith('cobs')],
                         ids=lambda value: value if isinstance(value, str) else None)
def test_cobs_published_examples(name, data, wire):
    assert cobs_encode(data) + b'\x00' == wire
    assert cobs_decode(wire[:-1]) == data


@pytest.mark.parametrize('name, payload, wire', [v for v in VECTORS if v[0].startswith('frame')],
                         ids=lambda value: value if isinstance(value, str) else None)
def test_frames_match_the_shared_vectors(name, payload, wire):
    record = decode(wire[:-1])
    assert record.payload() == payload
    assert encode(record) == wire


def test_every_message_type_has_a_vector():
    names = {type(decode(wire[:-1])).__name__ for name, _, wire in VECTORS
             if name.startswith('frame')}
    assert names == {cls.__name__ for cls in protocol.RECORDS.values()}


def test_telemetry_layout_is_the_documented_one():
    record = Telemetry(1, micros=10, left_count=-2, right_count=3, left_duty=-100,
                       right_duty=200, flags=5, frame_errors=6, last_command_seq=7)
    body = struct.pack('<IiihhBHB', 10, -2, 3, -100, 200, 5, 6, 7)
    assert record.payload() == bytes([1, 0x82, 1]) + body


def test_duty_is_clamped_and_scaled():
    assert SetDuty.from_duty(0, 0.25, -2.0) == SetDuty(0, 2500, -10000)


@pytest.mark.parametrize('frame, message', [
    (b'\x05\x01', 'COBS'),
    (cobs_encode(b'\x01\x01\x00\x00'), 'too short'),
    (cobs_encode(b'\x01\x05\x04\x01\x02\x03\x04\x00\x00'), 'CRC'),
])
def test_bad_frames_are_named(frame, message):
    with pytest.raises(ProtocolError, match=message):
        decode(frame)


def test_version_type_and_length_are_checked():
    def framed(payload):
        return cobs_encode(payload + struct.pack('<H', crc16(payload)))
    with pytest.raises(ProtocolError, match='protocol version 2'):
        decode(framed(bytes([2, 0x05, 0, 1, 2, 3, 4])))
    with pytest.raises(ProtocolError, match='unknown message type 0x7f'):
        decode(framed(bytes([1, 0x7F, 0])))
    with pytest.raises(ProtocolError, match='SetDuty body is 3 bytes, expected 4'):
        decode(framed(bytes([1, 0x01, 0, 1, 2, 3])))


def test_random_bytes_never_make_a_frame(rng):
    data = rng.integers(0, 256, 500_000, dtype=int).astype('uint8')
    data[rng.random(data.size) < 1 / 40] = 0
    records, errors = decode_stream(bytes(data))
    assert records == [] and errors > 1000


def test_damaged_frames_are_counted_and_the_next_good_one_decodes(rng):
    good = [wire for name, _, wire in VECTORS if name.startswith('frame')]
    decoder = FrameDecoder()
    for _ in range(3000):
        frame = bytearray(good[rng.integers(len(good))])
        if rng.random() < 0.5:
            frame = frame[:rng.integers(1, len(frame) - 1)] + b'\x00'      # truncated
        else:
            position = rng.integers(len(frame) - 1)                        # corrupted,
            flip = int(rng.integers(1, 256))                                # never into a
            while frame[position] ^ flip == 0:                              # delimiter
                flip = int(rng.integers(1, 256))
            frame[position] ^= flip
        errors_before = decoder.errors
        assert decoder.feed(bytes(frame)) == []
        assert decoder.errors == errors_before + 1
        follow = good[rng.integers(len(good))]
        assert decoder.feed(follow) == [decode(follow[:-1])]


def test_an_overlong_frame_is_one_error():
    decoder = FrameDecoder()
    assert decoder.feed(b'\x07' * 500 + b'\x00') == [] and decoder.errors == 1
