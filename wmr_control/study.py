"""The paper's study, headless: `study run` and `study compare`.

    study run --trajectory square --config c --tracked-point C --json out.json
    study compare --trajectory figure8 --out out/figure8

Configurations: (a) Kanayama on an ideal velocity plant, (b) Kanayama alone on the dynamic
robot through steady-state motor inversion, (c) Kanayama + computed torque.
"""

import argparse
import dataclasses
import json
import math
from pathlib import Path
import sys
from typing import Dict, List, Optional, Sequence

from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams, TRACKED_POINTS
from wmr_control.core.trajectories import make_trajectory, Trajectory, TRAJECTORY_NAMES
from wmr_control.errors import WmrError
from wmr_control.progress import Progress
from wmr_control.report import (condition_table, metrics_table, signals_from_columns,
                                write_figures, write_report)
from wmr_sim.closed_loop import CONFIGS, LOG_COLUMNS, LoopConfig, MEASUREMENTS, simulate


def _start_pose(text: Optional[str]):
    if text is None:
        return None
    try:
        values = tuple(float(part) for part in text.split(','))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'--start-pose takes x,y,theta in m,m,rad, got {text!r}') from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(
            f'--start-pose takes three finite numbers x,y,theta, got {text!r}')
    return values


def _add_common(parser: argparse.ArgumentParser, trajectory_default: Optional[str]) -> None:
    parser.add_argument('--trajectory', default=trajectory_default,
                        required=trajectory_default is None,
                        help=f'one of {", ".join(TRAJECTORY_NAMES)}')
    parser.add_argument('--tracked-point', choices=TRACKED_POINTS, default='P',
                        help='P: axle midpoint (default); C: centre of mass (the paper)')
    parser.add_argument('--duration', type=float, default=None,
                        help='seconds to run (default: the whole trajectory)')
    parser.add_argument('--rate', type=float, default=100.0, help='control rate [Hz]')
    parser.add_argument('--seed', type=int, default=0, help='seed of the sensor noise')
    parser.add_argument('--time-scale', type=float, default=1.0,
                        help='figure8 only: stretch time by this factor')
    parser.add_argument('--start-pose', type=_start_pose, default=None,
                        help="x,y,theta of the tracked point at t=0 (default: the paper's)")
    parser.add_argument('--settle-time', type=float, default=20.0,
                        help='RMS and max errors are taken after this time [s]')
    parser.add_argument('--measurement', choices=MEASUREMENTS, default='truth',
                        help='what the controllers see: the true state or encoder odometry')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')


def _loop_config(args, config: str, **changes) -> LoopConfig:
    return LoopConfig(config=config, tracked_point=args.tracked_point, rate_hz=args.rate,
                      duration_s=args.duration, seed=args.seed, start_pose=args.start_pose,
                      settle_time_s=args.settle_time, measurement=args.measurement, **changes)


def _trajectory(args) -> Trajectory:
    return make_trajectory(args.trajectory, time_scale=args.time_scale,
                           duration_s=args.duration)


def run_record(args, trajectory: Trajectory, loop: LoopConfig, label: str) -> Dict:
    """Simulate and return the JSON record {config, metrics} (and the log under '_log')."""
    progress = None if args.quiet else Progress(label)
    log = simulate(trajectory, loop, progress)
    config = loop.to_dict()
    config.update(trajectory=args.trajectory, time_scale=args.time_scale,
                  duration_s=float(log.column('t')[-1]))
    return {'config': config, 'metrics': log.metrics(), '_log': log}


def _public(record: Dict) -> Dict:
    return {key: value for key, value in record.items() if not key.startswith('_')}


def print_metrics(metrics: Dict, stream=None) -> None:
    """Metrics as aligned `name value` lines (to stdout by default)."""
    stream = sys.stdout if stream is None else stream
    for key, value in metrics.items():
        shown = 'n/a' if value is None else f'{value:.6g}'
        stream.write(f'{key:<24} {shown}\n')


def command_run(args) -> int:
    """`study run`: one configuration, metrics printed and optionally written as JSON."""
    trajectory = _trajectory(args)
    record = run_record(args, trajectory, _loop_config(args, args.config),
                        f'{args.trajectory} ({args.config}, {args.tracked_point})')
    print_metrics(record['metrics'])
    if args.json:
        Path(args.json).write_text(json.dumps(_public(record), indent=2) + '\n',
                                   encoding='utf-8')
    return 0


#: Conditions under which (b) and (c) are compared: name -> changes to LoopConfig.
def conditions() -> List[Dict]:
    """Robot and motor variations that show when the dynamic layer matters."""
    default_robot = RobotParams()
    friction = dataclasses.replace(default_robot, viscous_friction_N_m_s=0.02,
                                   coulomb_friction_N_m=0.1)
    return [
        {'condition': 'default (paper robot, Pololu 37D 50:1)', 'changes': {}},
        {'condition': 'heavy robot (m = 40 kg, I_c = 20 kg m^2)',
         'changes': {'robot': dataclasses.replace(default_robot, mass_kg=40.0,
                                                  inertia_kg_m2=20.0)}},
        {'condition': 'weak motor (19:1 gearbox, 0.78 N m stall)',
         'changes': {'motor': dataclasses.replace(MotorParams(), gear_ratio=19.0)}},
        {'condition': 'wheel friction known to the controllers (0.02 N m s, 0.1 N m)',
         'changes': {'robot': friction}},
        {'condition': 'wheel friction the controllers do not know',
         'changes': {'robot': friction, 'controller_robot': default_robot}},
        {'condition': 'slow control loop (10 Hz)', 'changes': {'rate_hz': 10.0}},
    ]


def command_compare(args) -> int:
    """`study compare`: (a), (b), (c) side by side, then (b) vs (c) under other conditions."""
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    trajectory = _trajectory(args)
    records = {config: run_record(args, trajectory, _loop_config(args, config),
                                  f'{args.trajectory}: config {config}')
               for config in ('a', 'b', 'c')}
    condition_rows = []
    for condition in conditions():
        changes = dict(condition['changes'])
        row = {'condition': condition['condition']}
        for config in ('b', 'c'):
            loop = _loop_config(args, config)
            loop = dataclasses.replace(loop, **changes)
            row[config] = run_record(args, trajectory, loop,
                                     f'{condition["condition"][:22]}: {config}')['metrics']
        condition_rows.append(row)
    metrics = {config: record['metrics'] for config, record in records.items()}
    summary = {'trajectory': args.trajectory,
               'runs': {config: _public(record) for config, record in records.items()},
               'conditions': condition_rows}
    (out_dir / 'metrics.json').write_text(json.dumps(summary, indent=2) + '\n',
                                          encoding='utf-8')
    runs = {config: signals_from_columns(LOG_COLUMNS, record['_log'].samples)
            for config, record in records.items()}
    figures = write_figures(runs, out_dir, args.trajectory)
    intro = [f'Trajectory `{args.trajectory}`, tracked point {args.tracked_point}, control at '
             f'{args.rate:g} Hz, errors after t = {args.settle_time:g} s, measurement: '
             f'{args.measurement}. Produced by `study compare` with the arguments '
             f'`{" ".join(sys.argv[1:])}`.']
    section = ('## (b) against (c) under other conditions\n\n'
               'The same trajectory with the robot, motor, friction or rate changed; '
               'everything else as above.\n\n' + condition_table(condition_rows))
    write_report(out_dir, f'Study: {args.trajectory}', intro, metrics, figures, [section])
    sys.stdout.write(metrics_table(metrics) + '\n\n' + condition_table(condition_rows) + '\n')
    sys.stdout.write(f'wrote {out_dir}/metrics.json, report.md and {", ".join(figures)}\n')
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Build the `study` command line."""
    parser = argparse.ArgumentParser(prog='study', description=__doc__.split('\n\n')[0])
    commands = parser.add_subparsers(dest='command', required=True)
    run = commands.add_parser('run', help='one configuration; metrics to stdout and JSON')
    _add_common(run, None)
    run.add_argument('--config', choices=CONFIGS, default='c')
    run.add_argument('--json', default=None, help='write {config, metrics} to this file')
    run.set_defaults(handler=command_run)
    compare = commands.add_parser('compare', help='(a), (b), (c) side by side, with figures')
    _add_common(compare, 'square')
    compare.add_argument('--out', required=True, help='folder for metrics.json, report.md, PNGs')
    compare.set_defaults(handler=command_compare)
    from wmr_control.robustness import command_robustness, FACTORS
    robustness = commands.add_parser('robustness', help='how tracking holds up when the model '
                                     'is wrong or the sensing poor')
    robustness.add_argument('--out', required=True, help='folder for the report')
    robustness.add_argument('--trajectory', default='figure8')
    robustness.add_argument('--duration', type=float, default=60.0)
    robustness.add_argument('--settle-time', type=float, default=10.0)
    robustness.add_argument('--samples', type=int, default=5, help='values per factor')
    robustness.add_argument('--factors', nargs='*', choices=list(FACTORS), default=None)
    robustness.add_argument('--monte-carlo', type=int, default=1000,
                            help='draws of all plant factors at once (0: none)')
    robustness.add_argument('--monte-carlo-scalar', type=int, default=50,
                            help='how many of them also run c_identified and d')
    robustness.add_argument('--seed', type=int, default=0)
    robustness.set_defaults(handler=command_robustness)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the `study` executable."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except WmrError as error:
        parser.exit(2, f'study: error: {error}\n')


if __name__ == '__main__':
    sys.exit(main())
