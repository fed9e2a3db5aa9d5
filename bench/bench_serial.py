"""The serial link to the firmware (running in simavr under the harness).

1. Command-to-telemetry round trip over the pty: Ping -> Pong, median and p99 (wall time:
   it includes simavr, which runs slower than real time on a small machine).
2. Telemetry and commands at the same rate R at 115200 baud, for 5 s of wall time: the
   telemetry received against what R Hz gives over the firmware's own clock (micros), lost
   telemetry (gaps in its sequence numbers), frame errors, and the echoed last SET_DUTY.
3. Flash and RAM of the firmware (avr-size).

    python -m bench.bench_serial [--pings 500] [--seconds 5]
"""

import argparse
from pathlib import Path
import statistics
import sys
import tempfile
import time

import serial

from wmr_control.io import protocol

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from firmware_helpers import build, Harness  # noqa: E402,I100 (the tests' build and harness)


def round_trips(link, count=500):
    decoder = protocol.FrameDecoder()
    times = []
    for token in range(count):
        sent = time.perf_counter()
        link.write(protocol.encode(protocol.Ping(token & 0xFF, token)))
        deadline = sent + 0.5
        while time.perf_counter() < deadline:
            records = decoder.feed(link.read(64))
            if any(isinstance(r, protocol.Pong) and r.token == token for r in records):
                times.append((time.perf_counter() - sent) * 1e3)
                break
        time.sleep(0.002)
    return times


def rate_test(link, rate_hz, seconds=5.0):
    decoder = protocol.FrameDecoder()
    link.write(protocol.encode(protocol.SetTelemetryRate(0, rate_hz)))
    time.sleep(0.2)
    # Take whatever is queued (frames from before this rate) until the link is quiet for a
    # moment; the decoder then starts at a delimiter, since every frame begins with one.
    deadline = time.perf_counter() + 5.0
    quiet_since = time.perf_counter()
    while time.perf_counter() - quiet_since < 0.005 and time.perf_counter() < deadline:
        if link.read(4096):
            quiet_since = time.perf_counter()
    telemetry = []
    sent = 0
    start = time.perf_counter()
    next_send = start
    while time.perf_counter() - start < seconds:
        now = time.perf_counter()
        if now >= next_send:
            link.write(protocol.encode(protocol.SetDuty(sent & 0xFF, 1000, 1000)))
            sent += 1
            next_send += 1.0 / rate_hz
        telemetry += [r for r in decoder.feed(link.read(4096))
                      if isinstance(r, protocol.Telemetry)]
    time.sleep(0.1)
    telemetry += [r for r in decoder.feed(link.read(65536))
                  if isinstance(r, protocol.Telemetry)]
    gaps = sum((b.seq - a.seq - 1) & 0xFF for a, b in zip(telemetry, telemetry[1:]))
    expected = rate_hz * (telemetry[-1].micros - telemetry[0].micros) * 1e-6 + 1
    return {'sent': sent, 'telemetry': len(telemetry), 'expected_telemetry': expected,
            'lost_telemetry': gaps, 'host_frame_errors': decoder.errors,
            'firmware_frame_errors': telemetry[-1].frame_errors - telemetry[0].frame_errors,
            'last_echo_ok': telemetry[-1].last_duty_seq == (sent - 1) & 0xFF}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--pings', type=int, default=500)
    parser.add_argument('--seconds', type=float, default=5.0, help='of each rate test')
    args = parser.parse_args()
    sizes = build()
    with tempfile.TemporaryDirectory() as folder:
        harness = Harness(Path(folder) / 'link').start()
        try:
            link = serial.Serial(str(harness.link), 115200, timeout=0.0005)
            times = round_trips(link, args.pings)
            times.sort()
            p99 = times[int(len(times) * 0.99)]
            print(f'Ping -> Pong round trip over the pty, {len(times)} of {args.pings}: median '
                  f'{statistics.median(times):.2f} ms, p99 {p99:.2f} ms, max {times[-1]:.2f} ms')
            print('| rate [Hz] both ways | commands sent | telemetry received (expected by '
                  'the firmware clock) | telemetry lost | frame errors host / firmware | '
                  'last SET_DUTY echoed |')
            print('|---|---|---|---|---|---|')
            for rate in (100, 200, 250):
                result = rate_test(link, rate, args.seconds)
                print(f'| {rate} | {result["sent"]} | {result["telemetry"]} '
                      f'({result["expected_telemetry"]:.0f}) | {result["lost_telemetry"]} | '
                      f'{result["host_frame_errors"]} / {result["firmware_frame_errors"]} | '
                      f'{"yes" if result["last_echo_ok"] else "no"} |',
                      flush=True)
            link.close()
        finally:
            harness.stop()
    print(f'firmware: flash {sizes["flash"]} bytes, RAM {sizes["ram"]} bytes static')


if __name__ == '__main__':
    main()
