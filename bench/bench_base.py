"""The base under a driver: this package's cmd_vel control against a tuned wheel PID.

    python -m bench.bench_base [--grid full|tiny] [--figure docs/figures/base_step.png]

The robot is one the model does not know: mass and inertia 25 % above or below the model's
(10 kg, 5 kg m^2), friction the model lacks (0.01 N m s viscous, 0.05 N m Coulomb per
wheel) and a 4 % dead band in the driver. Odometry from 3200-count encoders at 100 Hz
(speeds = counts over the last period, what serial_bridge gives), the controller at 100 Hz.

- ``model``: dynamic_controller's handling of a driver's command (wmr_sim.base_loop.ModelBase:
  the shaped reference, the integral, the computed torque) with the default model
  (uncalibrated) and with the model identified from a run of random duties, mass weighed
  (what ``calibrate`` does).
- ``pid``: a wheel-speed PID per wheel on the encoder speed, with or without a feedforward
  duty (speed / no-load speed), as diffdrive_arduino, linorobot2 and ros_arduino_bridge run
  it; its gains are the best of a grid on the same robot and the same scenario (the PID's
  best case: tuned to each scenario it is scored on).
- ``motors' limit``: no controller a robot can run, the response at the motors' limit: the
  true robot's own model (mass, inertia, friction, dead band), its true velocity every
  millisecond, a computed torque that asks each period for the whole change (k_p the best
  of 100, 300 and 1000 1/s) with the duty free to saturate. What is left is the time the
  motors need to change the wheels' speed (greedy: not a proven lower bound).

Scenarios: velocity steps 0 -> 0.3 m/s and 0 -> 1 rad/s; a Nav2-like stream (pure pursuit
at 20 Hz along a path with 90 degree corners, 0.3 m/s); a 10 Hz teleop key sequence. Printed
as the table of docs/BENCHMARKS.md; ``--figure`` writes the step figure.
"""

import argparse
import dataclasses
import itertools
import math
import sys
from typing import Dict, List, Sequence, Tuple

import numpy as np

from wmr_control.cli.identify import simulator
from wmr_control.core.computed_torque import ComputedTorqueController, DynamicGains
from wmr_control.core.identification import fit_from_counts, to_params_from_duty
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import body_to_wheels, RobotParams
from wmr_control.core.shaping import CmdVelShaper, ShapingParams
from wmr_sim.base_loop import (BaseRun, commands_ending_saturated, ENCODER_LAG_S, ModelBase,
                               pure_pursuit_driver, reversals_against, run_base,
                               shaped_rise_time, step_driver, step_response, teleop_driver,
                               velocity_rms)
from wmr_sim.compiled import counts_for_duties
from wmr_sim.plant import EncoderParams, Plant, PlantParams

MODEL_ROBOT, MODEL_MOTOR = RobotParams(), MotorParams()
COUNTS_PER_REV = 3200
ENCODER = EncoderParams(counts_per_rev=COUNTS_PER_REV)

#: The Nav2-like path: straights joined by 90 degree corners.
CORNER_PATH = ((0.0, 0.0), (2.0, 0.0), (2.0, 1.5), (0.5, 1.5), (0.5, 0.5))
TELEOP_KEYS = ((1.0, 0.3, 0.0), (0.8, 0.3, 0.6), (0.6, 0.0, 1.0), (1.0, 0.2, -0.5),
               (0.5, 0.0, 0.0), (1.0, -0.2, 0.0), (0.7, 0.3, 0.0))

GRIDS = {'full': dict(kp=(0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.8), ki=(0.0, 0.1, 0.3, 1.0, 3.0),
                      kd=(0.0, 0.001), feedforward=(False, True)),
         'tiny': dict(kp=(0.05, 0.2), ki=(0.3, 1.0), kd=(0.0,), feedforward=(True,))}


def unknown_robot(mass_scale: float) -> PlantParams:
    """Give the robot the model does not know: mass and inertia scaled, friction, dead band."""
    robot = dataclasses.replace(MODEL_ROBOT, mass_kg=MODEL_ROBOT.mass_kg * mass_scale,
                                inertia_kg_m2=MODEL_ROBOT.inertia_kg_m2 * mass_scale,
                                viscous_friction_N_m_s=0.01, coulomb_friction_N_m=0.05)
    return PlantParams(robot=robot, motor=dataclasses.replace(MODEL_MOTOR, deadband_duty=0.04))


def identified_model(plant: PlantParams, seconds: float = 60.0,
                     seed: int = 1) -> Tuple[RobotParams, MotorParams]:
    """Identify the model as ``calibrate`` would: random held duties, counts, the mass weighed."""
    rng = np.random.default_rng(seed)
    n, dt = int(seconds / 0.01), 0.01

    def held_levels():
        levels: List[float] = []
        while len(levels) < n:
            levels += [rng.uniform(-0.7, 0.9)] * int(rng.uniform(30, 100))
        return np.array(levels[:n])
    duty_right, duty_left = held_levels(), held_levels()
    t = np.arange(n + 1) * dt
    right, left = counts_for_duties(plant, t, duty_right, duty_left, COUNTS_PER_REV)
    fit = fit_from_counts(t, right, left, duty_right, duty_left, COUNTS_PER_REV,
                          MODEL_ROBOT.wheel_radius_m, MODEL_ROBOT.half_track_m,
                          MODEL_MOTOR.battery_voltage_V, bootstrap=20,
                          simulate=simulator(MODEL_ROBOT, MODEL_MOTOR, COUNTS_PER_REV))
    robot, motor, _ = to_params_from_duty(fit, MODEL_ROBOT, MODEL_MOTOR,
                                          plant.robot.mass_kg)
    return robot, motor


class WheelPid:
    """A PID per wheel on the encoder speed [duty per rad/s], the Arduino bases' loop.

    ``feedforward``: add the duty of the wheel's target speed at no load (speed / no-load
    speed), as some of them do. The integral stops while the duty saturates.
    """

    def __init__(self, robot: RobotParams, motor: MotorParams, kp: float, ki: float,
                 kd: float, feedforward: bool):
        self.robot = robot
        self.no_load_rad_s = motor.no_load_speed_rad_s
        self.gains = (kp, ki, kd)
        self.feedforward = feedforward
        self.integral = [0.0, 0.0]
        self.last_error = [0.0, 0.0]

    def __call__(self, v_cmd: float, w_cmd: float, v: float, w: float,
                 dt_s: float) -> Tuple[float, float, bool]:
        """Duties (right, left) and whether either saturated."""
        kp, ki, kd = self.gains
        targets = body_to_wheels(self.robot, v_cmd, w_cmd)
        speeds = body_to_wheels(self.robot, v, w)
        duties, saturated = [], False
        for k in range(2):
            error = targets[k] - speeds[k]
            derivative = (error - self.last_error[k]) / dt_s
            self.last_error[k] = error
            base = targets[k] / self.no_load_rad_s if self.feedforward else 0.0
            duty = base + kp * error + ki * (self.integral[k] + error * dt_s) + kd * derivative
            if abs(duty) > 1.0:
                saturated = True
                duty = math.copysign(1.0, duty)
            else:
                self.integral[k] += error * dt_s
            duties.append(duty)
        return duties[0], duties[1], saturated


class MotorLimitBase:
    """The motors' limit: the true robot's model and velocity at 1 kHz, the whole change asked.

    A computed torque with the plant's own parameters and gain ``k_p_1_s`` (1000: the step
    in one millisecond), no feedforward and no shaping: the duty saturates whenever the
    motors cannot give what the step asks, as they must for the fastest response.
    """

    #: The control rate it runs at [Hz] (every plant sample) and the gains it is tried with.
    RATE_HZ = 1000.0
    GAINS = (100.0, 300.0, 1000.0)

    def __init__(self, plant: PlantParams, k_p_1_s: float):
        self.law = ComputedTorqueController(plant.robot, plant.motor,
                                            DynamicGains(k_p_1_s, k_p_1_s))

    def __call__(self, v_cmd: float, w_cmd: float, v: float, w: float,
                 dt_s: float) -> Tuple[float, float, bool]:
        """Duties (right, left) and whether either saturated."""
        command = self.law.command(v_cmd, w_cmd, 0.0, 0.0, v, w)
        return command.duty_right, command.duty_left, command.saturated


def scenarios(tiny: bool) -> Dict[str, dict]:
    """Each scenario's driver, its rate and duration (shorter with ``tiny``)."""
    scale = 0.3 if tiny else 1.0
    return {
        'step v 0.3 m/s': dict(driver=step_driver(0.3, 0.0), rate=10.0, seconds=2.0 * scale
                               + 0.6, step=(0.3, 0.0)),
        'step w 1 rad/s': dict(driver=step_driver(0.0, 1.0), rate=10.0, seconds=2.0 * scale
                               + 0.6, step=(0.0, 1.0)),
        'Nav2-like 20 Hz': dict(driver=None, rate=20.0, seconds=25.0 * scale, step=None),
        'teleop 10 Hz': dict(driver=None, rate=10.0, seconds=sum(k[0] for k in TELEOP_KEYS)
                             + 1.0, step=None),
    }


def _driver(name: str, spec: dict):
    # Fresh each run: the pure-pursuit driver keeps its progress along the path.
    if name.startswith('Nav2'):
        return pure_pursuit_driver(CORNER_PATH, 0.3, lookahead_m=0.4)
    if name.startswith('teleop'):
        return teleop_driver(TELEOP_KEYS)
    return spec['driver']


def run(plant: PlantParams, controller, name: str, spec: dict) -> BaseRun:
    """One scenario with one controller."""
    return run_base(plant, controller, _driver(name, spec), spec['seconds'],
                    driver_rate_hz=spec['rate'], encoder=ENCODER,
                    nominal_robot=MODEL_ROBOT)


def run_motor_limit(plant: PlantParams, k_p_1_s: float, name: str, spec: dict) -> BaseRun:
    """Run one scenario at the motors' limit: ``MotorLimitBase`` on the true velocity."""
    return run_base(plant, MotorLimitBase(plant, k_p_1_s), _driver(name, spec),
                    spec['seconds'], control_rate_hz=MotorLimitBase.RATE_HZ,
                    driver_rate_hz=spec['rate'], measurement='truth', encoder=ENCODER,
                    nominal_robot=MODEL_ROBOT)


def score(name: str, spec: dict, result: BaseRun) -> Dict[str, float]:
    """Give what a user would notice in the scenario."""
    out = {'rms_m_s': velocity_rms(result, MODEL_ROBOT.half_track_m),
           'saturated': float(np.mean(result.column('saturated')))}
    if spec['step'] is not None:
        v, w = spec['step']
        axis, target = ('v', v) if v else ('w', w)
        response = step_response(result.column('t'), result.column(axis), target)
        out.update(overshoot=response.overshoot, rise_s=response.rise_time_s,
                   final_error=response.final_error)
    out.update(teleop_faults(result))
    return out


def teleop_faults(result: BaseRun) -> Dict[str, float]:
    """Count the commands that ended saturated and the wheel reversals against a command."""
    return {'ended_saturated': commands_ending_saturated(result),
            'reversals_against': reversals_against(result, MODEL_ROBOT)}


def tune_pid(plant: PlantParams, name: str, spec: dict, grid: dict) -> Tuple[tuple, BaseRun]:
    """Give the best PID of the grid on this robot and scenario (lowest RMS velocity error)."""
    best = None
    for kp, ki, kd, feedforward in itertools.product(grid['kp'], grid['ki'], grid['kd'],
                                                     grid['feedforward']):
        result = run(plant, WheelPid(MODEL_ROBOT, MODEL_MOTOR, kp, ki, kd, feedforward),
                     name, spec)
        rms = velocity_rms(result, MODEL_ROBOT.half_track_m)
        if best is None or rms < best[0]:
            best = (rms, (kp, ki, kd, feedforward), result)
    return best[1], best[2]


def full_duty_rise(plant: PlantParams, v: float, w: float) -> float:
    """10-90 % rise time [s] of the true robot at full duty: the motors' own limit."""
    right, left = body_to_wheels(plant.robot, v, w)
    duty_right, duty_left = math.copysign(1.0, right) if right else 0.0, \
        math.copysign(1.0, left) if left else 0.0
    robot = Plant(plant)
    times, values = [], []
    for k in range(1000):
        robot.step(1e-3, duty_right, duty_left)
        times.append((k + 1) * 1e-3)
        values.append(robot.body_velocity[0 if v else 1])
    return step_response(np.array(times), np.array(values), v or w, tail_s=0.0).rise_time_s


def model_row(plant: PlantParams, mass_scale: float, model, label: str, name: str,
              spec: dict) -> dict:
    """One row of ``model``'s (RobotParams, MotorParams, ShapingParams) on one scenario."""
    robot, motor, shaping = model
    controller = ModelBase(robot, motor, shaping=shaping, measurement_lag_s=ENCODER_LAG_S)
    row = dict(robot=f'mass x{mass_scale:g}', scenario=name, controller=label,
               **score(name, spec, run(plant, controller, name, spec)),
               limited=controller.limited)
    if spec['step'] is not None:
        row.update(profile_rise_s=shaped_rise_time(CmdVelShaper(robot, motor, shaping),
                                                   *spec['step']),
                   full_duty_rise_s=full_duty_rise(plant, *spec['step']))
    return row


def pid_label(gains: tuple) -> str:
    """Name a PID row by its gains (kp, ki, kd, feedforward), as the table shows it."""
    return 'wheel PID (kp {}, ki {}, kd {}, ff {})'.format(*gains)


def pid_row(plant: PlantParams, mass_scale: float, gains: tuple, name: str,
            spec: dict) -> dict:
    """One row of the wheel PID with these gains on one scenario."""
    result = run(plant, WheelPid(MODEL_ROBOT, MODEL_MOTOR, *gains), name, spec)
    return dict(robot=f'mass x{mass_scale:g}', scenario=name, controller=pid_label(gains),
                **score(name, spec, result))


def motor_limit_label(k_p_1_s: float) -> str:
    """Name a motors' limit row by its gain, as the table shows it."""
    return f"motors' limit (true model and velocity at 1 kHz, k_p {k_p_1_s:g})"


def motor_limit_row(plant: PlantParams, mass_scale: float, name: str, spec: dict,
                    gains: Sequence[float] = MotorLimitBase.GAINS) -> dict:
    """Give the motors' limit row: its lowest RMS velocity error over ``gains``."""
    best = None
    for k_p in gains:
        result = run_motor_limit(plant, k_p, name, spec)
        rms = velocity_rms(result, MODEL_ROBOT.half_track_m)
        if best is None or rms < best[0]:
            best = (rms, k_p, result)
    return dict(robot=f'mass x{mass_scale:g}', scenario=name,
                controller=motor_limit_label(best[1]), **score(name, spec, best[2]))


def models(plant: PlantParams, tiny: bool = False) -> Dict[str, tuple]:
    """Give the models a row can use.

    The default, the identified, and the identified with no margin to speak of and no jerk
    limit (what the shaping costs).
    """
    identified = identified_model(plant, seconds=20.0 if tiny else 60.0)
    return {'model (default, uncalibrated)': (MODEL_ROBOT, MODEL_MOTOR, ShapingParams()),
            'model (identified)': identified + (ShapingParams(),),
            'model (identified, margin 0.05, no jerk limit)':
                identified + (ShapingParams(margin=0.05, jerk_time_s=0.0),)}


def measure(grid_name: str = 'full', mass_scales: Sequence[float] = (0.75, 1.25)) -> List[dict]:
    """Measure every scenario, robot and controller: one row each."""
    tiny = grid_name == 'tiny'
    rows = []
    for mass_scale in mass_scales:
        plant = unknown_robot(mass_scale)
        both = models(plant, tiny)
        for name, spec in scenarios(tiny).items():
            for label, model in both.items():
                rows.append(model_row(plant, mass_scale, model, label, name, spec))
            gains, _ = tune_pid(plant, name, spec, GRIDS[grid_name])
            rows.append(pid_row(plant, mass_scale, gains, name, spec))
            rows.append(motor_limit_row(plant, mass_scale, name, spec,
                                        MotorLimitBase.GAINS[-1:] if tiny
                                        else MotorLimitBase.GAINS))
    return rows


def table(rows: List[dict]) -> str:
    """Format the rows as the Markdown table of docs/BENCHMARKS.md."""
    lines = ['| robot | scenario | controller | RMS velocity error [mm/s] | overshoot | '
             'rise [ms] (profile / full duty) | final error | saturated | commands ending '
             'saturated | wheel reversals against the command |',
             '|---|---|---|---|---|---|---|---|---|---|']
    return '\n'.join(lines + [table_line(row) for row in rows])


def table_line(row: dict) -> str:
    """Format one row as a line of the table."""
    rise = ''
    if 'rise_s' in row:
        rise = f"{row['rise_s'] * 1e3:.0f}"
        if 'profile_rise_s' in row:
            rise += (f" ({row['profile_rise_s'] * 1e3:.0f} / "
                     f"{row['full_duty_rise_s'] * 1e3:.0f})")
    return '| {} | {} | {} | {:.1f} | {} | {} | {} | {:.1%} | {} | {} |'.format(
        row['robot'], row['scenario'], row['controller'], row['rms_m_s'] * 1e3,
        f"{row['overshoot']:.1%}" if 'overshoot' in row else '',
        rise, f"{row['final_error']:+.2%}" if 'final_error' in row else '',
        row['saturated'], row['ended_saturated'], row['reversals_against'])


def main(argv=None) -> int:
    """Measure and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--grid', choices=sorted(GRIDS), default='full',
                        help='the PID tuning grid (tiny: a smoke test)')
    parser.add_argument('--figure', help='write the velocity-step figure here (PNG)')
    args = parser.parse_args(argv)
    rows = measure(args.grid)
    print(table(rows))
    for mass_scale in (0.75, 1.25):
        for scenario in ('Nav2-like 20 Hz',):
            picked = [row for row in rows if row['scenario'] == scenario
                      and row['robot'] == f'mass x{mass_scale:g}']
            pid = [row['rms_m_s'] for row in picked if row['controller'].startswith('wheel')]
            for row in picked:
                if not row['controller'].startswith('wheel'):
                    print(f"{row['robot']} {scenario} {row['controller']}: RMS velocity "
                          f"error of the tuned PID / this one = {pid[0] / row['rms_m_s']:.2f}")
            at_limit = [row['rms_m_s'] for row in picked if row['controller'].startswith('motors')]
            print(f"{picked[0]['robot']} {scenario}: a third of the tuned PID's RMS error is "
                  f"{pid[0] / 3 * 1e3:.1f} mm/s, the motors' limit {at_limit[0] * 1e3:.1f}")
    if args.figure:
        step_figure(args.figure, args.grid)
    return 0


def step_figure(path: str, grid_name: str) -> None:
    """Plot the 0.3 m/s step on the heavier robot: this package against the tuned PID."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    plant = unknown_robot(1.25)
    name, spec = 'step v 0.3 m/s', scenarios(False)['step v 0.3 m/s']
    runs = {'model (identified)': run(plant, ModelBase(
                *identified_model(plant), measurement_lag_s=ENCODER_LAG_S), name, spec),
            'model (default, uncalibrated)': run(plant, ModelBase(
                MODEL_ROBOT, MODEL_MOTOR, measurement_lag_s=ENCODER_LAG_S), name, spec)}
    gains, runs['wheel PID, tuned'] = tune_pid(plant, name, spec, GRIDS[grid_name])
    figure, axis = plt.subplots(figsize=(7, 4))
    for label, result in runs.items():
        axis.plot(result.column('t'), result.column('v'), label=label)
    axis.axhline(0.3, color='k', lw=0.5)
    axis.set(xlabel='t [s]', ylabel='v [m/s]', xlim=(0, 1.0),
             title='0 -> 0.3 m/s step, robot 25 % heavier than the model, 4 % dead band')
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=110)


if __name__ == '__main__':
    sys.exit(main())
