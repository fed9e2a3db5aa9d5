"""`study robustness`: how tracking holds up when the model is wrong or the sensing is poor.

One factor at a time, over a range of values, on the same trajectory, for four controllers:
  b            kinematic only (steady-state motor inversion) with the nominal model;
  c            computed torque with the nominal model;
  c_identified computed torque with the model identified from an excitation run of that
               very robot (core/identification.py, open loop, 60 s);
  d            adaptive computed torque starting from the nominal model.
The nominal robot is the paper's with wheel friction (0.02 N m s, 0.1 N m per wheel); the
factors change the simulated robot (or its sensing, or the loop), never the nominal model.
"""

import dataclasses
import json
import math
from pathlib import Path
import sys
from typing import Callable, Dict, List, Tuple

import numpy as np

from wmr_control.core.identification import fit_motor, fit_rigid_body, to_params
from wmr_control.core.motor import DcMotor, MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectories import make_trajectory
from wmr_control.progress import Progress
from wmr_control.report import plt
from wmr_sim.closed_loop import LoopConfig, simulate
from wmr_sim.plant import EncoderParams, Plant, PlantParams

NOMINAL_ROBOT = RobotParams(viscous_friction_N_m_s=0.02, coulomb_friction_N_m=0.1)
NOMINAL_MOTOR = MotorParams()
CONTROLLERS = ('b', 'c', 'c_identified', 'd')


def _scaled_motor(factor: float) -> MotorParams:
    return dataclasses.replace(NOMINAL_MOTOR,
                               torque_constant_N_m_per_A=NOMINAL_MOTOR.torque_constant_N_m_per_A
                               * factor,
                               back_emf_constant_V_s_per_rad=(
                                   NOMINAL_MOTOR.back_emf_constant_V_s_per_rad * factor))


#: name -> (label, (low, high), how a value changes the run: value -> LoopConfig changes).
FACTORS: Dict[str, Tuple[str, Tuple[float, float], Callable[[float], Dict]]] = {
    'mass': ('robot mass / nominal', (0.5, 1.5), lambda f: {
        'robot': dataclasses.replace(NOMINAL_ROBOT, mass_kg=NOMINAL_ROBOT.mass_kg * f)}),
    'inertia': ('robot inertia / nominal', (0.5, 1.5), lambda f: {
        'robot': dataclasses.replace(NOMINAL_ROBOT,
                                     inertia_kg_m2=NOMINAL_ROBOT.inertia_kg_m2 * f)}),
    'friction': ('wheel friction / nominal', (0.5, 1.5), lambda f: {
        'robot': dataclasses.replace(
            NOMINAL_ROBOT, viscous_friction_N_m_s=NOMINAL_ROBOT.viscous_friction_N_m_s * f,
            coulomb_friction_N_m=NOMINAL_ROBOT.coulomb_friction_N_m * f)}),
    'motor_constant': ('motor constant / nominal', (0.5, 1.5), lambda f: {
        'motor': _scaled_motor(f)}),
    'battery': ('battery voltage / nominal (sag)', (0.7, 1.0), lambda f: {
        'motor': dataclasses.replace(NOMINAL_MOTOR,
                                     battery_voltage_V=NOMINAL_MOTOR.battery_voltage_V * f)}),
    'noise': ('encoder angle noise std [rad]', (0.0, 0.01), lambda f: {
        'measurement': 'encoders', 'encoder': EncoderParams(angle_noise_std_rad=f)}),
    'encoder': ('encoder counts per wheel turn', (200.0, 3200.0), lambda f: {
        'measurement': 'encoders', 'encoder': EncoderParams(counts_per_rev=int(round(f)))}),
    'rate': ('control rate [Hz]', (10.0, 200.0), lambda f: {'rate_hz': f}),
    'delay': ('command delay [control periods]', (0.0, 1.0), lambda f: {
        'command_delay_steps': int(round(f))}),
}


def identified_model(robot: RobotParams, motor: MotorParams) -> Tuple[RobotParams, MotorParams]:
    """Identify this robot as `identify` would: an open-loop excitation run, then the fit."""
    plant = Plant(PlantParams(robot, motor))
    dt, rows = 0.01, []
    for k in range(6000):
        t = k * dt
        duty = (0.5 * math.sin(0.5 * t + 0.005 * t * t) + 0.3 * math.sin(2.1 * t),
                0.5 * math.sin(0.7 * t) + 0.3 * math.sin(1.3 * t + 1.0))
        rows.append((*plant.wheel_speeds_rad_s, *plant.last_drive_torques_N_m,
                     *plant.wheel_angles_rad, *duty))
        plant.step(dt, *duty)
    data = np.array(rows)
    body = fit_rigid_body(dt, data[:, 0], data[:, 1], data[:, 2], data[:, 3],
                          robot.wheel_radius_m, robot.half_track_m)
    driver = DcMotor(NOMINAL_MOTOR)  # the duty -> voltage map the user believes in
    effective = (np.array([driver.voltage_V(u) for u in data[:-1, 6]])
                 / NOMINAL_MOTOR.battery_voltage_V)
    drive = fit_motor(effective, np.diff(data[:, 4]) / dt, data[1:, 2],
                      NOMINAL_MOTOR.battery_voltage_V)
    found_robot, found_motor = to_params(body, drive, NOMINAL_ROBOT, NOMINAL_MOTOR)
    return found_robot, found_motor


def run_factor(name: str, values: List[float], trajectory_name: str, duration_s: float,
               settle_time_s: float, progress: Callable[[float], None]) -> Dict:
    """RMS and max position error of every controller at every value of one factor."""
    label, _, changes_for = FACTORS[name]
    trajectory = make_trajectory(trajectory_name, duration_s=duration_s)
    results = {controller: {'rms_position_error_m': [], 'max_position_error_m': []}
               for controller in CONTROLLERS}
    for index, value in enumerate(values):
        changes = changes_for(value)
        plant_robot = changes.get('robot', NOMINAL_ROBOT)
        plant_motor = changes.get('motor', NOMINAL_MOTOR)
        for controller in CONTROLLERS:
            model_robot, model_motor = NOMINAL_ROBOT, NOMINAL_MOTOR
            if controller == 'c_identified':
                model_robot, model_motor = identified_model(plant_robot, plant_motor)
            loop = LoopConfig(config=controller[0], duration_s=duration_s,
                              settle_time_s=settle_time_s, robot=plant_robot, motor=plant_motor,
                              controller_robot=model_robot, controller_motor=model_motor,
                              max_substep_s=5e-3,
                              **{k: v for k, v in changes.items() if k not in ('robot', 'motor')})
            metrics = simulate(trajectory, loop).metrics()
            for key in results[controller]:
                results[controller][key].append(metrics[key])
        progress((index + 1) / len(values))
    return {'label': label, 'values': list(values), 'results': results}


MONTE_CARLO_FACTORS = ('mass', 'inertia', 'friction', 'motor_constant', 'battery')


def _plant_for(draw: Dict[str, float]) -> Tuple[RobotParams, MotorParams]:
    robot = dataclasses.replace(
        NOMINAL_ROBOT, mass_kg=NOMINAL_ROBOT.mass_kg * draw['mass'],
        inertia_kg_m2=NOMINAL_ROBOT.inertia_kg_m2 * draw['inertia'],
        viscous_friction_N_m_s=NOMINAL_ROBOT.viscous_friction_N_m_s * draw['friction'],
        coulomb_friction_N_m=NOMINAL_ROBOT.coulomb_friction_N_m * draw['friction'])
    motor = dataclasses.replace(_scaled_motor(draw['motor_constant']),
                                battery_voltage_V=NOMINAL_MOTOR.battery_voltage_V
                                * draw['battery'])
    return robot, motor


def monte_carlo(draws: int, scalar_draws: int, trajectory_name: str, duration_s: float,
                settle_time_s: float, seed: int, progress: Callable[[float], None]) -> Dict:
    """All five plant factors drawn at once, uniformly in their ranges (seeded).

    (b) and (c) run every draw at once on the batch simulator; (c identified) and (d), which
    it does not have, run the first ``scalar_draws`` draws on the single-robot simulator.
    """
    from wmr_sim.batch import BatchModel, simulate_batch
    rng = np.random.default_rng(seed)
    samples = [{name: float(rng.uniform(*FACTORS[name][1])) for name in MONTE_CARLO_FACTORS}
               for _ in range(draws)]
    plants = [_plant_for(draw) for draw in samples]
    trajectory = make_trajectory(trajectory_name, duration_s=duration_s)
    plant_model = BatchModel.from_params([p[0] for p in plants], [p[1] for p in plants])
    nominal = BatchModel.from_params([NOMINAL_ROBOT] * draws, [NOMINAL_MOTOR] * draws)
    rms: Dict[str, List[float]] = {}
    for step, config in enumerate(('b', 'c')):
        result = simulate_batch(trajectory, plant_model, config, controller=nominal,
                                duration_s=duration_s, max_substep_s=5e-3)
        rms[config] = [float(v) for v in result.metrics(settle_time_s)['rms_position_error_m']]
        progress((step + 1) / 3)
    for controller in ('c_identified', 'd'):
        rms[controller] = []
    for index, (robot, motor) in enumerate(plants[:scalar_draws]):
        identified = identified_model(robot, motor)
        for controller, model in (('c_identified', identified),
                                  ('d', (NOMINAL_ROBOT, NOMINAL_MOTOR))):
            loop = LoopConfig(config=controller[0], duration_s=duration_s,
                              settle_time_s=settle_time_s, robot=robot, motor=motor,
                              controller_robot=model[0], controller_motor=model[1],
                              max_substep_s=5e-3)
            rms[controller].append(simulate(trajectory, loop).metrics()['rms_position_error_m'])
        progress(2 / 3 + (index + 1) / (3 * max(scalar_draws, 1)))
    return {'draws': samples, 'rms_position_error_m': rms, 'seed': seed}


def plot_monte_carlo(result: Dict, path: Path) -> None:
    """Box plot of the RMS errors per controller (log scale)."""
    figure, axis = plt.subplots(figsize=(6.4, 4.0))
    data = [result['rms_position_error_m'][c] for c in CONTROLLERS]
    axis.boxplot(data)
    axis.set_xticks(range(1, len(data) + 1),
                    [f'{c}\n({len(d)} runs)' for c, d in zip(CONTROLLERS, data)])
    axis.set_yscale('log')
    axis.set_ylabel('RMS position error [m]')
    axis.set_title('Monte Carlo over the plant factors, drawn at once')
    axis.grid(True, which='both', alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def plot_factor(name: str, sweep: Dict, path: Path) -> None:
    """Error against the factor's value, one line per controller."""
    figure, axis = plt.subplots(figsize=(6.4, 4.0))
    for controller in CONTROLLERS:
        axis.plot(sweep['values'], sweep['results'][controller]['rms_position_error_m'],
                  marker='o', label=controller)
    axis.set_yscale('log')
    axis.set_xlabel(sweep['label'])
    axis.set_ylabel('RMS position error [m]')
    axis.set_title(f'robustness: {name}')
    axis.grid(True, which='both', alpha=0.3)
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def command_robustness(args) -> int:
    """`study robustness`: sweeps, table, plots, robustness.json and report.md."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = args.factors or list(FACTORS)
    sweeps = {}
    for name in names:
        low, high = FACTORS[name][1]
        values = [float(v) for v in np.linspace(low, high, args.samples)]
        if name == 'delay':
            values = [0.0, 1.0]
        sweeps[name] = run_factor(name, values, args.trajectory, args.duration, args.settle_time,
                                  Progress(f'robustness: {name}'))
        plot_factor(name, sweeps[name], out / f'robustness_{name}.png')
    summary = {'sweeps': sweeps}
    if args.monte_carlo:
        summary['monte_carlo'] = monte_carlo(args.monte_carlo, args.monte_carlo_scalar,
                                             args.trajectory, args.duration, args.settle_time,
                                             args.seed, Progress('robustness: Monte Carlo'))
        plot_monte_carlo(summary['monte_carlo'], out / 'robustness_monte_carlo.png')
    (out / 'robustness.json').write_text(json.dumps(summary, indent=2) + '\n',
                                         encoding='utf-8')
    lines = ['# Robustness study', '',
             f'Trajectory `{args.trajectory}`, {args.duration:g} s, RMS position error after '
             f'{args.settle_time:g} s, one factor at a time; nominal model: the robot of the '
             'paper '
             'with wheel friction 0.02 N m s and 0.1 N m, Pololu 37D 50:1. Produced by '
             f'`study {" ".join(sys.argv[1:])}`.', '']
    for name, sweep in sweeps.items():
        lines += [f'## {name}: {sweep["label"]}', '',
                  '| value | ' + ' | '.join(CONTROLLERS) + ' |',
                  '|---|' + '---|' * len(CONTROLLERS)]
        for index, value in enumerate(sweep['values']):
            cells = [f'{sweep["results"][c]["rms_position_error_m"][index]:.3g}'
                     for c in CONTROLLERS]
            lines.append(f'| {value:g} | ' + ' | '.join(cells) + ' |')
        lines += ['', f'![{name}](robustness_{name}.png)', '']
    if args.monte_carlo:
        result = summary['monte_carlo']['rms_position_error_m']
        lines += ['## Monte Carlo: every plant factor drawn at once', '',
                  f'Mass, inertia, friction and motor constant uniform in [0.5, 1.5] x nominal, '
                  f'battery in [0.7, 1.0] x nominal, seed {args.seed}.', '',
                  '| controller | runs | median | 90th percentile | max |',
                  '|---|---|---|---|---|']
        for controller in CONTROLLERS:
            values = np.array(result[controller])
            lines.append(f'| {controller} | {values.size} | {np.median(values):.3g} | '
                         f'{np.percentile(values, 90):.3g} | {values.max():.3g} |')
        lines += ['', '![Monte Carlo](robustness_monte_carlo.png)', '']
    (out / 'report.md').write_text('\n'.join(lines) + '\n', encoding='utf-8')
    sys.stdout.write(f'wrote {out}/robustness.json, report.md and {len(sweeps)} figures\n')
    return 0
