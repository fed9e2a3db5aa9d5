"""bringup: check a robot's wiring before its first run, and undo what parameters can.

    bringup --port /dev/ttyACM0 [--params-file my_robot.yaml] [--write bringup.yaml]
    bringup --backend sim --fault motor_reversed:left       # the simulated robot, miswired

With the wheels lifted (it asks first), each motor channel is driven alone: a slow ramp
(where the wheel starts: the dead band), then a short pulse forwards and one backwards, at
low duty (each wheel turns about a turn and a half in all). After each pulse it asks which
wheel turned and which way; the simulated robot answers from its truth. From that and the
encoders' counts it names, per wheel: a motor's leads or an encoder's A/B reversed, motors
or encoders swapped left/right, an encoder that gives no counts, a motor that does not
turn, counts per turn off the configured ones (x2 or x4 decoding), and the battery against
the configured voltage (where the firmware measures it), each with its fix in one line.

What parameters can undo (serial_bridge's ``wiring.*`` and ``encoder.counts_per_rev``) it
checks again with them, then writes them with the robot's parameters into ``--write`` (the
params file to give the tracker: ``-p params_file:=bringup.yaml``). Exit 0: the robot passes
(as it is, or with the corrections written); 1: something needs your hands (rewiring, a dead
encoder), nothing written; 2: bad arguments, or no answer from the robot. The motors stop at
the end, on any error and on Ctrl-C.
"""

import argparse
import math
from pathlib import Path
import sys
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import yaml

from wmr_control.core.motor import MotorParams
from wmr_control.core.wiring import diagnose, Diagnosis, Finding, Pulse, WHEELS, Wiring
from wmr_control.errors import InvalidParameterError, WmrError
from wmr_control.ros import params as ros_params

#: The ramp that finds where each wheel starts: 0 to this duty in RAMP_S.
RAMP_DUTY = 0.3
RAMP_S = 1.5
#: Counts that say the wheel has started.
START_COUNTS = 3
PULSE_DUTY = 0.35
PULSE_S = 0.4
REST_S = 0.3
#: Before each wheel's ramp the robot is at rest: no count changes for SETTLE_S.
SETTLE_S = 0.1
SETTLE_MAX_S = 2.0
SAMPLE_S = 0.01
#: A battery this far off the configured voltage is said [share].
BATTERY_TOLERANCE = 0.1
CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'wmr_control.yaml'

#: (time [s], left channel's counts, right channel's counts)
Sample = Tuple[float, int, int]
ANSWERS = {'lf': ('left', 1), 'lb': ('left', -1), 'rf': ('right', 1), 'rb': ('right', -1),
           'n': None}


class SimulatedRobot:
    """The simulated robot (wmr_sim's Plant) on its wheels, wired with ``faults``.

    Its eye is the plant's truth: which true wheel angle changed most over a pulse.
    """

    def __init__(self, robot, motor: MotorParams, counts_per_rev: int, faults=()):
        from wmr_sim.plant import EncoderParams, Plant, PlantParams
        self.plant = Plant(PlantParams(robot=robot, motor=motor),
                           encoder=EncoderParams(counts_per_rev=counts_per_rev),
                           faults=faults)
        self.battery_V: Optional[float] = motor.battery_voltage_V
        self._angles = self.plant.wheel_angles_rad
        self.driven_s = 0.0                # how long it has been driven [s]
        self.most_turns = 0.0              # the most a wheel has turned from its start [turns]

    def drive(self, duty: Callable[[float], Tuple[float, float]], seconds: float,
              until: Callable[[List[Sample]], bool] = lambda samples: False) -> List[Sample]:
        """Drive the (left, right) channel duties ``duty(t)`` for ``seconds``: the samples.

        It ends sooner where ``until(samples)`` says so.
        """
        samples: List[Sample] = []
        steps = int(round(seconds / SAMPLE_S))
        for k in range(steps):
            if samples and until(samples):
                steps = k
                break
            left, right = duty(k * SAMPLE_S)
            for _ in range(10):
                self.plant.step(SAMPLE_S / 10, right, left)
            right_count, left_count = self.plant.encoder_ticks()
            samples.append(((k + 1) * SAMPLE_S, left_count, right_count))
            self.most_turns = max(self.most_turns, *(
                abs(angle) / (2.0 * math.pi) for angle in self.plant.wheel_angles_rad))
        self.driven_s += steps * SAMPLE_S
        return samples

    def mark(self) -> None:
        """Remember the wheels' true angles: what ``seen`` compares with."""
        self._angles = self.plant.wheel_angles_rad

    def seen(self, question: str) -> Optional[Tuple[str, int]]:
        """Say which wheel turned since ``mark`` and which way (None: neither did)."""
        right, left = (now - then for now, then in zip(self.plant.wheel_angles_rad,
                                                       self._angles))
        wheel, turned = ('left', left) if abs(left) >= abs(right) else ('right', right)
        return None if abs(turned) < 0.2 else (wheel, 1 if turned > 0 else -1)

    def stop(self) -> None:
        """Nothing to stop: the simulation ends with the command."""


class SerialRobot:
    """The robot on its serial link (serial_bridge's SerialLink): its eye is the user's."""

    def __init__(self, port: str, baud: int, connect_s: float, ask: Callable[[str], str]):
        import logging
        from wmr_control.io import protocol
        from wmr_control.nodes.serial_bridge import SerialLink
        self.protocol = protocol
        self._seq = 0
        self._ask = ask
        self.battery_V: Optional[float] = None
        # The link's own words stay in: what went wrong is said once, in bringup's error.
        quiet = logging.getLogger('wmr_control.bringup.link')
        quiet.addHandler(logging.NullHandler())
        quiet.propagate = False
        self.link = SerialLink(port, baud, hello_timeout_s=3.0, link_timeout_s=0.5,
                               reconnect_period_s=0.2, on_connect=self._configuration,
                               logger=quiet)
        self.link.start()
        deadline = time.monotonic() + connect_s
        while not self.link.connected:
            if time.monotonic() > deadline:
                self.link.stop()
                raise LinkError(f'no answer from the firmware on {port} within {connect_s:g} s'
                                f' ({self.link.last_error or "no HELLO"}): is it flashed with '
                                'firmware/wmr_firmware, plugged in, and the port right?')
            time.sleep(0.05)

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _configuration(self, _hello):
        protocol = self.protocol
        return [protocol.SetTelemetryRate(self._next_seq(), int(round(1.0 / SAMPLE_S))),
                protocol.SetStopMode(self._next_seq(), protocol.STOP_MODES.index('brake')),
                protocol.SetWatchdog(self._next_seq(), 200)]

    def drive(self, duty: Callable[[float], Tuple[float, float]], seconds: float,
              until: Callable[[List[Sample]], bool] = lambda samples: False) -> List[Sample]:
        """Drive the (left, right) channel duties ``duty(t)`` for ``seconds``: the samples.

        It ends sooner where ``until(samples)`` says so.
        """
        protocol = self.protocol
        samples: List[Sample] = []
        start = time.monotonic()
        first_us: Optional[int] = None
        self.link.inbox.clear()
        while True:
            t = time.monotonic() - start
            if not self.link.connected:
                raise LinkError(f'the link went down during bringup: {self.link.last_error}')
            if t >= seconds or (samples and until(samples)):
                break
            self.link.send_duty(protocol.SetDuty.from_duty(self._next_seq(), *duty(t)))
            time.sleep(SAMPLE_S)
            while self.link.inbox:
                _, record = self.link.inbox.popleft()
                if isinstance(record, protocol.Telemetry):
                    first_us = record.micros if first_us is None else first_us
                    since_us = (record.micros - first_us) & 0xFFFFFFFF    # micros wraps
                    samples.append((since_us * 1e-6, record.left_count, record.right_count))
                    if record.battery_mv:
                        self.battery_V = record.battery_mv * 1e-3
        return samples

    def mark(self) -> None:
        """Nothing to remember: the user watches."""

    def seen(self, question: str) -> Optional[Tuple[str, int]]:
        """Ask the user which wheel turned, and which way."""
        while True:
            answer = self._ask(question).strip().lower()
            if answer in ANSWERS:
                return ANSWERS[answer]
            sys.stderr.write(f'  answer one of {", ".join(ANSWERS)}\n')

    def stop(self) -> None:
        """Zero duty, confirmed by the firmware, then close the port."""
        self.link.stop(self.protocol.SetDuty(self._next_seq(), 0, 0))


class LinkError(WmrError, RuntimeError):
    """The robot did not answer on its link."""


def _pulses(robot, wiring: Wiring, say: Callable[[str], None]) -> Tuple[List[Pulse], float]:
    """Drive each wheel alone (through ``wiring``): its ramp and pulses; the most it turned.

    Gives the pulses (by wheel: each channel as ``wiring`` maps it) and the largest count
    excursion of any wheel from its start [counts].
    """
    pulses = []
    samples_all: List[Sample] = []

    def by_wheel(samples: List[Sample]) -> List[Sample]:
        return [(t, *wiring.wheel_counts(left, right)) for t, left, right in samples]
    for wheel in WHEELS:
        index = WHEELS.index(wheel)

        def alone(duty: float) -> Tuple[float, float]:
            return wiring.channel_duties(*((duty, 0.0) if index == 0 else (0.0, duty)))
        say(f'{wheel} wheel: ramp to duty {RAMP_DUTY:g}, then {PULSE_S:g} s at '
            f'+-{PULSE_DUTY:g}')
        samples_all += by_wheel(_settle(robot, lambda t: alone(0.0)))
        # Up until it starts, no further: the wheel is back where it was after the pulses.
        ramp = by_wheel(robot.drive(lambda t: alone(RAMP_DUTY * min(t / RAMP_S, 1.0)),
                                    RAMP_S, until=_started))
        start_duty = RAMP_DUTY * min(ramp[-1][0] / RAMP_S, 1.0) if _started(ramp) else None
        samples_all += ramp + by_wheel(robot.drive(lambda t: alone(0.0), REST_S))
        for sign in (1, -1):
            robot.mark()
            samples = by_wheel(robot.drive(lambda t: alone(sign * PULSE_DUTY), PULSE_S))
            samples_all += samples + by_wheel(robot.drive(lambda t: alone(0.0), REST_S))
            way = 'forwards' if sign > 0 else 'backwards'
            seen = robot.seen(f'driven {way}: which wheel turned, which way? '
                              '[lf/lb/rf/rb/n] ')
            pulses.append(Pulse(wheel, sign * PULSE_DUTY, PULSE_S, _change(samples),
                                _late_speed(samples), seen, start_duty))
    if not samples_all:
        raise LinkError('the robot sent no telemetry while it was driven')
    excursion = max(max(abs(s[1] - samples_all[0][1]), abs(s[2] - samples_all[0][2]))
                    for s in samples_all)
    return pulses, excursion


def _started(samples: List[Sample]) -> bool:
    """Tell whether either channel's counts have moved START_COUNTS since the first sample."""
    if not samples:
        return False
    first, last = samples[0], samples[-1]
    return max(abs(last[1] - first[1]), abs(last[2] - first[2])) >= START_COUNTS


def _settle(robot, zero: Callable[[float], Tuple[float, float]]) -> List[Sample]:
    """Hold zero duty until no count changes for SETTLE_S (SETTLE_MAX_S at most)."""
    samples: List[Sample] = []
    for _ in range(int(round(SETTLE_MAX_S / SETTLE_S))):
        chunk = robot.drive(zero, SETTLE_S)
        samples += chunk
        if chunk and chunk[0][1:] == chunk[-1][1:]:
            break
    return samples


def _change(samples: List[Sample]) -> Tuple[int, int]:
    if len(samples) < 2:
        return 0, 0
    return samples[-1][1] - samples[0][1], samples[-1][2] - samples[0][2]


def _late_speed(samples: List[Sample]) -> Tuple[float, float]:
    """Give each channel's mean rate over the pulse's second half [counts/s]."""
    late = [s for s in samples if s[0] >= samples[-1][0] / 2] if samples else []
    if len(late) < 2 or late[-1][0] <= late[0][0]:
        return 0.0, 0.0
    span = late[-1][0] - late[0][0]
    return (late[-1][1] - late[0][1]) / span, (late[-1][2] - late[0][2]) / span


def check(robot, wiring: Wiring, counts_per_rev: int, motor: MotorParams,
          say: Callable[[str], None]) -> Diagnosis:
    """Pulse the robot through ``wiring``: the diagnosis; say how far it turned, and its start."""
    pulses, excursion = _pulses(robot, wiring, say)
    diagnosis = diagnose(pulses, counts_per_rev, motor)
    say(f'the wheels turned {excursion / diagnosis.counts_per_rev:.2f} turns at most, by '
        'their counts')
    if diagnosis.start_duty:
        starts = ', '.join(f'the {wheel} at {duty:.3f}'
                           for wheel, duty in sorted(diagnosis.start_duty.items()))
        say(f'the wheels start at duty: {starts} (motor.deadband {motor.deadband_duty:g}: '
            "calibrate identifies the robot's)")
    battery = robot.battery_V
    if battery is not None and abs(battery - motor.battery_voltage_V) > \
            BATTERY_TOLERANCE * motor.battery_voltage_V:
        diagnosis.findings.append(Finding(
            None, 'battery', f'the battery reads {battery:.1f} V, the robot is configured '
            f'for {motor.battery_voltage_V:g} V',
            f'charge it, or set motor.battery_voltage to {battery:.1f} in the params file',
            False))
    return diagnosis


def robot_values(path: Path) -> Dict[str, object]:
    """Give the robot's and motor's parameters and counts per turn from a params file.

    As serial_bridge reads them: ``/**``, then its own section.
    """
    from wmr_control.cli.pipeline import load_params_file
    from wmr_control.nodes.serial_bridge import SPECS
    sections = load_params_file(str(path))
    values = {spec.name: spec.default for spec in SPECS}
    for section in ('**', 'serial_bridge'):
        values.update({name: value for name, value in sections.get(section, {}).items()
                       if name in values})
    return values


def written_params(source: Path, wiring: Wiring, counts_per_rev: int) -> dict:
    """Give the params file to write: ``source``'s sections, serial_bridge's corrections."""
    document = yaml.safe_load(source.read_text(encoding='utf-8')) or {}
    key = '/**/serial_bridge'
    section = document.setdefault(key, {'ros__parameters': {}})['ros__parameters']
    section.setdefault('wiring', {}).update(
        {name.split('.', 1)[1]: value for name, value in wiring.parameters().items()})
    section.setdefault('encoder', {})['counts_per_rev'] = int(counts_per_rev)
    return document


def _faults(specs: Sequence[str]):
    from wmr_sim.plant import ONE_WHEEL_FAULTS, WiringFault, WIRING_FAULTS
    faults = []
    for spec in specs:
        kind, _, wheel = spec.partition(':')
        if kind not in WIRING_FAULTS:
            raise InvalidParameterError(f'--fault {spec}: the kind must be one of '
                                        f'{", ".join(WIRING_FAULTS)}')
        if kind in ONE_WHEEL_FAULTS and wheel not in WHEELS:
            raise InvalidParameterError(f'--fault {spec}: {kind} needs its wheel, e.g. '
                                        f'{kind}:left')
        faults.append(WiringFault(kind, wheel or 'left'))
    return faults


def _ask_stdin(question: str) -> str:
    sys.stderr.write(question)
    sys.stderr.flush()
    line = sys.stdin.readline()
    if not line:
        raise LinkError('no answer on the standard input: bringup needs your eye on the '
                        'wheels (run it in a terminal, or pipe one answer per pulse)')
    return line


def run(robot, values: Dict[str, object], say: Callable[[str], None]
        ) -> Tuple[int, Diagnosis, Optional[Wiring]]:
    """Check, correct what parameters can, check again: (exit code, diagnosis, wiring).

    The wiring (with the counts per turn in the diagnosis) is None where nothing can be
    written: the robot needs the user's hands.
    """
    motor = ros_params.motor_params(values)
    counts = int(values['encoder.counts_per_rev'])
    first = check(robot, Wiring(), counts, motor, say)
    if first.passed:
        return 0, first, Wiring()
    for finding in first.findings:
        say(finding.line())
    if not first.fixable:
        return 1, first, None
    say('checking again with the corrections')
    again = check(robot, first.wiring, first.counts_per_rev, motor, say)
    for finding in again.findings:
        say(finding.line())
    if not again.passed:
        return 1, again, None
    return 0, first, first.wiring


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of `bringup`."""
    parser = argparse.ArgumentParser(prog='bringup', description=__doc__.split('\n\n')[0])
    parser.add_argument('--backend', choices=('serial', 'sim'), default='serial')
    parser.add_argument('--port', default='/dev/ttyACM0', help='serial port (backend serial)')
    parser.add_argument('--baud', type=int, default=115200)
    parser.add_argument('--params-file', default=str(CONFIG),
                        help="the robot's params file (default: the package's)")
    parser.add_argument('--write', default='bringup.yaml',
                        help='the params file to write, with the corrections (default: '
                        'bringup.yaml)')
    parser.add_argument('--plant-params', default=None,
                        help='backend sim: a params file with the simulated robot (its /** '
                        'robot.*, motor.*, encoder.* and sim_plant section; default: the '
                        'robot --params-file configures)')
    parser.add_argument('--fault', action='append', default=[], metavar='KIND[:WHEEL]',
                        help='backend sim: wire the simulated robot so (motor_reversed, '
                        'encoder_reversed, encoder_dead, motors_swapped, encoders_swapped, '
                        'counts_doubled); repeatable')
    parser.add_argument('--yes', action='store_true',
                        help='the wheels are lifted: do not ask')
    parser.add_argument('--connect-timeout', type=float, default=5.0, help='[s]')
    args = parser.parse_args(argv)

    def say(text: str) -> None:
        sys.stderr.write(f'bringup: {text}\n')
    try:
        if (args.fault or args.plant_params) and args.backend != 'sim':
            raise InvalidParameterError('--fault and --plant-params are the simulated robot: '
                                        'they need --backend sim')
        values = robot_values(Path(args.params_file))
        out = Path(args.write)
        if out.exists() and out.is_dir():
            raise InvalidParameterError(f'--write {out} is a folder: give a file name')
        if args.backend == 'sim':
            from wmr_control.cli.pipeline import simulated_robot
            simulated = dict(values)
            if args.plant_params:
                simulated.update(simulated_robot(args.plant_params))
            robot = SimulatedRobot(ros_params.robot_params(simulated),
                                   ros_params.motor_params(simulated),
                                   int(simulated['encoder.counts_per_rev']),
                                   _faults(args.fault))
        else:
            if not args.yes:
                _ask_stdin('Lift the wheels off the ground (the robot on a box), then press '
                           'Enter ')
            robot = SerialRobot(args.port, args.baud, args.connect_timeout, _ask_stdin)
    except WmrError as error:
        parser.exit(2, f'bringup: error: {error}\n')
    except KeyboardInterrupt:
        parser.exit(130, 'bringup: interrupted before anything moved\n')
    try:
        code, diagnosis, wiring = run(robot, values, say)
    except KeyboardInterrupt:
        say('interrupted: the motors are stopped')
        return 130
    except LinkError as error:
        sys.stderr.write(f'bringup: error: {error}\n')
        return 2
    finally:
        robot.stop()
    if isinstance(robot, SimulatedRobot):
        say(f'the simulated wheels truly turned {robot.most_turns:.2f} turns at most from '
            f'their start, in {robot.driven_s:.1f} s of driving')
    if wiring is None:
        say('nothing written: fix the above, then run bringup again')
        return code
    out.write_text(yaml.safe_dump(written_params(Path(args.params_file), wiring,
                                                 diagnosis.counts_per_rev), sort_keys=False),
                   encoding='utf-8')
    verdict = 'the robot passes' if diagnosis.passed else 'corrected, and checked again'
    say(f'{verdict}: {out} written; run the tracker with -p params_file:={out}')
    return code


if __name__ == '__main__':
    sys.exit(main())
