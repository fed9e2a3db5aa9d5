"""The firmware's safety timing and its budget, measured in simavr by the harness.

    python -m bench.bench_firmware [--trials 20] [--speed-seconds 10]

1. Watchdog stop latency: SET_DUTY once, then only pings and echoed telemetry; the time from
   the SET_DUTY frame's last byte at the UART to both PWM outputs at zero, in simulated time
   (min / median / max over the trials), for watchdog settings of 50, 200 and 1000 ms.
2. Cycles per encoder edge (the INT0 interrupt, from vector entry to RETI) and the firmware's
   CPU share with telemetry and SET_DUTY both at 200 Hz and both wheels near full speed:
   interrupts plus the main loop's busy passes (GPIOR0), over total cycles.
3. Flash, static RAM and the peak stack (the free RAM is painted at boot; the harness finds
   how deep the stack reached).
4. The harness's own speed: simulated seconds per wall second unpaced (``--fast``), the
   firmware idle and the wheels at rest; above 1 it can keep real time.
All times are the firmware's own (simulated cycles or its micros()), never the wall clock.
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
from firmware_helpers import build, first_stop_after, Harness  # noqa: E402,I100

VECTOR_NAMES = {1: 'INT0 (left A)', 2: 'INT1 (right A)', 4: 'PCINT1 (B, x4)',
                7: 'TIMER2_COMPA (1 kHz tick)', 16: 'TIMER0_OVF (millis)',
                18: 'USART_RX', 19: 'USART_UDRE'}


def _read(port, decoder, seconds):
    records = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        records += decoder.feed(port.read(512))
    return records


def wait_until_up(port, seconds=10.0):
    """Wait (bounded) for the firmware's HELLO: bytes sent while it boots are lost."""
    decoder = protocol.FrameDecoder()
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        port.write(protocol.encode(protocol.HelloRequest(0)))
        if any(isinstance(record, protocol.Hello) for record in _read(port, decoder, 0.05)):
            return
    raise RuntimeError(f'the firmware in simavr did not answer HELLO within {seconds:g} s')


def watchdog_latency(harness, port, watchdog_ms, trials):
    """Stop latencies [ms] of ``trials`` runs at one watchdog setting."""
    decoder = protocol.FrameDecoder()
    port.write(protocol.encode(protocol.SetWatchdog(1, watchdog_ms)))
    latencies = []
    for trial in range(trials):
        port.write(protocol.encode(protocol.SetDuty(trial, 5000, 5000)))
        _read(port, decoder, 0.03)
        start = time.monotonic()
        while True:          # pings and echoes until the motors have stopped
            port.write(protocol.encode(protocol.Ping(trial, trial))
                       + protocol.encode(protocol.Telemetry(0, flags=0)))
            _read(port, decoder, 0.01)
            _, pwm, received = harness.snapshot()
            sent = [f.sim_us for f in received if isinstance(f.record, protocol.SetDuty)][-1]
            stop = first_stop_after(pwm, sent)
            if stop is not None or time.monotonic() - start > 30:
                break
        if stop is None:
            raise RuntimeError(f'watchdog {watchdog_ms} ms: the motors did not stop within 30 s '
                               'of wall time after the last SET_DUTY')
        latencies.append((stop.sim_us - sent) / 1000)
        _read(port, decoder, 0.02)
    return latencies


def profile(harness, port):
    """Profiling counters over about one simulated second at 200 Hz, both wheels driven."""
    decoder = protocol.FrameDecoder()
    port.write(protocol.encode(protocol.SetTelemetryRate(1, 200)))
    for seq in range(60):                        # spin both wheels up
        port.write(protocol.encode(protocol.SetDuty(seq, 10000, 10000)))
        _read(port, decoder, 0.01)
    harness.profile()
    telemetry = []
    seq = 0
    while not telemetry or telemetry[-1].micros - telemetry[0].micros < 1_000_000:
        port.write(protocol.encode(protocol.SetDuty(seq & 0xFF, 10000, 10000)))
        seq += 1
        telemetry += [r for r in _read(port, decoder, 0.005)
                      if isinstance(r, protocol.Telemetry)]
    stats = harness.profile()
    span_s = (telemetry[-1].micros - telemetry[0].micros) * 1e-6
    return stats, len(telemetry) / span_s, seq / span_s


def harness_speed(folder: Path, seconds: float) -> float:
    """Measure the unpaced harness: simulated seconds per wall second over ``seconds``."""
    harness = Harness(folder / 'fast-link', fast=True)
    started = time.monotonic()
    harness.start()
    time.sleep(seconds)
    harness.stop()
    return float(harness.stats[-1]['sim_us']) * 1e-6 / (time.monotonic() - started)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--trials', type=int, default=20)
    parser.add_argument('--speed-seconds', type=float, default=10.0)
    args = parser.parse_args()
    sizes = build()
    with tempfile.TemporaryDirectory() as folder:
        harness = Harness(Path(folder) / 'link').start()
        try:
            port = serial.Serial(str(harness.link), 115200, timeout=0.002)
            wait_until_up(port)
            print('| watchdog_ms | stop after the last SET_DUTY: min / median / max [ms] |')
            print('|---|---|')
            for watchdog_ms in (50, 200, 1000):
                values = watchdog_latency(harness, port, watchdog_ms, args.trials)
                print(f'| {watchdog_ms} | {min(values):.2f} / {statistics.median(values):.2f}'
                      f' / {max(values):.2f} ({len(values)} trials) |', flush=True)
            stats, telemetry_hz, command_hz = profile(harness, port)
            port.close()
        finally:
            harness.stop()
    cycles = int(stats['cycles'])
    busy = int(stats['loop_busy'])
    isr_total = 0
    print(f'\nTelemetry {telemetry_hz:.0f} Hz, SET_DUTY {command_hz:.0f} Hz (firmware time), '
          'both wheels near full speed:\n')
    print('| interrupt | count per s | cycles each | CPU share |')
    print('|---|---|---|---|')
    seconds = cycles / 16e6
    for vector, name in VECTOR_NAMES.items():
        if f'vector{vector}' not in stats:
            continue
        count, spent = map(int, stats[f'vector{vector}'].split(':'))
        isr_total += spent
        print(f'| {name} | {count / seconds:.0f} | {spent / count:.0f} | '
              f'{100 * spent / cycles:.2f} % |')
    print(f'| main loop, busy passes | | | {100 * busy / cycles:.2f} % |')
    print(f'| **total** | | | **{100 * (isr_total + busy) / cycles:.1f} %** |')
    stack = int(stats['stack_peak'])
    print(f'\nflash {sizes["flash"]} bytes (of 32256); RAM {sizes["ram"]} bytes static + '
          f'{stack} bytes peak stack = {sizes["ram"] + stack} bytes (of 2048)')
    with tempfile.TemporaryDirectory() as folder:
        speed = harness_speed(Path(folder), args.speed_seconds)
    print(f'\nharness unpaced, firmware idle, wheels at rest: {speed:.2f} simulated seconds '
          f'per wall second ({args.speed_seconds:g} s)')


if __name__ == '__main__':
    main()
