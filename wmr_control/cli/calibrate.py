"""calibrate: know the real robot in one command.

    calibrate --out out/calib --mass 12.4 --backend serial --port /dev/ttyACM0
    calibrate --out out/calib --mass 14.3 --plant-params hidden_robot.yaml     # simulated

0. with ``--odometry``: drives UMBmark's squares (clockwise and counter-clockwise, the robot
   following its own encoder odometry), takes where each really ended (the simulator's
   ground truth, the user's tape measure at the prompt, or an external pose topic with
   ``--external-pose``), fits the wheel diameter ratio
   and the effective half track, and drives the squares again with them (the true end
   error before and after); everything that follows uses the calibrated geometry;
1. drives the excitation trajectory (tracker, configuration c, the default model) and
   records it;
2. identifies the robot from its duty and encoder counts (identify: fit, intervals,
   validation on a held-out stretch; a failed validation stops here, exit 2);
3. writes the params file (OUT/robot.yaml, loadable by `tracker -p params_file:=`);
4. tracks a short trajectory (figure-eight, 20 s) with the default model and with the
   identified one, and prints both (OUT/before.json, OUT/after.json, OUT/report.txt); where
   the truth is known (the simulator's, or ``--external-pose``'s topic, read by the
   tracker's ``true_pose``) the true pose's error beside the odometry's.

Each tracker run's log is kept as OUT/<run>.log (e.g. before_check.log).

The same command runs on the real robot (``--backend serial``) and on the simulated one
(``--backend sim``, whose robot comes from ``--plant-params``: a params file, read as rcl
reads it for sim_plant: its ``/**`` robot.*, motor.* and encoder.* keys and its ``sim_plant``
section, the robot the calibration must find). Every argument and the output folder are
checked before anything moves (exit 2, one line).
"""

import argparse
import contextlib
import functools
import json
import math
import os
from pathlib import Path
import subprocess
import sys
from typing import List, Optional, Sequence

import yaml

from wmr_control.cli import calibrate_odometry, identify
from wmr_control.cli.pipeline import simulated_robot
from wmr_control.cli.study import check_writable
from wmr_control.core.robot import RobotParams
from wmr_control.core.trajectory_catalog import make_trajectory
from wmr_control.errors import InvalidParameterError, WmrError
from wmr_control.ros.params import MOTOR_SPECS, ROBOT_SPECS

TRACKER = [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args']


def _run_tracker(arguments: List[str], what: str, logs: Path) -> None:
    """Run the tracker; its log goes to ``logs``/WHAT.log (what it warned of, said after)."""
    result = subprocess.run(TRACKER + arguments, capture_output=True, text=True,
                            env=dict(os.environ))
    name = ''.join(c if c.isalnum() else '_' for c in what)
    (logs / f'{name}.log').write_text(result.stderr, encoding='utf-8')
    if result.returncode != 0:
        raise RuntimeError(f'the {what} run failed (tracker exit {result.returncode}):\n'
                           + result.stderr[-3000:])


def _params_file(path: Path, sections: dict) -> Path:
    path.write_text(yaml.safe_dump(sections, sort_keys=False), encoding='utf-8')
    return path


def _check(args) -> None:
    """Refuse what would fail later, before the robot moves or anything is written."""
    for name in ('mass', 'excitation_duration', 'check_duration', 'wheel_radius', 'half_track',
                 'square_side'):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0.0):
            raise InvalidParameterError(f'--{name.replace("_", "-")} must be a positive '
                                        f'number, got {value}')
    if args.odometry_runs < 1:
        raise InvalidParameterError(f'--odometry-runs must be at least 1 (a direction), got '
                                    f'{args.odometry_runs}')
    if not (math.isfinite(args.tape) and args.tape >= 0.0):
        raise InvalidParameterError(f'--tape must be a length >= 0 [m], got {args.tape}')
    if args.external_pose and args.backend == 'sim':
        raise InvalidParameterError("--external-pose is a robot's pose source (backend "
                                    "serial); the simulator's truth is its ground truth")
    if args.plant_params and args.backend != 'sim':
        raise InvalidParameterError('--plant-params is the simulated robot: it needs '
                                    '--backend sim')
    make_trajectory(args.check_trajectory, duration_s=args.check_duration)
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InvalidParameterError(f'{out} exists and is not an empty folder: give a new one')
    check_writable(out, '--out')


def _plant_section(plant: dict, robot: RobotParams) -> dict:
    """Give sim_plant's section (if simulated) with its odometry counting with ``robot``."""
    if not plant:
        return {}
    return {'sim_plant': {'ros__parameters': calibrate_odometry.odometry_sections(
        plant['sim_plant']['ros__parameters'], robot)}}


def _sections(plant: dict, robot: RobotParams) -> dict:
    """Give the params-file sections of a run whose odometry counts with ``robot``."""
    return {'/**': {'ros__parameters': calibrate_odometry.geometry_values(robot)},
            **_plant_section(plant, robot)}


def _odometry(args, backend: List[str], plant: dict, nominal: RobotParams, out: Path):
    """Step 0: UMBmark's squares, the fitted geometry, the squares again; give it and a report."""
    squares = {}
    with contextlib.ExitStack() as stack:
        poses = None
        if args.external_pose:
            from wmr_control.nodes.pose_listener import ExternalPoses  # rclpy only then
            poses = stack.enter_context(ExternalPoses(args.external_pose))
        geometry, robot = _odometry_runs(args, backend, plant, nominal, out, squares, poses)
    (out / 'odometry.json').write_text(json.dumps(calibrate_odometry.summary(
        geometry, squares['nominal'], squares['calibrated']), indent=2) + '\n',
        encoding='utf-8')
    return robot, calibrate_odometry.report_lines(geometry, squares['nominal'],
                                                  squares['calibrated'])


def _odometry_runs(args, backend: List[str], plant: dict, nominal: RobotParams, out: Path,
                   squares: dict, poses):
    """Drive the squares with the nominal geometry, fit, drive them again; give the fit."""
    simulated = args.backend == 'sim'
    measure = ['-p', 'measurement:=encoders'] if simulated else []
    for label, robot in (('nominal', nominal), ('calibrated', None)):
        if robot is None:
            geometry = calibrate_odometry.fit(squares['nominal'], nominal,
                                              0.0 if simulated else args.tape)
            robot = geometry.robot(nominal)
        print(f'calibrate: 0/4 odometry, UMBmark squares of {args.square_side:g} m, {label} '
              'geometry', flush=True)
        params = _params_file(out / f'odometry_{label}_params.yaml', _sections(plant, robot))
        squares[label] = calibrate_odometry.drive_squares(
            functools.partial(_run_tracker, logs=out),
            backend + measure + ['-p', f'params_file:={params}'],
            args.square_side, args.odometry_runs, robot, out, simulated, label, poses=poses)
    return geometry, robot


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of `calibrate`."""
    parser = argparse.ArgumentParser(prog='calibrate', description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', required=True, help='folder for the bag, params and reports')
    parser.add_argument('--mass', type=float, default=None, help='the robot weighed [kg]')
    parser.add_argument('--backend', choices=('sim', 'serial'), default='sim')
    parser.add_argument('--port', default='/dev/ttyACM0', help='serial port (backend serial)')
    parser.add_argument('--plant-params', default=None,
                        help='params file with the simulated robot (backend sim)')
    parser.add_argument('--excitation-duration', type=float, default=60.0, help='[s]')
    parser.add_argument('--check-trajectory', default='figure8')
    parser.add_argument('--check-duration', type=float, default=20.0, help='[s]')
    parser.add_argument('--wheel-radius', type=float, default=None)
    parser.add_argument('--half-track', type=float, default=None)
    parser.add_argument('--odometry', action='store_true',
                        help="first calibrate the odometry on UMBmark's squares")
    parser.add_argument('--odometry-only', action='store_true',
                        help='only that: the squares, the fit, OUT/robot.yaml with the geometry')
    parser.add_argument('--square-side', type=float, default=2.0,
                        help='side of the squares [m] (UMBmark: 4)')
    parser.add_argument('--odometry-runs', type=int, default=2,
                        help='runs in each direction (UMBmark: 5)')
    parser.add_argument('--tape', type=float, default=0.001,
                        help='backend serial: the resolution the end positions are read to '
                        "[m], a tape's or the pose source's (it bounds the intervals below)")
    parser.add_argument('--external-pose', default='', metavar='TOPIC',
                        help="backend serial: the robot's true pose on this topic "
                        '(PoseStamped, PoseWithCovarianceStamped or Odometry, e.g. motion '
                        "capture): each square's start and end (instead of the prompt), and "
                        "the check runs' true_* figures")
    args = parser.parse_args(argv)
    try:
        _check(args)
        given = simulated_robot(args.plant_params) if args.plant_params else {}
    except WmrError as error:
        parser.exit(2, f'calibrate: error: {error}\n')
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.backend == 'sim':
        backend = ['-p', 'backend:=sim', '-p', 'real_time_factor:=0.0']
        # The simulated robot is pinned in full (every robot and motor parameter), so that
        # the identified model, which the "after" run gives every node, cannot reach it.
        plant = {'sim_plant': {'ros__parameters': {
            **{spec.name: spec.default for spec in ROBOT_SPECS + MOTOR_SPECS}, **given}}}
    else:
        backend = ['-p', 'backend:=serial', '-p', f'port:={args.port}']
        plant = {}
    geometry = []
    if args.wheel_radius is not None:
        geometry += ['--wheel-radius', str(args.wheel_radius)]
    if args.half_track is not None:
        geometry += ['--half-track', str(args.half_track)]
    defaults = RobotParams()
    nominal = RobotParams(wheel_radius_m=args.wheel_radius or defaults.wheel_radius_m,
                          half_track_m=args.half_track or defaults.half_track_m)
    checks = []                       # the check runs' extra arguments
    odometry_lines: List[str] = []
    try:
        before_params = _params_file(out / 'before_params.yaml',
                                     plant or {'/**': {'ros__parameters': {}}})
        excitation_params = before_params
        if args.odometry or args.odometry_only:
            calibrated, odometry_lines = _odometry(args, backend, plant, nominal, out)
            if args.odometry_only:
                (out / 'robot.yaml').write_text(
                    ''.join(f'# {line}\n' for line in odometry_lines) + yaml.safe_dump(
                        {'/**': {'ros__parameters': {'robot': {
                            'wheel_radius': calibrated.wheel_radius_m,
                            'half_track': calibrated.half_track_m,
                            'wheel_diameter_ratio': calibrated.wheel_diameter_ratio}}}},
                        sort_keys=False), encoding='utf-8')
                (out / 'report.txt').write_text('\n'.join(odometry_lines) + '\n',
                                                encoding='utf-8')
                print('\n'.join(odometry_lines))
                return 0
            geometry = ['--wheel-radius', repr(calibrated.wheel_radius_m), '--half-track',
                        repr(calibrated.half_track_m), '--wheel-diameter-ratio',
                        repr(calibrated.wheel_diameter_ratio)]
            before_params = _params_file(out / 'before_params.yaml',
                                         _sections(plant, nominal))
            excitation_params = _params_file(out / 'excitation_params.yaml',
                                             _sections(plant, calibrated))
            plant = _plant_section(plant, calibrated)
            if args.backend == 'sim':
                checks = ['-p', 'measurement:=encoders']   # the odometry's error, and the truth
        if args.external_pose:
            # The pose source's view of the check runs beside the odometry's (true_*).
            checks = ['-p', f'true_pose:={args.external_pose}']
        print(f'calibrate: 1/4 excitation, {args.excitation_duration:g} s', flush=True)
        _run_tracker(backend + ['-p', 'trajectory:=excitation', '-p',
                                f'duration:={args.excitation_duration}', '-p',
                                f'record:={out / "excitation"}', '-p',
                                f'params_file:={excitation_params}', '-p', 'settle_time:=1.0'],
                     'excitation', out)
        print('calibrate: 2/4 identification', flush=True)
        identify_args = [str(out / 'excitation'), '--out', str(out / 'robot.yaml')] + geometry
        if args.mass is not None:
            identify_args += ['--mass', str(args.mass)]
        code = identify.main(identify_args)
        if code:
            return code
        identified = yaml.safe_load((out / 'robot.yaml').read_text(encoding='utf-8'))
        after_params = _params_file(out / 'after_params.yaml', {**identified, **plant})
        results = {}
        for label, params in (('before', before_params), ('after', after_params)):
            print(f'calibrate: {3 if label == "before" else 4}/4 {args.check_trajectory}, '
                  f'{label} ({"default" if label == "before" else "identified"} model)',
                  flush=True)
            report = out / f'{label}.json'
            _run_tracker(backend + checks + [
                '-p', f'trajectory:={args.check_trajectory}', '-p',
                f'duration:={args.check_duration}', '-p', f'params_file:={params}', '-p',
                f'json:={report}', '-p', f'settle_time:={min(5.0, args.check_duration / 2)}'],
                f'{label} check', out)
            results[label] = json.loads(report.read_text())['metrics']
    except (RuntimeError, OSError, ValueError) as error:
        parser.exit(2, f'calibrate: error: {error}\n')
    lines = odometry_lines + [
        f'{args.check_trajectory}, {args.check_duration:g} s, configuration c:',
        f'{"":32s} {"default model":>15s} {"identified":>15s}']
    rows = [('rms_position_error_m', 'mm', 1e3), ('max_position_error_m', 'mm', 1e3),
            ('rms_heading_error_rad', 'mrad', 1e3)]
    if any('true_rms_position_error_m' in run for run in results.values()):
        # The true pose (the simulated robot's, or the external pose source's) beside the
        # odometry's, which is all the robot knows (n/a: the source did not cover that run).
        rows += [('true_rms_position_error_m', 'mm', 1e3),
                 ('true_max_position_error_m', 'mm', 1e3)]
    for key, unit, scale in rows:
        shown = [f'{results[label][key] * scale:15.3f}' if key in results[label]
                 else f'{"n/a":>15s}' for label in ('before', 'after')]
        lines.append(f'{key + " [" + unit + "]":32s} {shown[0]} {shown[1]}')
    lines.append(f'params file: {out / "robot.yaml"} (tracker -p params_file:=...)')
    (out / 'report.txt').write_text('\n'.join(lines) + '\n', encoding='utf-8')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
