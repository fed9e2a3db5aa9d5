"""Bring-up on the simulated robot: every wiring fault named, and how long and far it drives.

    python -m bench.bench_bringup [--robots exact "heavy, dead band 6 %" ...]
                                  [--faults motor_reversed ...]

Each wiring fault of wmr_sim.plant.WiringFault (each wheel where it is one wheel's), two
combinations and the robot wired right, on each robot of bench_supervisor (the exact model,
one 25 % heavier with a 6 % dead band and friction the model lacks, one lighter with a weaker
motor), the simulated robot answering the wheel questions from its truth: what bringup
wrote (or refused, exit 1), whether that is the robot's wiring, the robot's driving time
[s] and the most a wheel truly turned from its start [turns].
"""

import argparse
import itertools

from bench.bench_supervisor import ROBOTS
from wmr_control.cli.bringup import CONFIG, robot_values, run, SimulatedRobot
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.wiring import Wiring
from wmr_sim.plant import ONE_WHEEL_FAULTS, WIRING_FAULTS, WiringFault

#: What bringup must find of each fault: the Wiring it writes, or the finding that refuses.
EXPECTED = {
    'motor_reversed': lambda wheel: Wiring(**{f'{wheel}_motor_reversed': True}),
    'encoder_reversed': lambda wheel: Wiring(**{f'{wheel}_encoder_reversed': True}),
    'motors_swapped': lambda wheel: Wiring(motors_swapped=True),
    'encoders_swapped': lambda wheel: Wiring(encoders_swapped=True),
    'encoder_dead': lambda wheel: 'encoder_dead',
    'counts_doubled': lambda wheel: 'counts_per_rev',
}


def cases():
    """Give (name, faults, expected Wiring or the finding's fault name)."""
    rows = [('wired right', (), Wiring())]
    for kind in WIRING_FAULTS:
        for wheel in ('left', 'right') if kind in ONE_WHEEL_FAULTS else ('left',):
            name = f'{kind} ({wheel})' if kind in ONE_WHEEL_FAULTS else kind
            rows.append((name, (WiringFault(kind, wheel),), EXPECTED[kind](wheel)))
    rows.append(('motors and encoders swapped, right motor reversed',
                 (WiringFault('motors_swapped'), WiringFault('encoders_swapped'),
                  WiringFault('motor_reversed', 'right')),
                 Wiring(motors_swapped=True, encoders_swapped=True, right_motor_reversed=True)))
    rows.append(('both encoders x2', (WiringFault('counts_doubled', 'left'),
                                      WiringFault('counts_doubled', 'right')), Wiring()))
    return rows


def measure(robot_names, kinds=WIRING_FAULTS):
    """Run bringup on each case of ``kinds`` and robot; give the table's lines, the misses."""
    values = robot_values(CONFIG)
    lines, misses = [], 0
    chosen = [case for case in cases() if all(fault.kind in kinds for fault in case[1])]
    for robot_name, (name, faults, expected) in itertools.product(robot_names, chosen):
        given = ROBOTS[robot_name]
        robot = SimulatedRobot(given.get('robot', RobotParams()),
                               given.get('motor', MotorParams()),
                               int(values['encoder.counts_per_rev']), faults)
        code, diagnosis, wiring = run(robot, values, lambda text: None)
        found = sorted({finding.fault for finding in diagnosis.findings})
        if isinstance(expected, Wiring):
            right = code == 0 and wiring == expected
        else:
            right = code == 1 and expected in found
        misses += not right
        said = ', '.join(found) or 'passes'
        lines.append(f'| {robot_name} | {name} | {code} | {said} | {"yes" if right else "NO"} '
                     f'| {robot.driven_s:.1f} | {robot.most_turns:.2f} |')
    return lines, misses


def main(argv=None) -> int:
    """Print the table; exit 1 if any fault was missed or misnamed."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--robots', nargs='+', default=list(ROBOTS), choices=list(ROBOTS))
    parser.add_argument('--faults', nargs='+', default=list(WIRING_FAULTS),
                        choices=list(WIRING_FAULTS), help='the cases of these faults only')
    args = parser.parse_args(argv)
    lines, misses = measure(args.robots, args.faults)
    print('| robot | wiring | exit | found | right | driven [s] | most turns |')
    print('|---|---|---|---|---|---|---|')
    print('\n'.join(lines))
    print(f'\n{len(lines) - misses} of {len(lines)} right')
    return 1 if misses else 0


if __name__ == '__main__':
    raise SystemExit(main())
