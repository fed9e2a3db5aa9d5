"""The feedback supervisor: how soon it stops a miswired robot, and that it spares healthy ones.

    python -m bench.bench_supervisor [--onsets 0 3] [--healthy-seconds 30] [--configs b c d]
                                     [--rates 10 20 100]

1. Each wiring fault of wmr_sim.plant.WiringFault, on each wheel, from each onset [s], on
   the figure-eight and the circle (configuration c, encoder odometry, the study's
   simulator): the fault it named, how long after the onset, and how far P went after the
   onset (true pose, until the run's end 4 s later).
2. Healthy robots: every trajectory of the catalogue that needs no file, the exact model and
   two robots 25 % off it (a dead band and friction it lacks; a weaker motor), configurations
   b, c and d, the true pose and noisy encoders fed back, 10, 20 and 100 Hz: how many runs,
   how many false alarms.
"""

import argparse
import itertools

import numpy as np

from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectory_catalog import make_trajectory, TRAJECTORY_NAMES
from wmr_sim.closed_loop import LoopConfig, simulate
from wmr_sim.plant import EncoderParams, ONE_WHEEL_FAULTS, WIRING_FAULTS, WiringFault

ROBOTS = {
    'exact': {},
    'heavy, dead band 6 %': dict(
        robot=RobotParams(mass_kg=12.5, inertia_kg_m2=RobotParams().inertia_kg_m2 * 1.25,
                          viscous_friction_N_m_s=0.02, coulomb_friction_N_m=0.08),
        motor=MotorParams(deadband_duty=0.06)),
    'light, k_t -15 %': dict(
        robot=RobotParams(mass_kg=7.5, inertia_kg_m2=RobotParams().inertia_kg_m2 * 0.75),
        motor=MotorParams(torque_constant_N_m_per_A=0.01104 * 0.85)),
}


def fault_rows(onsets, trajectories):
    """Give one table line per fault, wheel, onset and trajectory."""
    lines = []
    for onset, trajectory, kind in itertools.product(onsets, trajectories, WIRING_FAULTS):
        for wheel in ('right', 'left') if kind in ONE_WHEEL_FAULTS else ('left',):
            log = simulate(make_trajectory(trajectory), LoopConfig(
                faults=(WiringFault(kind, wheel, onset),), measurement='encoders',
                duration_s=onset + 4.0))
            t, x, y = log.column('t'), log.column('x'), log.column('y')
            at = int(np.searchsorted(t, onset))
            moved_mm = 1e3 * float(np.hypot(x[at:] - x[at], y[at:] - y[at]).max())
            fault = log.fault
            found = (f'{fault.kind} ({fault.wheel}) | {1e3 * (fault.t_s - onset):.0f}'
                     if fault else 'none | -')
            where = wheel if kind in ONE_WHEEL_FAULTS else 'both'
            lines.append(f'| {trajectory} | {onset:g} | {kind} | {where} | {found} | '
                         f'{moved_mm:.0f} |')
    return lines


def healthy_runs(seconds, configs, rates):
    """Run every healthy combination for at most ``seconds``; give (runs, alarms)."""
    runs, alarms = 0, []
    names = [name for name in TRAJECTORY_NAMES if ':' not in name]
    for name, robot, config, measurement, rate in itertools.product(
            names, ROBOTS, configs, ('truth', 'encoders'), rates):
        changes = dict(ROBOTS[robot])
        if changes:
            changes.update(controller_robot=RobotParams(), controller_motor=MotorParams())
        if measurement == 'encoders':
            changes['encoder'] = EncoderParams(angle_noise_std_rad=0.005)
        trajectory = make_trajectory(name)
        log = simulate(trajectory, LoopConfig(
            config=config, measurement=measurement, rate_hz=rate,
            duration_s=min(trajectory.duration_s, seconds), **changes))
        runs += 1
        if log.fault is not None:
            alarms.append(f'{name} {robot} {config} {measurement} {rate:g} Hz: '
                          f'{log.fault.message}')
    return runs, alarms


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--onsets', type=float, nargs='+', default=[0.0, 3.0])
    parser.add_argument('--trajectories', nargs='+', default=['figure8', 'circle'])
    parser.add_argument('--healthy-seconds', type=float, default=30.0,
                        help='each healthy run at most this long [s]')
    parser.add_argument('--configs', nargs='+', default=['b', 'c', 'd'])
    parser.add_argument('--rates', type=float, nargs='+', default=[10.0, 20.0, 100.0],
                        help='control rates of the healthy runs [Hz]')
    args = parser.parse_args()
    print('| trajectory | onset [s] | fault | wheel | found | after [ms] | P moved after '
          'the onset [mm] |')
    print('|---|---|---|---|---|---|---|')
    print('\n'.join(fault_rows(args.onsets, args.trajectories)))
    runs, alarms = healthy_runs(args.healthy_seconds, args.configs, args.rates)
    print(f'\nHealthy robots: {runs} runs (at most {args.healthy_seconds:g} s each), '
          f'{len(alarms)} false alarms')
    for alarm in alarms:
        print(f'  {alarm}')


if __name__ == '__main__':
    main()
