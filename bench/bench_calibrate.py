"""calibrate on hidden robots with all three frictions: how often its 95 % intervals hold.

    python -m bench.bench_calibrate [--robots 20] [--backend serial|sim]
                                    [--excitation-duration 60] [--seeds 3 7]

Each robot is bench_identification's draw (mass 6 to 20 kg, inertia 1 to 6 kg m^2, CoM
offset 0.03 to 0.12 m, viscous friction up to 0.04 N m s, Coulomb 0.02 to 0.1 N m, k_t and
k_e each 0.8x to 1.2x, a dead band up to 0.1: every one has viscous and Coulomb friction and
a dead band). ``calibrate`` runs on it as a user runs it, the robot weighed: with
``--backend serial`` through the firmware in simavr on the project's plant (real time, about
two minutes a robot), with ``--backend sim`` on sim_plant. Its excitation (the tracker
following the excitation trajectory, configuration c) is then fitted again as identify
fitted it (cli.identify.identify_from_counts, deterministic) to compare theta = [m/G, J_p/G,
m a/G, K + b/G, c/G] and the dead band with the truth: the error of each with its stated
95 % half width (relative; the dead band's absolute), **out** where the truth lies outside
it, and the share of intervals that hold it.
"""

import argparse
from pathlib import Path
import subprocess
import sys
import tempfile

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from firmware_helpers import build, Harness, REPO, write_robot  # noqa: E402,I100

from bench.bench_identification import hidden_robot  # noqa: E402,I100
from wmr_control.cli.identify import identify_from_counts  # noqa: E402
from wmr_control.core.motor import MotorParams  # noqa: E402
from wmr_control.core.robot import RobotParams  # noqa: E402
from wmr_control.ros.params import model_values  # noqa: E402


def truth_of(robot: RobotParams, motor: MotorParams) -> np.ndarray:
    """Give what the fit estimates, for the hidden robot: theta and the dead band."""
    gain = motor.torque_per_volt_N_m_per_V
    return np.array([robot.mass_kg / gain, robot.inertia_about_p_kg_m2 / gain,
                     robot.mass_kg * robot.com_offset_m / gain,
                     motor.wheel_back_emf_V_s_per_rad + robot.viscous_friction_N_m_s / gain,
                     robot.coulomb_friction_N_m / gain, motor.deadband_duty])


def calibrate(folder: Path, robot: RobotParams, motor: MotorParams, backend: str,
              excitation_s: float) -> Path:
    """Run calibrate on the hidden robot; give its excitation bag."""
    out = folder / 'out'
    command = [sys.executable, '-m', 'wmr_control.cli.calibrate', '--out', str(out),
               '--mass', repr(robot.mass_kg), '--excitation-duration', repr(excitation_s),
               '--check-duration', '1']
    harness = None
    if backend == 'serial':
        harness = Harness(folder / 'link', robot=write_robot(folder / 'robot.txt', robot,
                                                             motor)).start()
        command += ['--backend', 'serial', '--port', str(harness.link)]
    else:
        plant = folder / 'hidden.yaml'
        plant.write_text('sim_plant:\n  ros__parameters:\n' + ''.join(
            f'    {name}: {value!r}\n' for name, value in model_values(robot, motor).items()))
        command += ['--backend', 'sim', '--plant-params', str(plant)]
    try:
        result = subprocess.run(command, cwd=REPO, capture_output=True, text=True,
                                timeout=1200)
    finally:
        if harness is not None:
            harness.stop()
    if result.returncode != 0:
        raise RuntimeError(f'calibrate failed (exit {result.returncode}):\n'
                           + result.stdout[-1500:] + result.stderr[-1500:])
    return out / 'excitation'


def main(argv=None) -> int:
    """Calibrate each robot and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--robots', type=int, default=20)
    parser.add_argument('--seeds', type=int, nargs='*', default=None,
                        help='only these robots (0 to robots - 1)')
    parser.add_argument('--backend', choices=('serial', 'sim'), default='serial')
    parser.add_argument('--excitation-duration', type=float, default=60.0, help='[s]')
    args = parser.parse_args(argv)
    if args.backend == 'serial':
        build()
    inside = []
    print('| robot | m/G | J_p/G | m a/G | K + b/G | c/G | dead band (abs) | inside |')
    print('|---|---|---|---|---|---|---|---|')
    for seed in range(args.robots) if args.seeds is None else args.seeds:
        robot, motor = hidden_robot(np.random.default_rng(1000 + seed))
        with tempfile.TemporaryDirectory() as folder:
            bag = calibrate(Path(folder), robot, motor, args.backend,
                            args.excitation_duration)
            guess = RobotParams()
            _, _, fit, _ = identify_from_counts(bag, guess.wheel_radius_m, guess.half_track_m,
                                                MotorParams(), robot.mass_kg)
        truth = truth_of(robot, motor)
        estimate = np.append(fit.theta, fit.deadband_duty)
        holds = np.abs(estimate - truth) <= np.append(fit.theta_ci95, fit.deadband_ci95)
        inside += list(holds)
        half_widths = np.append(fit.theta_ci95, fit.deadband_ci95)
        cells = [f'{100 * (e / v - 1):+.2f} +/- {100 * h / v:.2f} %'
                 for e, v, h in zip(estimate[:5], truth[:5], half_widths[:5])]
        cells.append(f'{estimate[5] - truth[5]:+.4f} +/- {half_widths[5]:.4f}')
        cells = [cell + ('' if held else ' **out**') for cell, held in zip(cells, holds)]
        print(f'| {seed} | ' + ' | '.join(cells) + f' | {int(holds.sum())}/6 |', flush=True)
    print(f'\nintervals holding the truth: {int(np.sum(inside))} of {len(inside)} '
          f'({100 * np.mean(inside):.1f} %)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
