"""The paper's study, headless: `study run` and `study compare`.

    study run --trajectory square --config c --tracked-point C --json out.json
    study compare --trajectory figure8 --out out/figure8

Configurations: (a) Kanayama on an ideal velocity plant, (b) Kanayama alone on the dynamic
robot through steady-state motor inversion, (c) Kanayama + computed torque, (d) Kanayama +
adaptive computed torque.
"""

import argparse
import dataclasses
import json
import math
import os
from pathlib import Path
import sys
import tempfile
from typing import Dict, List, Optional, Sequence, Tuple

from wmr_control.cli.progress import Progress
from wmr_control.cli.report import (condition_table, metrics_table, plot_estimates,
                                    signals_from_columns, write_figures, write_report)
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams, TRACKED_POINTS
from wmr_control.core.trajectories import Trajectory
from wmr_control.core.trajectory_catalog import make_trajectory, TRAJECTORY_NAMES
from wmr_control.errors import InvalidParameterError, WmrError
from wmr_sim.closed_loop import (CONFIGS, fastest_engine, LOG_COLUMNS, LoopConfig, MEASUREMENTS,
                                 simulate)
from wmr_sim.plant import EncoderParams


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
    parser.add_argument('--seed', type=int, default=0,
                        help='seed of the encoder noise (with --encoder-noise)')
    parser.add_argument('--encoder-noise', type=float, default=0.0,
                        help='std of a Gaussian error on the wheel angles before the encoders '
                        'quantise them [rad]; needs --measurement encoders')
    parser.add_argument('--time-scale', type=float, default=1.0,
                        help='figure8 only: stretch time by this factor')
    parser.add_argument('--start-pose', type=_start_pose, default=None,
                        help="x,y,theta of the tracked point at t=0 (default: the paper's)")
    parser.add_argument('--settle-time', type=float, default=None,
                        help='steady-state errors are taken after this time [s] (default: '
                        'derived from convergence: from when the error stays within twice '
                        'its level over the last quarter of the run)')
    parser.add_argument('--measurement', choices=MEASUREMENTS, default='truth',
                        help='what the controllers see: the true state or encoder odometry')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')


def _loop_config(args, config: str, **changes) -> LoopConfig:
    if args.encoder_noise and args.measurement != 'encoders':
        raise InvalidParameterError(
            f'--encoder-noise {args.encoder_noise:g} acts on the encoders, which the '
            'controllers read only with --measurement encoders')
    fields = dict(config=config, tracked_point=args.tracked_point, rate_hz=args.rate,
                  duration_s=args.duration, seed=args.seed, start_pose=args.start_pose,
                  settle_time_s=args.settle_time, measurement=args.measurement,
                  encoder=EncoderParams(angle_noise_std_rad=args.encoder_noise))
    fields.update(changes)
    return LoopConfig(**fields)


#: sim_plant's parameters that are the study's options: a robot file may not set them.
STUDY_OPTIONS = {'seed': '--seed', 'rate': '--rate', 'measurement': '--measurement',
                 'start.x': '--start-pose', 'start.y': '--start-pose',
                 'start.theta': '--start-pose'}
#: sim_plant's parameters that describe the robot (the rest are the node's settings).
ROBOT_FILE_KEYS = ('robot.', 'motor.', 'truth.', 'fault.', 'encoder.', 'max_substep',
                   'supervisor')


def plant_file(path: str, encoder_noise_rad: float) -> Dict:
    """Give the LoopConfig fields of the simulated robot in a params file, as the tracker would.

    sim_plant takes /** and its own section (the robot it simulates); the controllers take
    /** only (their model): a robot that only sim_plant's section describes is one the model
    does not know. Every key is used or refused (InvalidParameterError naming it).
    """
    from wmr_control.cli.pipeline import load_params_file, simulated_robot
    from wmr_control.ros import params as ros_params
    from wmr_sim.sim_plant import SPECS, simulated_plant   # rclpy only when a file is given
    given = simulated_robot(path)        # a typo or another node's section is refused there
    for name in sorted(given):
        if name in STUDY_OPTIONS:
            raise InvalidParameterError(f"--plant-params {path}: {name} is the study's own "
                                        f'option: give {STUDY_OPTIONS[name]} instead')
        if not name.startswith(ROBOT_FILE_KEYS):
            raise InvalidParameterError(f"--plant-params {path}: {name} is sim_plant's node "
                                        'setting, not the robot: the study has none')
    if 'encoder.noise' in given and encoder_noise_rad and \
            float(given['encoder.noise']) != encoder_noise_rad:
        raise InvalidParameterError(f'--plant-params {path}: encoder.noise '
                                    f"{given['encoder.noise']!r} differs from --encoder-noise "
                                    f'{encoder_noise_rad!r}: give one')
    values = {spec.name: spec.default for spec in SPECS}
    values['encoder.noise'] = encoder_noise_rad
    values.update(given)
    plant, encoder, faults = simulated_plant(values)
    shared = load_params_file(path).get('**', {})
    model = {spec.name: shared.get(spec.name, spec.default)
             for spec in ros_params.ROBOT_SPECS + ros_params.MOTOR_SPECS}
    return dict(robot=plant.robot, motor=plant.motor, truth=plant.truth, encoder=encoder,
                faults=faults, max_substep_s=float(values['max_substep']),
                supervisor=bool(values['supervisor']),
                controller_robot=ros_params.robot_params(model),
                controller_motor=ros_params.motor_params(model))


def check_writable(path, what: str) -> None:
    """Refuse an output path (a file, or the folder of --out) before the run, not after it."""
    path = Path(path)
    folder = path if what == '--out' else path.parent
    existing = folder
    while not existing.exists():
        existing = existing.parent
    refused = not existing.is_dir() or not os.access(existing, os.W_OK) or (
        what != '--out' and path.is_dir())
    if not refused:
        # Permission bits are not the whole answer (root, /proc, a read-only mount): try.
        try:
            with tempfile.NamedTemporaryFile(dir=existing):
                pass
        except OSError:
            refused = True
    if refused:
        raise InvalidParameterError(f'{what} {path}: cannot write there; choose a file in a '
                                    'folder you can write to')


def _trajectory(args) -> Trajectory:
    return make_trajectory(args.trajectory, time_scale=args.time_scale,
                           duration_s=args.duration)


def run_record(args, trajectory: Trajectory, loop: LoopConfig, label: str) -> Dict:
    """Simulate and return the JSON record {config, metrics} (and the log under '_log')."""
    progress = None if args.quiet else Progress(label)
    # Compiled where it can be (b, c and d on the true state): the same log to 1e-9, faster.
    log = simulate(trajectory, loop, progress, engine=fastest_engine(loop))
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
        if value is None:
            shown = 'n/a'
        elif isinstance(value, bool):
            shown = 'yes' if value else 'no'
        elif isinstance(value, list):
            shown = ', '.join(f'{a:.2f}-{b:.2f} s' for a, b in value[:5]) or 'none'
            shown += f' (+{len(value) - 5} more)' if len(value) > 5 else ''
        else:
            shown = f'{value:.6g}'
        stream.write(f'{key:<31} {shown}\n')


def command_run(args) -> int:
    """`study run`: one configuration, metrics printed and optionally written as JSON."""
    if args.json:
        check_writable(Path(args.json), '--json')
    trajectory = _trajectory(args)
    robot = plant_file(args.plant_params, args.encoder_noise) if args.plant_params else {}
    record = run_record(args, trajectory, _loop_config(args, args.config, **robot),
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
    """`study compare`: (a) to (d) side by side, then (b) vs (c) under other conditions."""
    out_dir = Path(args.out)
    check_writable(out_dir, '--out')
    trajectory = _trajectory(args)
    loops = {config: _loop_config(args, config) for config in CONFIGS}  # all checked first
    out_dir.mkdir(parents=True, exist_ok=True)
    records = {config: run_record(args, trajectory, loop, f'{args.trajectory}: config {config}')
               for config, loop in loops.items()}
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
    label = f'{args.trajectory}, tracked point {args.tracked_point}'
    figures = write_figures(runs, out_dir, label)
    adaptive_log = records['d']['_log']
    if adaptive_log.estimates is not None:
        from wmr_control.core.adaptive import PARAMETERS
        plot_estimates(adaptive_log.column('t'), adaptive_log.estimates, PARAMETERS,
                       out_dir / 'estimates.png', f'{label}: (d) estimates')
        figures.append('estimates.png')
    settle = ('steady-state errors after a settle time derived from convergence (per run, in '
              'metrics.json)' if args.settle_time is None
              else f'steady-state errors after t = {args.settle_time:g} s')
    intro = [f'Trajectory `{args.trajectory}`, tracked point {args.tracked_point}, control at '
             f'{args.rate:g} Hz, {settle}, measurement: {args.measurement}. Torques are those '
             'the motors delivered. Produced by `study compare` with the arguments '
             f'`{" ".join(sys.argv[1:])}`.']
    section = ('## (b) against (c) under other conditions\n\n'
               'The same trajectory with the robot, motor, friction or rate changed; '
               'everything else as above.\n\n' + condition_table(condition_rows))
    write_report(out_dir, f'Study: {args.trajectory}', intro, metrics, figures, [section])
    sys.stdout.write(metrics_table(metrics) + '\n\n' + condition_table(condition_rows) + '\n')
    sys.stdout.write(f'wrote {out_dir}/metrics.json, report.md and {", ".join(figures)}\n')
    return 0


#: The hidden robot of the study's (d) section: every parameter off the model the controllers
#: start from, and a motor whose k_t is 15 % above the model's.
HIDDEN_ROBOT = RobotParams(mass_kg=14.3, inertia_kg_m2=3.1, com_offset_m=0.08,
                           viscous_friction_N_m_s=0.02, coulomb_friction_N_m=0.05)
HIDDEN_MOTOR = MotorParams(torque_constant_N_m_per_A=0.01104 * 1.15)
#: The robustness study as docs/STUDY.md shows it: a reduced size, so that the test that
#: regenerates the document stays in minutes (`study robustness` runs the full one).
ROBUSTNESS_REPORT = {'trajectories': ('figure8', 'square'), 'samples': 3, 'duration_s': 40.0,
                     'draws': 20}
REPORT_BEGIN = '<!-- study report: {} -->'
REPORT_END = '<!-- /study report -->'
#: The generated blocks of docs/STUDY.md, as report_blocks names them.
REPORT_BLOCK_NAMES = ('square', 'square-conditions', 'figure8', 'figure8-conditions', 'hidden',
                      'robustness')


def report_blocks(quiet: bool = True) -> Dict[str, str]:
    """Run the study that docs/STUDY.md quotes; give its markdown blocks by name.

    Deterministic (no noise, no seed): the committed document must equal what this gives
    (test_study_cli.py), so no figure in it can go stale.
    """
    from wmr_control.core.adaptive import PARAMETERS
    blocks = {}
    args = argparse.Namespace(tracked_point='P', rate=100.0, duration=None, seed=0,
                              start_pose=None, settle_time=None, measurement='truth',
                              time_scale=1.0, quiet=quiet, encoder_noise=0.0, trajectory=None)
    for name in ('square', 'figure8'):
        args.trajectory = name
        trajectory = _trajectory(args)
        runs = {config: run_record(args, trajectory, _loop_config(args, config),
                                   f'{name}: {config}')['metrics'] for config in CONFIGS}
        lines = [metrics_table(runs), '']
        for config in ('b', 'c', 'd'):
            spans = runs[config]['saturation_intervals_s'] or []
            shown = ', '.join(f'{a:.2f} to {b:.2f} s' for a, b in spans[:4]) or 'never'
            more = f' and {len(spans) - 4} more' if len(spans) > 4 else ''
            lines.append(f'- ({config}) saturated: {shown}{more}.')
        blocks[name] = '\n'.join(lines)
        rows = []
        for condition in conditions():
            row = {'condition': condition['condition']}
            for config in ('b', 'c'):
                loop = dataclasses.replace(_loop_config(args, config), **condition['changes'])
                row[config] = run_record(args, trajectory, loop, condition['condition'][:20])[
                    'metrics']
            rows.append(row)
        blocks[f'{name}-conditions'] = condition_table(rows)
    needed = [HIDDEN_ROBOT.mass_kg, HIDDEN_ROBOT.inertia_about_p_kg_m2,
              HIDDEN_ROBOT.mass_kg * HIDDEN_ROBOT.com_offset_m,
              HIDDEN_ROBOT.viscous_friction_N_m_s, HIDDEN_ROBOT.coulomb_friction_N_m]
    gain = HIDDEN_MOTOR.torque_constant_N_m_per_A / MotorParams().torque_constant_N_m_per_A
    needed = [value / gain for value in needed]
    lines = ['| trajectory | rate [Hz] | (c) steady RMS [m] | (d) steady RMS [m] | (c) / (d) | '
             + ' | '.join(f'(d) {name} end, vs needed' for name in PARAMETERS) + ' |',
             '|---|---|---|---|---|' + '---|' * len(PARAMETERS)]
    for name in ('square', 'figure8'):
        args.trajectory = name
        trajectory = _trajectory(args)
        for rate in (100.0, 20.0, 10.0):
            args.rate = rate
            mismatch = dict(robot=HIDDEN_ROBOT, motor=HIDDEN_MOTOR,
                            controller_robot=RobotParams(), controller_motor=MotorParams())
            loop_c = dataclasses.replace(_loop_config(args, 'c'), **mismatch)
            c = simulate(trajectory, loop_c, engine=fastest_engine(loop_c))
            loop_d = dataclasses.replace(_loop_config(args, 'd'), **mismatch)
            d = simulate(trajectory, loop_d, engine=fastest_engine(loop_d))
            c_rms = c.metrics()['rms_position_error_m']
            d_rms = d.metrics()['rms_position_error_m']
            ends = [f'{value:.4g} ({100 * (value / want - 1):+.0f} %)'
                    for value, want in zip(d.estimates[-1], needed)]
            lines.append(f'| {name} | {rate:g} | {c_rms:.3g} | {d_rms:.3g} | '
                         f'{c_rms / d_rms:.0f} | ' + ' | '.join(ends) + ' |')
    lines += ['', f"Needed (the hidden robot's, over {gain:.3g}: the duty map's k_t is "
              f'{100 * (1 - 1 / gain):.0f} % low): '
              + ', '.join(f'{name} {value:.4g}' for name, value in zip(PARAMETERS, needed))
              + '.']
    blocks['hidden'] = '\n'.join(lines)
    from wmr_control.cli.robustness import FACTORS, run_study, tables
    robustness = run_study(ROBUSTNESS_REPORT['trajectories'], list(FACTORS),
                           ROBUSTNESS_REPORT['samples'], ROBUSTNESS_REPORT['duration_s'], None,
                           ROBUSTNESS_REPORT['draws'], 0, quiet=quiet)
    blocks['robustness'] = '\n'.join(tables(robustness))
    return blocks


def _block_span(text: str, name: str) -> Tuple[int, int]:
    """Give where block ``name``'s body goes in ``text``; a missing marker is an error."""
    begin = REPORT_BEGIN.format(name)
    start = text.find(begin)
    end = text.find(REPORT_END, start)
    if start < 0 or end < 0:
        raise InvalidParameterError(f'no "{begin}" ... "{REPORT_END}" in the document: '
                                    'add the markers where the block goes')
    return start + len(begin), end


def replace_blocks(text: str, blocks: Dict[str, str]) -> str:
    """Put each block between its markers in ``text``; a missing marker is an error."""
    for name, body in blocks.items():
        start, end = _block_span(text, name)
        text = text[:start] + '\n' + body + '\n' + text[end:]
    return text


def command_report(args) -> int:
    """`study report`: rerun what docs/STUDY.md quotes and rewrite its generated blocks."""
    path = Path(args.doc)
    check_writable(path, '--doc')
    text = path.read_text(encoding='utf-8')
    for name in REPORT_BLOCK_NAMES:      # before minutes of simulation, not after them
        _block_span(text, name)
    updated = replace_blocks(text, report_blocks(args.quiet))
    path.write_text(updated, encoding='utf-8')
    sys.stdout.write(f'{"rewrote" if updated != text else "unchanged:"} {path}\n')
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Build the `study` command line."""
    parser = argparse.ArgumentParser(prog='study', description=__doc__.split('\n\n')[0])
    commands = parser.add_subparsers(dest='command', required=True)
    run = commands.add_parser('run', help='one configuration; metrics to stdout and JSON')
    _add_common(run, None)
    run.add_argument('--config', choices=CONFIGS, default='c')
    run.add_argument('--json', default=None, help='write {config, metrics} to this file')
    run.add_argument('--plant-params', default=None, metavar='FILE',
                     help="the simulated robot, a params file as the tracker's params_file "
                     "(/** for every node, sim_plant's section for the robot alone)")
    run.set_defaults(handler=command_run)
    compare = commands.add_parser('compare', help='(a) to (d) side by side, with figures')
    _add_common(compare, 'square')
    compare.add_argument('--out', required=True, help='folder for metrics.json, report.md, PNGs')
    compare.set_defaults(handler=command_compare)
    report = commands.add_parser('report', help='rerun what docs/STUDY.md quotes and rewrite '
                                 'its generated tables')
    report.add_argument('--doc', default='docs/STUDY.md', help='the document to update')
    report.add_argument('--quiet', action='store_true', help='no progress bar')
    report.set_defaults(handler=command_report)
    from wmr_control.cli.robustness import command_robustness, FACTORS
    robustness = commands.add_parser('robustness', help='how tracking holds up when the model '
                                     'is wrong or the sensing poor')
    robustness.add_argument('--out', required=True, help='folder for the report')
    robustness.add_argument('--trajectory', nargs='+', default=['figure8', 'square'],
                            choices=('figure8', 'square', 'circle'),
                            help='sweep on each (the Monte Carlo on the first)')
    robustness.add_argument('--duration', type=float, default=60.0)
    robustness.add_argument('--settle-time', type=float, default=None,
                            help='steady state after this time [s] (default: derived)')
    robustness.add_argument('--samples', type=int, default=5, help='values per factor')
    robustness.add_argument('--factors', nargs='*', choices=list(FACTORS), default=None)
    robustness.add_argument('--monte-carlo', type=int, default=100,
                            help='draws of all plant factors at once, every controller on '
                            'each (0: none)')
    robustness.add_argument('--seed', type=int, default=0)
    robustness.set_defaults(handler=command_robustness)
    return parser


def _joined_negative_values(argv: Sequence[str]) -> List[str]:
    """Give argv with `--start-pose -3,-3,-1.5` as `--start-pose=-3,-3,-1.5`.

    argparse reads a value that starts with '-' and is not a plain number as an option.
    """
    out: List[str] = []
    tokens = list(argv)
    index = 0
    while index < len(tokens):
        token = tokens[index]
        if token == '--start-pose' and index + 1 < len(tokens) \
                and tokens[index + 1].startswith('-') and not tokens[index + 1].startswith('--'):
            out.append(f'{token}={tokens[index + 1]}')
            index += 2
            continue
        out.append(token)
        index += 1
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the `study` executable."""
    parser = build_parser()
    args = parser.parse_args(_joined_negative_values(sys.argv[1:] if argv is None else argv))
    try:
        return args.handler(args)
    except WmrError as error:
        parser.exit(2, f'study: error: {error}\n')


if __name__ == '__main__':
    sys.exit(main())
