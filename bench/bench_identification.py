"""Identification through the firmware: how often the 95 % intervals hold, over robots.

    python -m bench.bench_identification [--robots 20] [--seconds 30] [--noise 0.0]

Each robot (seeded: mass 6 to 20 kg, inertia 1 to 6 kg m^2, CoM offset 0.03 to 0.12 m,
friction, k_t and k_e each 0.8x to 1.2x, dead band 0 to 0.1) runs on the project's plant in
simavr under the firmware; random held duties over a raw link for --seconds of the
firmware's time; then core.identification.fit_from_counts on what the telemetry says
(counts at 1600 per turn, the mean duty of each interval, the firmware's clock). Reports,
per robot, the relative error of each of theta = [m/G, J_p/G, m a/G, K + b/G, c/G] and the
dead band, and whether its interval holds the truth; and the share that do. The suite runs
the same on the Python plant (equal to the harness's to 1e-9) for 20 robots, and through
the firmware for one robot with and without encoder noise.
"""

import argparse
from pathlib import Path
import sys
import tempfile

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from firmware_helpers import build, drive_and_record  # noqa: E402,I100

from wmr_control.cli.identify import simulator    # noqa: E402
from wmr_control.core.identification import fit_from_counts  # noqa: E402
from wmr_control.core.motor import MotorParams  # noqa: E402
from wmr_control.core.robot import RobotParams  # noqa: E402


def hidden_robot(rng):
    """Draw a robot unlike the defaults (test_identification draws the same)."""
    robot = RobotParams(mass_kg=rng.uniform(6, 20), inertia_kg_m2=rng.uniform(1, 6),
                        com_offset_m=rng.uniform(0.03, 0.12),
                        viscous_friction_N_m_s=rng.uniform(0, 0.04),
                        coulomb_friction_N_m=rng.uniform(0.02, 0.1))
    motor = MotorParams(torque_constant_N_m_per_A=0.01104 * rng.uniform(0.8, 1.2),
                        back_emf_constant_V_s_per_rad=0.01104 * rng.uniform(0.8, 1.2),
                        deadband_duty=rng.uniform(0.0, 0.1))
    return robot, motor


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--robots', type=int, default=20)
    parser.add_argument('--seconds', type=float, default=30.0)
    parser.add_argument('--noise', type=float, default=0.0, help='encoder noise [rad]')
    args = parser.parse_args()
    build()
    inside = []
    print('| robot | m/G | J_p/G | m a/G | K + b/G | c/G | dead band (abs) | inside |')
    print('|---|---|---|---|---|---|---|---|')
    for seed in range(args.robots):
        rng = np.random.default_rng(1000 + seed)
        robot, motor = hidden_robot(rng)
        with tempfile.TemporaryDirectory() as folder:
            t, right, left, duty_right, duty_left = drive_and_record(
                Path(folder), robot, motor, args.seconds, seed=seed + 1, noise_rad=args.noise)
        guess = RobotParams()
        fit = fit_from_counts(t, right, left, duty_right, duty_left, 1600,
                              guess.wheel_radius_m, guess.half_track_m,
                              motor.battery_voltage_V, bootstrap=100,
                              simulate=simulator(guess, MotorParams(), 1600))
        gain = motor.torque_per_volt_N_m_per_V
        truth = np.array([robot.mass_kg / gain, robot.inertia_about_p_kg_m2 / gain,
                          robot.mass_kg * robot.com_offset_m / gain,
                          motor.wheel_back_emf_V_s_per_rad
                          + robot.viscous_friction_N_m_s / gain,
                          robot.coulomb_friction_N_m / gain, motor.deadband_duty])
        estimate = np.append(fit.theta, fit.deadband_duty)
        holds = np.abs(estimate - truth) <= np.append(fit.theta_ci95, fit.deadband_ci95)
        inside += list(holds)
        errors = [f'{100 * (e / v - 1):+.2f} %' for e, v in zip(estimate[:5], truth[:5])]
        print(f'| {seed} | ' + ' | '.join(errors) + f' | {estimate[5] - truth[5]:+.4f} | '
              f'{int(holds.sum())}/6 |', flush=True)
    print(f'\nintervals holding the truth: {int(np.sum(inside))} of {len(inside)} '
          f'({100 * np.mean(inside):.1f} %)')


if __name__ == '__main__':
    main()
