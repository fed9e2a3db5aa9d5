"""The firmware: it builds and fits, and keeps the protocol's promises.

Its codec passes the shared vectors on the host; in simavr it honours the watchdog, survives
bad bytes, answers pings and obeys the e-stop.
"""

import subprocess
import time

import pytest
import serial

from firmware_helpers import build, FIRMWARE, Harness
from wmr_control import protocol


@pytest.fixture(scope='module')
def sizes():
    return build()


def test_firmware_builds_and_fits_the_targets(sizes):
    assert (FIRMWARE / 'build' / 'wmr_firmware.hex').is_file()
    assert sizes['flash'] < 8 * 1024
    assert sizes['ram'] < 512


def test_the_l298n_pin_map_builds_too(tmp_path):
    result = subprocess.run(['make', '-C', str(FIRMWARE), f'BUILD={tmp_path}', 'DRIVER=L298N'],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert 'flash:' in result.stdout


def test_c_codec_passes_the_shared_vectors_and_the_fuzzing_on_the_host():
    result = subprocess.run(['make', '-s', '-C', str(FIRMWARE), 'test'], capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.strip().endswith(' passed, 0 failed')


class Link:
    """A raw pyserial connection to the harness, speaking the protocol."""

    def __init__(self, path):
        self.port = serial.Serial(str(path), 115200, timeout=0.01)
        self.decoder = protocol.FrameDecoder()
        self.seq = 0

    def send(self, record):
        self.port.write(protocol.encode(record))

    def telemetry(self, seconds):
        """Telemetry records received within ``seconds``, with host arrival times."""
        records = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            for record in self.decoder.feed(self.port.read(512)):
                if isinstance(record, protocol.Telemetry):
                    records.append((time.monotonic(), record))
        return records


@pytest.fixture
def link(sizes, tmp_path):
    harness = Harness(tmp_path / 'link').start()
    connection = Link(harness.link)
    yield connection
    connection.port.close()
    harness.stop()


def test_watchdog_stops_the_motors_within_its_timeout(link):
    for _ in range(20):
        link.send(protocol.SetDuty(1, 6000, 6000))
        records = link.telemetry(0.02)
        if records and records[-1][1].left_duty == 6000:
            break
    else:
        pytest.fail('the firmware never applied the duty')
    assert not records[-1][1].flags & protocol.FLAG_WATCHDOG
    last_command = time.monotonic()
    records = link.telemetry(0.6)
    stopped = [arrival for arrival, record in records
               if record.left_duty == 0 and record.flags & protocol.FLAG_WATCHDOG]
    assert stopped, 'the watchdog never tripped'
    # 200 ms timeout; telemetry every 10 ms, and some slack for the host side.
    assert stopped[0] - last_command < 0.2 + 0.06
    assert all(record.left_duty == 0 for arrival, record in records if arrival >= stopped[0])


def test_corrupted_and_dropped_bytes_are_counted_and_survived(link):
    link.send(protocol.SetDuty(1, 1000, 1000))
    before = link.telemetry(0.1)[-1][1].frame_errors
    good = protocol.encode(protocol.SetDuty(2, 3000, -3000))
    corrupted = bytearray(good)
    corrupted[3] ^= 0x40
    link.port.write(b'\x13\x37\xff\x00')        # noise
    link.port.write(bytes(corrupted))           # a flipped bit
    link.port.write(good[:5] + b'\x00')         # bytes dropped
    link.port.write(good)                       # and then a good frame
    records = link.telemetry(0.15)
    assert records[-1][1].frame_errors == before + 3
    assert (records[-1][1].left_duty, records[-1][1].right_duty) == (3000, -3000)
    assert any(record.flags & protocol.FLAG_FRAME_ERROR for _, record in records)


def test_ping_and_e_stop(link):
    link.send(protocol.Ping(1, 0xC0FFEE))
    deadline = time.monotonic() + 1.0
    pong = None
    while pong is None and time.monotonic() < deadline:
        for record in link.decoder.feed(link.port.read(256)):
            if isinstance(record, protocol.Pong):
                pong = record
    assert pong is not None and pong.token == 0xC0FFEE
    link.send(protocol.EStop(2, 1))
    link.send(protocol.SetDuty(3, 5000, 5000))
    records = link.telemetry(0.1)
    assert records[-1][1].flags & protocol.FLAG_ESTOP and records[-1][1].left_duty == 0
    link.send(protocol.EStop(4, 0))
    link.send(protocol.SetDuty(5, 5000, 5000))
    records = link.telemetry(0.1)
    assert records[-1][1].left_duty == 5000
