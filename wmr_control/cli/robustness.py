"""`study robustness`: how tracking holds up when the model is wrong or the sensing is poor.

One factor at a time, over a range of values, on each trajectory, for four controllers:
  b            kinematic only (steady-state motor inversion) with the nominal model;
  c            computed torque with the nominal model;
  c_identified computed torque with the model identified from that very robot the way a
               real robot can: 30 s of random held duties, the encoder counts (1600 per
               turn), its mass weighed (core.identification.fit_from_counts);
  d            adaptive computed torque starting from the nominal model.
The nominal robot is the paper's with wheel friction (0.02 N m s, 0.1 N m per wheel); the
factors change the simulated robot (or its sensing, or the loop), never the nominal model.
Then a Monte Carlo draws every plant factor at once and runs every controller on the same
draws, with bootstrap 95 % intervals of the median and the 90th percentile.
"""

import dataclasses
import json
from pathlib import Path
import sys
from typing import Callable, Dict, List, Sequence, Tuple

import numpy as np

from wmr_control.cli.progress import Progress
from wmr_control.cli.report import pyplot
from wmr_control.core.identification import fit_from_counts, to_params_from_duty
from wmr_control.core.metrics import position_figure
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectory_catalog import make_trajectory
from wmr_sim.closed_loop import fastest_engine, LoopConfig, simulate
from wmr_sim.compiled import counts_for_duties
from wmr_sim.plant import EncoderParams, PlantParams

NOMINAL_ROBOT = RobotParams(viscous_friction_N_m_s=0.02, coulomb_friction_N_m=0.1)
NOMINAL_MOTOR = MotorParams()
CONTROLLERS = ('b', 'c', 'c_identified', 'd')


def _robot(**scales: float) -> RobotParams:
    """Give the nominal robot with fields scaled (friction scales both of its terms)."""
    changes = {}
    for name, factor in scales.items():
        if name == 'friction':
            changes['viscous_friction_N_m_s'] = NOMINAL_ROBOT.viscous_friction_N_m_s * factor
            changes['coulomb_friction_N_m'] = NOMINAL_ROBOT.coulomb_friction_N_m * factor
        else:
            changes[name] = getattr(NOMINAL_ROBOT, name) * factor
    return dataclasses.replace(NOMINAL_ROBOT, **changes)


def _motor(**values: float) -> MotorParams:
    """Give the nominal motor with fields scaled (deadband_duty is set, not scaled)."""
    changes = {name: (value if name == 'deadband_duty' else getattr(NOMINAL_MOTOR, name) * value)
               for name, value in values.items()}
    return dataclasses.replace(NOMINAL_MOTOR, **changes)


#: name -> (label, (low, high), how a value changes the run: value -> LoopConfig changes).
FACTORS: Dict[str, Tuple[str, Tuple[float, float], Callable[[float], Dict]]] = {
    'mass': ('robot mass / nominal', (0.5, 1.5), lambda f: {'robot': _robot(mass_kg=f)}),
    'inertia': ('robot inertia / nominal', (0.5, 1.5),
                lambda f: {'robot': _robot(inertia_kg_m2=f)}),
    'friction': ('wheel friction / nominal', (0.5, 1.5),
                 lambda f: {'robot': _robot(friction=f)}),
    'k_t': ('torque constant k_t / nominal (k_e nominal)', (0.8, 1.2),
            lambda f: {'motor': _motor(torque_constant_N_m_per_A=f)}),
    'k_e': ('back-EMF constant k_e / nominal (k_t nominal)', (0.8, 1.2),
            lambda f: {'motor': _motor(back_emf_constant_V_s_per_rad=f)}),
    'resistance': ('armature resistance / nominal (temperature)', (0.8, 1.4),
                   lambda f: {'motor': _motor(armature_resistance_ohm=f)}),
    'battery': ('battery voltage / nominal (sag)', (0.7, 1.0),
                lambda f: {'motor': _motor(battery_voltage_V=f)}),
    'deadband': ('driver dead band [duty]', (0.0, 0.1),
                 lambda f: {'motor': _motor(deadband_duty=f)}),
    'wheel_radius': ('wheel radius / nominal', (0.95, 1.05),
                     lambda f: {'robot': _robot(wheel_radius_m=f)}),
    'half_track': ('half track / nominal', (0.95, 1.05),
                   lambda f: {'robot': _robot(half_track_m=f)}),
    'noise': ('encoder angle noise std [rad]', (0.0, 0.01), lambda f: {
        'measurement': 'encoders', 'encoder': EncoderParams(angle_noise_std_rad=f)}),
    'encoder': ('encoder counts per wheel turn', (200.0, 3200.0), lambda f: {
        'measurement': 'encoders', 'encoder': EncoderParams(counts_per_rev=int(round(f)))}),
    'rate': ('control rate [Hz]', (10.0, 200.0), lambda f: {'rate_hz': f}),
    'delay': ('command delay [control periods]', (0.0, 3.0), lambda f: {
        'command_delay_steps': int(round(f))}),
    'jitter': ('timing jitter [fraction of the period]', (0.0, 0.5), lambda f: {
        'period_jitter': f, 'measurement': 'encoders'}),
}
#: Factors whose sweep takes whole numbers.
INTEGER_FACTORS = ('delay',)


def identified_model(robot: RobotParams, motor: MotorParams,
                     seed: int = 0) -> Tuple[RobotParams, MotorParams]:
    """Identify this robot as a real one can be: held random duties, encoder counts, mass.

    30 s at 100 Hz of duties held 0.3 to 1 s, 1600 counts per turn; the fit knows the wheel
    geometry and battery voltage the user believes in (nominal) and the weighed mass.
    """
    rng = np.random.default_rng(seed)
    steps, dt = 3000, 0.01

    def held():
        levels: List[float] = []
        while len(levels) < steps:
            levels += [float(rng.uniform(-0.7, 0.9))] * int(rng.uniform(30, 100))
        return np.array(levels[:steps])
    duty_right, duty_left = held(), held()
    t = np.arange(steps + 1) * dt
    right, left = counts_for_duties(PlantParams(robot, motor), t, duty_right, duty_left, 1600,
                                    max_substep_s=5e-3)
    fit = fit_from_counts(t, right, left, duty_right, duty_left, 1600,
                          NOMINAL_ROBOT.wheel_radius_m, NOMINAL_ROBOT.half_track_m,
                          NOMINAL_MOTOR.battery_voltage_V, bootstrap=0)
    found_robot, found_motor, _ = to_params_from_duty(fit, NOMINAL_ROBOT, NOMINAL_MOTOR,
                                                      robot.mass_kg)
    return found_robot, found_motor


def _run(trajectory, controller: str, plant_robot: RobotParams, plant_motor: MotorParams,
         duration_s: float, settle_time_s: float, changes: Dict, identified=None) -> Dict:
    model = identified if controller == 'c_identified' else (NOMINAL_ROBOT, NOMINAL_MOTOR)
    loop = LoopConfig(config=controller[0], duration_s=duration_s, settle_time_s=settle_time_s,
                      robot=plant_robot, motor=plant_motor, controller_robot=model[0],
                      controller_motor=model[1], max_substep_s=5e-3,
                      **{k: v for k, v in changes.items() if k not in ('robot', 'motor')})
    # The true pose's figures: with encoder odometry the run reports its odometry's too.
    metrics = simulate(trajectory, loop, engine=fastest_engine(loop)).metrics()
    return {key: position_figure(metrics, key)
            for key in ('rms_position_error_m', 'max_position_error_m')}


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
        identified = identified_model(plant_robot, plant_motor)
        for controller in CONTROLLERS:
            metrics = _run(trajectory, controller, plant_robot, plant_motor, duration_s,
                           settle_time_s, changes, identified)
            for key in results[controller]:
                results[controller][key].append(metrics[key])
        progress((index + 1) / len(values))
    return {'label': label, 'values': list(values), 'results': results}


MONTE_CARLO_FACTORS = ('mass', 'inertia', 'friction', 'k_t', 'k_e', 'resistance', 'battery',
                       'deadband')


def _plant_for(draw: Dict[str, float]) -> Tuple[RobotParams, MotorParams]:
    robot = _robot(mass_kg=draw['mass'], inertia_kg_m2=draw['inertia'],
                   friction=draw['friction'])
    motor = _motor(torque_constant_N_m_per_A=draw['k_t'],
                   back_emf_constant_V_s_per_rad=draw['k_e'],
                   armature_resistance_ohm=draw['resistance'],
                   battery_voltage_V=draw['battery'], deadband_duty=draw['deadband'])
    return robot, motor


def bootstrap_interval(values: Sequence[float], statistic: Callable, seed: int = 0,
                       resamples: int = 2000) -> Tuple[float, float, float]:
    """Give (statistic, 2.5 % and 97.5 % bootstrap quantiles) of ``values``."""
    values = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, values.size, (resamples, values.size))
    resampled = np.array([statistic(values[row]) for row in picks])
    low, high = np.percentile(resampled, [2.5, 97.5])
    return float(statistic(values)), float(low), float(high)


def monte_carlo(draws: int, trajectory_name: str, duration_s: float, settle_time_s: float,
                seed: int, progress: Callable[[float], None]) -> Dict:
    """Draw every plant factor at once, uniformly in its range (seeded), and run them.

    Every controller runs the same draws, on the single-robot simulator.
    """
    rng = np.random.default_rng(seed)
    samples = [{name: float(rng.uniform(*FACTORS[name][1])) for name in MONTE_CARLO_FACTORS}
               for _ in range(draws)]
    trajectory = make_trajectory(trajectory_name, duration_s=duration_s)
    rms: Dict[str, List[float]] = {controller: [] for controller in CONTROLLERS}
    for index, draw in enumerate(samples):
        robot, motor = _plant_for(draw)
        identified = identified_model(robot, motor, seed=index)
        for controller in CONTROLLERS:
            rms[controller].append(_run(trajectory, controller, robot, motor, duration_s,
                                        settle_time_s, {}, identified)['rms_position_error_m'])
        progress((index + 1) / max(draws, 1))
    summary = {controller: {'median': bootstrap_interval(values, np.median, seed),
                            'p90': bootstrap_interval(values, lambda v: np.percentile(v, 90),
                                                      seed)}
               for controller, values in rms.items()}
    return {'draws': samples, 'rms_position_error_m': rms, 'summary': summary, 'seed': seed}


def plot_monte_carlo(result: Dict, path: Path) -> None:
    """Box plot of the RMS errors per controller (log scale)."""
    figure, axis = pyplot().subplots(figsize=(6.4, 4.0))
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
    pyplot().close(figure)


def plot_factor(name: str, sweep: Dict, path: Path) -> None:
    """Error against the factor's value, one line per controller."""
    figure, axis = pyplot().subplots(figsize=(6.4, 4.0))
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
    pyplot().close(figure)


def sweep_values(name: str, samples: int) -> List[float]:
    """Give the ``samples`` values a factor is swept over (whole numbers where it must be)."""
    low, high = FACTORS[name][1]
    if name in INTEGER_FACTORS:
        return [float(v) for v in range(int(low), int(high) + 1)]
    return [float(v) for v in np.linspace(low, high, samples)]


def run_study(trajectories: Sequence[str], names: Sequence[str], samples: int,
              duration_s: float, settle_time_s: float, draws: int, seed: int,
              quiet: bool = False) -> Dict:
    """Run the sweeps on each trajectory and the Monte Carlo on the first; give all results."""
    def progress(label):
        return (lambda fraction: None) if quiet else Progress(label)
    sweeps = {trajectory: {name: run_factor(name, sweep_values(name, samples), trajectory,
                                            duration_s, settle_time_s,
                                            progress(f'robustness: {trajectory} {name}'))
                           for name in names}
              for trajectory in trajectories}
    result = {'sweeps': sweeps, 'duration_s': duration_s, 'settle_time_s': settle_time_s,
              'samples': samples, 'trajectories': list(trajectories)}
    if draws:
        result['monte_carlo'] = monte_carlo(draws, trajectories[0], duration_s, settle_time_s,
                                            seed, progress('robustness: Monte Carlo'))
    return result


def tables(result: Dict) -> List[str]:
    """Give the markdown tables of a run_study result.

    Per factor, each controller's RMS error at each value on each trajectory; then the Monte
    Carlo's medians and 90th percentiles with their 95 % intervals.
    """
    lines = []
    trajectories = result['trajectories']
    names = list(result['sweeps'][trajectories[0]])
    header = ' | '.join(f'{c} ({t})' for t in trajectories for c in CONTROLLERS)
    lines += ['| factor | value | ' + header + ' |',
              '|---|---|' + '---|' * (len(CONTROLLERS) * len(trajectories))]
    for name in names:
        first = result['sweeps'][trajectories[0]][name]
        for index, value in enumerate(first['values']):
            cells = [f"{result['sweeps'][t][name]['results'][c]['rms_position_error_m'][i]:.3g}"
                     for t in trajectories for c in CONTROLLERS for i in (index,)]
            lines.append(f"| {first['label'] if index == 0 else ''} | {value:g} | "
                         + ' | '.join(cells) + ' |')
    if 'monte_carlo' in result:
        summary = result['monte_carlo']['summary']
        runs = len(result['monte_carlo']['draws'])
        lines += ['', f'Monte Carlo ({trajectories[0]}, {runs} draws of every plant factor at '
                  f"once, seed {result['monte_carlo']['seed']}; every controller on the same "
                  'draws), RMS position error [m] with bootstrap 95 % intervals:', '',
                  '| controller | median [95 % interval] | 90th percentile [95 % interval] |',
                  '|---|---|---|']
        for controller in CONTROLLERS:
            median, p90 = summary[controller]['median'], summary[controller]['p90']
            lines.append(f'| {controller} | {median[0]:.3g} [{median[1]:.3g}, {median[2]:.3g}] '
                         f'| {p90[0]:.3g} [{p90[1]:.3g}, {p90[2]:.3g}] |')
    return lines


def command_robustness(args) -> int:
    """`study robustness`: sweeps, tables, plots, robustness.json and report.md."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = args.factors or list(FACTORS)
    result = run_study(args.trajectory, names, args.samples, args.duration, args.settle_time,
                       args.monte_carlo, args.seed)
    for trajectory, sweeps in result['sweeps'].items():
        for name, sweep in sweeps.items():
            plot_factor(f'{trajectory}: {name}', sweep,
                        out / f'robustness_{trajectory}_{name}.png')
    if args.monte_carlo:
        plot_monte_carlo(result['monte_carlo'], out / 'robustness_monte_carlo.png')
    (out / 'robustness.json').write_text(json.dumps(result, indent=2) + '\n', encoding='utf-8')
    settle = ('a settle time derived from convergence' if args.settle_time is None
              else f'{args.settle_time:g} s')
    lines = ['# Robustness study', '',
             f"Trajectories {', '.join(args.trajectory)}, {args.duration:g} s, RMS position "
             f'error after {settle}, one factor at a time; nominal model: the '
             'robot of the paper with wheel friction 0.02 N m s and 0.1 N m, Pololu 37D 50:1. '
             f'Produced by `study {" ".join(sys.argv[1:])}`.', ''] + tables(result) + ['']
    lines += [f'![{path.stem}]({path.name})' for path in sorted(out.glob('robustness_*.png'))]
    (out / 'report.md').write_text('\n'.join(lines) + '\n', encoding='utf-8')
    sys.stdout.write(f'wrote {out}/robustness.json, report.md and the figures\n')
    return 0
