"""calibrate: know the real robot in one command.

    calibrate --out out/calib --mass 12.4 --backend serial --port /dev/ttyACM0
    calibrate --out out/calib --mass 14.3 --plant-params hidden_robot.yaml     # simulated

1. drives the excitation trajectory (tracker, configuration c, the default model) and
   records it;
2. identifies the robot from its duty and encoder counts (identify: fit, intervals,
   validation on a held-out stretch; a failed validation stops here, exit 2);
3. writes the params file (OUT/robot.yaml, loadable by `tracker -p params_file:=`);
4. tracks a short trajectory (figure-eight, 20 s) with the default model and with the
   identified one, and prints both (OUT/before.json, OUT/after.json, OUT/report.txt).

The same command runs on the real robot (``--backend serial``) and on the simulated one
(``--backend sim``, whose robot comes from ``--plant-params``: a params file with a
``sim_plant`` section, the robot the calibration must find).
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
from typing import List, Optional, Sequence

import yaml

from wmr_control import identify
from wmr_control.ros_params import MOTOR_SPECS, ROBOT_SPECS
from wmr_control.tracker import load_params_file

TRACKER = [sys.executable, '-m', 'wmr_control.tracker', '--ros-args']


def _run_tracker(arguments: List[str], what: str) -> None:
    result = subprocess.run(TRACKER + arguments, capture_output=True, text=True,
                            env=dict(os.environ))
    if result.returncode != 0:
        raise RuntimeError(f'the {what} run failed (tracker exit {result.returncode}):\n'
                           + result.stderr[-3000:])


def _params_file(path: Path, sections: dict) -> Path:
    path.write_text(yaml.safe_dump(sections, sort_keys=False), encoding='utf-8')
    return path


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
    args = parser.parse_args(argv)
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        parser.exit(2, f'calibrate: error: {out} exists and is not empty: give a new folder\n')
    out.mkdir(parents=True, exist_ok=True)
    if args.backend == 'sim':
        backend = ['-p', 'backend:=sim', '-p', 'real_time_factor:=0.0']
        # The simulated robot is pinned in full (every robot and motor parameter), so that
        # the identified model, which the "after" run gives every node, cannot reach it.
        given = load_params_file(args.plant_params).get('sim_plant', {}) \
            if args.plant_params else {}
        plant = {'sim_plant': {'ros__parameters': {
            **{spec.name: spec.default for spec in ROBOT_SPECS + MOTOR_SPECS}, **given}}}
    else:
        backend = ['-p', 'backend:=serial', '-p', f'port:={args.port}']
        plant = {}
    geometry = []
    if args.wheel_radius:
        geometry += ['--wheel-radius', str(args.wheel_radius)]
    if args.half_track:
        geometry += ['--half-track', str(args.half_track)]
    try:
        before_params = _params_file(out / 'before_params.yaml',
                                     plant or {'/**': {'ros__parameters': {}}})
        print(f'calibrate: 1/4 excitation, {args.excitation_duration:g} s', flush=True)
        _run_tracker(backend + ['-p', 'trajectory:=excitation', '-p',
                                f'duration:={args.excitation_duration}', '-p',
                                f'record:={out / "excitation"}', '-p',
                                f'params_file:={before_params}', '-p', 'settle_time:=1.0'],
                     'excitation')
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
            _run_tracker(backend + ['-p', f'trajectory:={args.check_trajectory}', '-p',
                                    f'duration:={args.check_duration}', '-p',
                                    f'params_file:={params}', '-p', f'json:={report}', '-p',
                                    f'settle_time:={min(5.0, args.check_duration / 2)}'],
                         f'{label} check')
            results[label] = json.loads(report.read_text())['metrics']
    except (RuntimeError, OSError, ValueError) as error:
        parser.exit(2, f'calibrate: error: {error}\n')
    lines = [f'{args.check_trajectory}, {args.check_duration:g} s, configuration c:',
             f'{"":28s} {"default model":>15s} {"identified":>15s}']
    for key, unit, scale in (('rms_position_error_m', 'mm', 1e3),
                             ('max_position_error_m', 'mm', 1e3),
                             ('rms_heading_error_rad', 'mrad', 1e3)):
        lines.append(f'{key + " [" + unit + "]":28s} {results["before"][key] * scale:15.3f} '
                     f'{results["after"][key] * scale:15.3f}')
    lines.append(f'params file: {out / "robot.yaml"} (tracker -p params_file:=...)')
    (out / 'report.txt').write_text('\n'.join(lines) + '\n', encoding='utf-8')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
