"""identify: fit the robot's dynamic parameters to a recorded run, write a params file.

    tracker --ros-args -p trajectory:=excitation -p record:=out/excite
    identify out/excite --mass 12.4 --out robot.yaml [--figure fit.png]
    tracker --ros-args -p params_file:=robot.yaml

From what a real robot measures: /wheel_telemetry (encoder counts and the duty applied,
stamped by the firmware's clock; serial_bridge and sim_plant both publish it), so the same
command works on a bag of the real robot and of the simulator. It fits theta = [m/G, J_p/G,
m a/G, K + b/G, c/G] and the driver's dead band (core/identification.py), with 95 %
intervals from a block bootstrap widened by the estimator's bias (found by re-identifying the
identified model on the same duties), on the first 80 % of the run, and validates on the
rest: the identified model, run open loop on the held-out duties, must predict the wheel
speeds (it refuses, exit 2, when the error is over --max-validation-error, or when the
excitation is too weak). ``--mass`` (the robot weighed) gives the scale; without it the
params file is scale-free (the motor's default G is assumed), which tracks exactly as well.
Wheel radius and half track are measured with a ruler: give them if they are not the
defaults. ``--torque`` fits instead from the drive torques only sim_plant records
(/joint_states effort), separating the motor constants and friction (docs/MODEL.md).
"""

import argparse
from dataclasses import replace
from pathlib import Path
import sys
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import yaml

from wmr_control.cli.study import check_writable
from wmr_control.core.identification import (DutyFit, fit_from_counts, fit_motor,
                                             fit_rigid_body, to_params, to_params_from_duty)
from wmr_control.core.motor import DcMotor, MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.errors import IdentificationError, WmrError
from wmr_control.io.bag import reading
from wmr_control.ros.convert import stamp_to_ns


def read_wheels(bag: Path):
    """(stamps [s], speeds (N, 2) right/left, torques (N, 2), duty of each interval (N, 2)).

    The duty of the interval after a joint_states sample is what the plant applied over it:
    the effort of the wheel_telemetry stamped at the interval's end (sim_plant publishes it,
    as the serial bridge does). A bag without wheel_telemetry falls back to the wheel_duty
    that follows the sample in log-time order (right while log time was receive time).
    """
    stamps, speeds, torques, duty_after = [], [], [], []
    applied: Dict[int, Tuple[float, float]] = {}    # stamp -> duty over the step ending there
    last_duty = None
    with reading(bag) as reader:
        for _, channel, _, msg in reader.iter_decoded_messages(
                topics=['/joint_states', '/wheel_duty', '/wheel_telemetry'],
                log_time_order=True):
            if channel.topic == '/wheel_telemetry':
                if len(msg.effort) == 2:
                    applied[stamp_to_ns(msg.header.stamp)] = (msg.effort[1], msg.effort[0])
                continue
            if channel.topic == '/wheel_duty':
                # The duty that follows a joint_states sample drives the interval after it.
                if duty_after and duty_after[-1] is None and len(msg.data) == 2:
                    duty_after[-1] = (msg.data[1], msg.data[0])
                last_duty = msg.data
                continue
            if len(msg.velocity) != 2 or len(msg.effort) != 2:
                raise IdentificationError(f'{bag}: joint_states without wheel torques (effort); '
                                          'only sim_plant records them, see docs/MODEL.md')
            stamps.append(stamp_to_ns(msg.header.stamp))
            speeds.append((msg.velocity[1], msg.velocity[0]))
            torques.append((msg.effort[1], msg.effort[0]))
            duty_after.append(None)
    if len(stamps) < 100 or (last_duty is None and not applied):
        raise IdentificationError(f'{bag}: {len(stamps)} joint_states and '
                                  f'{"no" if last_duty is None else "some"} wheel_duty: '
                                  'record a run of the pipeline with the dynamic model')
    if applied:
        duty_after = [applied.get(end) for end in stamps[1:]] + [None]
    return (np.array(stamps) * 1e-9, np.array(speeds), np.array(torques),
            np.array([d if d is not None else (np.nan, np.nan) for d in duty_after]))


def identify(bag: Path, wheel_radius_m: float, half_track_m: float, motor_guess: MotorParams,
             window: int = 11):
    """Fit the body and the motors; returns (RobotParams, MotorParams, fits)."""
    stamps, speeds, torques, duties = read_wheels(bag)
    dt = float(np.median(np.diff(stamps)))
    body = fit_rigid_body(dt, speeds[:, 0], speeds[:, 1], torques[:, 0], torques[:, 1],
                          wheel_radius_m, half_track_m, window=window)
    # Motor: interval k has duty k, mean torque sample k+1, mean speed ~ between samples.
    motor = DcMotor(motor_guess)
    valid = ~np.isnan(duties[:-1, 0])
    effective = np.array([[motor.voltage_V(u) for u in row] for row in duties[:-1][valid]])
    effective /= motor_guess.battery_voltage_V
    mean_speed = ((speeds[1:] + speeds[:-1]) / 2.0)[valid]
    drive = fit_motor(effective.ravel(), mean_speed.ravel(), torques[1:][valid].ravel(),
                      motor_guess.battery_voltage_V)
    robot, identified_motor = to_params(body, drive, RobotParams(
        wheel_radius_m=wheel_radius_m, half_track_m=half_track_m), motor_guess)
    return robot, identified_motor, body, drive


def _boot_of(source: str) -> str:
    """Give the boot a firmware_time's source names ('wmr_firmware boot N'), else itself."""
    return source.rsplit(' boot ', 1)[-1] if ' boot ' in source else source


def read_telemetry(bag: Path):
    """Give (times [s] (N+1,), counts (N+1, 2) and duty (N, 2) right/left, counts_per_rev).

    The duty over each interval is the one the telemetry at its end reports as applied. The
    times are the firmware's own clock where the bag has it (serial_bridge's firmware_time:
    the time the robot's physics runs on), else the stamps (sim_plant: simulated time). Each
    firmware_time is paired with the wheel_telemetry of the same stamp in the order both
    were published (not by the stamp alone: a host's stamps may repeat), so every frame keeps
    its own firmware time; a frame sent twice (the same firmware time) counts once. A
    restart is what the boot count says (firmware_time's source), not a clock that seems to
    go back. The encoder resolution comes from the bag: joint_states gives the same wheel
    angles in rad.
    """
    frames: List[dict] = []
    unpaired: Dict[int, List[int]] = {}          # stamp -> frames waiting for their time
    early: Dict[int, List[Tuple[int, str]]] = {}  # stamp -> times waiting for their frame
    ratios = []
    last_angles = None
    with reading(bag) as reader:
        for _, channel, _, msg in reader.iter_decoded_messages(
                topics=['/joint_states', '/wheel_telemetry', '/firmware_time'],
                log_time_order=True):
            stamp = stamp_to_ns(msg.header.stamp)
            if channel.topic == '/firmware_time':
                time = (stamp_to_ns(msg.time_ref), _boot_of(msg.source))
                if unpaired.get(stamp):
                    frames[unpaired[stamp].pop(0)]['firmware'] = time
                else:
                    early.setdefault(stamp, []).append(time)
                continue
            if channel.topic == '/joint_states':
                if len(msg.position) == 2:
                    last_angles = (stamp, msg.position)
                continue
            if len(msg.position) != 2 or len(msg.effort) != 2:
                raise IdentificationError(f'{bag}: a wheel_telemetry message without two '
                                          'counts and two duties')
            frame = {'stamp': stamp, 'counts': (msg.position[1], msg.position[0]),
                     'duty': (msg.effort[1], msg.effort[0]), 'firmware': None}
            if early.get(stamp):
                frame['firmware'] = early[stamp].pop(0)
            else:
                unpaired.setdefault(stamp, []).append(len(frames))
            frames.append(frame)
            if last_angles is not None and last_angles[0] == stamp:
                for count, angle in zip(msg.position, last_angles[1]):
                    if abs(count) >= 1000 and angle != 0.0:
                        ratios.append(2.0 * np.pi * count / angle)
    if frames and all(frame['firmware'] is not None for frame in frames):
        frames = _on_the_firmware_clock(bag, frames)
    else:
        kept = []
        for frame in frames:
            if not kept or frame['stamp'] > kept[-1]['time']:    # else repeated or late
                frame['time'] = frame['stamp']
                kept.append(frame)
        frames = kept
    if len(frames) < 500:
        raise IdentificationError(f'{bag}: {len(frames)} wheel_telemetry messages (at least 500 '
                                  'needed): record the excitation with serial_bridge or '
                                  'sim_plant (`tracker -p trajectory:=excitation -p record:=DIR`)')
    if not ratios:
        raise IdentificationError(f'{bag}: cannot tell the encoder resolution (no joint_states '
                                  'beside wheel_telemetry): give --counts-per-rev')
    counts_per_rev = int(round(float(np.median(ratios))))
    times = np.array([frame['time'] for frame in frames], dtype=float)
    counts = np.array([frame['counts'] for frame in frames])
    duties = np.array([frame['duty'] for frame in frames])
    return times * 1e-9, counts, duties[1:], counts_per_rev


def _on_the_firmware_clock(bag: Path, frames: List[dict]) -> List[dict]:
    """Give the frames timed by the firmware's clock; refuse a recording across boots."""
    boots = []
    for frame in frames:
        if not boots or boots[-1] != frame['firmware'][1]:
            boots.append(frame['firmware'][1])
    if len(boots) > 1:
        raise IdentificationError(
            f'{bag}: the firmware restarted during the recording (boot {boots[0]} then '
            f'{", ".join(boots[1:])}): record the excitation again')
    kept = []
    for frame in frames:
        frame['time'] = frame['firmware'][0]
        if kept and frame['time'] == kept[-1]['time']:
            continue                                  # the same frame, published twice
        if kept and frame['time'] < kept[-1]['time']:
            raise IdentificationError(
                f"{bag}: the firmware's clock went back within boot {boots[0]} "
                f"({kept[-1]['time'] * 1e-9:.6f} s, then {frame['time'] * 1e-9:.6f} s): "
                'the recording is not what the firmware sent')
        kept.append(frame)
    return kept


def simulator(robot_guess: RobotParams, motor_guess: MotorParams, counts_per_rev: int):
    """Give the callback fit_from_counts measures its bias with.

    It runs the identified model on given duties, at the same encoder resolution.
    """
    from wmr_sim.compiled import counts_for_duties   # the Python plant's counts, faster
    from wmr_sim.plant import PlantParams

    def simulate(theta, deadband, t_s, duty_right, duty_left):
        fit = DutyFit(np.asarray(theta), np.zeros(5), float(deadband), 0.0, 0.0, 0.0, 0)
        robot, motor, _ = to_params_from_duty(fit, robot_guess, motor_guess)
        return counts_for_duties(PlantParams(robot=robot, motor=motor), t_s, duty_right,
                                 duty_left, counts_per_rev)
    return simulate


def validate(robot: RobotParams, motor: MotorParams, t_s, counts, duties,
             counts_per_rev: int) -> float:
    """Run the model open loop on a held-out stretch; give its wheel-speed error.

    The model starts from the measured speeds and follows the held-out duties; the error is
    the RMS difference of the wheel speeds (over 5 intervals, as the fit uses them), relative
    to the RMS measured speed.
    """
    from wmr_sim.plant import Plant, PlantParams
    angle = counts * (2.0 * np.pi / counts_per_rev)
    span = 2
    measured = (angle[2 * span:] - angle[:-2 * span]) / (t_s[2 * span:] - t_s[:-2 * span])[:, None]
    plant = Plant(PlantParams(robot=robot, motor=motor))
    right0, left0 = measured[0]
    v0 = robot.wheel_radius_m * (right0 + left0) / 2.0
    w0 = robot.wheel_radius_m * (right0 - left0) / (2.0 * robot.half_track_m)
    plant.x = (0.0, 0.0, 0.0, v0, w0, 0.0)
    predicted = []
    for k in range(span, t_s.size - 1 - span):
        plant.step(float(t_s[k + 1] - t_s[k]), float(duties[k, 0]), float(duties[k, 1]))
        predicted.append(plant.wheel_speeds_rad_s)
    predicted = np.array(predicted)
    reference = measured[1:predicted.shape[0] + 1]
    return float(np.sqrt(np.mean((predicted - reference) ** 2))
                 / max(np.sqrt(np.mean(reference ** 2)), 1e-9))


def identify_from_counts(bag: Path, wheel_radius_m: float, half_track_m: float,
                         motor_guess: MotorParams, mass_kg: Optional[float] = None,
                         counts_per_rev: Optional[int] = None, holdout: float = 0.2,
                         bootstrap: int = 200):
    """Fit from duty and counts, validate on the held-out end; (robot, motor, fit, report)."""
    t_s, counts, duties, found_cpr = read_telemetry(bag)
    cpr = counts_per_rev or found_cpr
    robot_guess = RobotParams(wheel_radius_m=wheel_radius_m, half_track_m=half_track_m)
    split = int(round(t_s.size * (1.0 - holdout)))
    fit = fit_from_counts(t_s[:split + 1], counts[:split + 1, 0], counts[:split + 1, 1],
                          duties[:split, 0], duties[:split, 1], cpr, wheel_radius_m,
                          half_track_m, motor_guess.battery_voltage_V, bootstrap=bootstrap,
                          simulate=simulator(robot_guess, motor_guess, cpr))
    robot, motor, assumed = to_params_from_duty(fit, robot_guess, motor_guess, mass_kg)
    error = validate(robot, motor, t_s[split:], counts[split:], duties[split:], cpr)
    return robot, motor, fit, {'counts_per_rev': cpr, 'validation_error': error,
                               'assumed': assumed, 'held_out_s': float(t_s[-1] - t_s[split])}


def params_yaml(robot: RobotParams, motor: MotorParams, comment: str) -> str:
    """Format the params file the tracker loads (robot and motor for every node)."""
    tree = {'/**': {'ros__parameters': {
        'robot': {'mass': robot.mass_kg, 'inertia': robot.inertia_kg_m2,
                  'wheel_radius': robot.wheel_radius_m, 'half_track': robot.half_track_m,
                  'wheel_diameter_ratio': robot.wheel_diameter_ratio,
                  'com_offset': robot.com_offset_m,
                  'viscous_friction': robot.viscous_friction_N_m_s,
                  'coulomb_friction': robot.coulomb_friction_N_m},
        'motor': {'resistance': motor.armature_resistance_ohm,
                  'torque_constant': motor.torque_constant_N_m_per_A,
                  'back_emf_constant': motor.back_emf_constant_V_s_per_rad,
                  'gear_ratio': motor.gear_ratio, 'efficiency': motor.gearbox_efficiency,
                  'battery_voltage': motor.battery_voltage_V, 'deadband': motor.deadband_duty,
                  'max_duty': motor.max_duty}}}}

    def plain(node):
        return {k: plain(v) for k, v in node.items()} if isinstance(node, dict) else float(node)
    return ''.join(f'# {line}\n' for line in comment.splitlines()) + yaml.safe_dump(
        plain(tree), sort_keys=False)


def plot_fit(bag: Path, robot: RobotParams, path: Path) -> None:
    """Measured against predicted wheel torque sum and difference (fit quality)."""
    from wmr_control.cli.report import pyplot
    plt = pyplot()
    stamps, speeds, torques, _ = read_wheels(bag)
    dt = float(np.median(np.diff(stamps)))
    r, half_track = robot.wheel_radius_m, robot.half_track_m
    v = r * speeds.sum(axis=1) / 2.0
    w = r * (speeds[:, 0] - speeds[:, 1]) / (2.0 * half_track)
    m, a = robot.mass_kg, robot.com_offset_m
    friction = robot.viscous_friction_N_m_s * speeds + robot.coulomb_friction_N_m * np.tanh(
        speeds / robot.coulomb_speed_rad_s)
    mid = (slice(1, None), slice(None, -1))
    v_m, w_m = (v[mid[0]] + v[mid[1]]) / 2, (w[mid[0]] + w[mid[1]]) / 2
    f_m = (friction[mid[0]] + friction[mid[1]]) / 2
    force = m * np.diff(v) / dt - m * a * w_m * w_m + f_m.sum(axis=1) / r
    moment = (robot.inertia_about_p_kg_m2 * np.diff(w) / dt + m * a * v_m * w_m
              + half_track * (f_m[:, 0] - f_m[:, 1]) / r)
    figure, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    axes[0].plot(stamps[1:], torques[1:].sum(axis=1) / r, label='measured', linewidth=0.8)
    axes[0].plot(stamps[1:], force, label='model', linewidth=0.8)
    axes[0].set_ylabel('force [N]')
    axes[1].plot(stamps[1:], half_track * (torques[1:, 0] - torques[1:, 1]) / r,
                 label='measured', linewidth=0.8)
    axes[1].plot(stamps[1:], moment, label='model', linewidth=0.8)
    axes[1].set_ylabel('moment [N m]')
    axes[1].set_xlabel('t [s]')
    for axis in axes:
        axis.grid(True, alpha=0.3)
        axis.legend(fontsize=8)
    figure.suptitle(f'identification fit: {Path(bag).name} (unsmoothed data)')
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of `identify`."""
    parser = argparse.ArgumentParser(prog='identify', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', help='bag folder (or .mcap) of an excitation run')
    parser.add_argument('--out', default=None, help='write the params file here')
    parser.add_argument('--figure', default=None, help='write a fit-quality PNG here (--torque)')
    parser.add_argument('--mass', type=float, default=None,
                        help='the robot weighed [kg]: gives the scale (else scale-free)')
    parser.add_argument('--wheel-radius', type=float, default=RobotParams().wheel_radius_m)
    parser.add_argument('--half-track', type=float, default=RobotParams().half_track_m)
    parser.add_argument('--wheel-diameter-ratio', type=float, default=1.0,
                        help="the right wheel's diameter over the left's (calibrate --odometry "
                        'measures it): written to the params file as it is')
    parser.add_argument('--battery-voltage', type=float,
                        default=MotorParams().battery_voltage_V)
    parser.add_argument('--counts-per-rev', type=int, default=None,
                        help='encoder counts per wheel turn (default: from the bag)')
    parser.add_argument('--max-validation-error', type=float, default=0.15,
                        help='refuse when the held-out wheel-speed error is above this '
                             '(relative RMS)')
    parser.add_argument('--torque', action='store_true',
                        help='fit from the drive torques (sim_plant bags only)')
    parser.add_argument('--window', type=int, default=11,
                        help='smoothing window [samples] (--torque)')
    args = parser.parse_args(argv)
    if args.mass is not None and not args.mass > 0.0:
        parser.exit(2, f'identify: error: --mass must be a positive number of kg, got '
                       f'{args.mass}\n')
    try:
        # Before the fit, not after it (the fit would be lost).
        RobotParams(wheel_diameter_ratio=args.wheel_diameter_ratio)
        for path, what in ((args.out, 'the params file (--out)'),
                           (args.figure, 'the figure (--figure)')):
            if path:
                check_writable(path, what)
    except WmrError as error:
        parser.exit(2, f'identify: error: {error}\n')
    motor_guess = MotorParams(battery_voltage_V=args.battery_voltage)
    try:
        if args.torque:
            robot, motor, body, drive = identify(Path(args.bag), args.wheel_radius,
                                                 args.half_track, motor_guess, args.window)
            lines = [f'identified from {args.bag} (drive torques): {body.samples} equations, '
                     f'condition {body.condition:.3g}, residual {body.rms_residual:.3g}']
            for fit in (body, drive):
                for name, value, ci in zip(fit.names, fit.values, fit.ci95):
                    lines.append(f'{name:30s} {value:12.6g} +/- {ci:.3g} (95 %)')
        else:
            robot, motor, fit, report = identify_from_counts(
                Path(args.bag), args.wheel_radius, args.half_track, motor_guess, args.mass,
                args.counts_per_rev)
            lines = [f'identified from {args.bag} (duty and counts, '
                     f'{report["counts_per_rev"]} counts per turn): {fit.windows} windows, '
                     f'condition {fit.condition:.3g}; assumed {report["assumed"]}']
            names = ('m/G', 'J_p/G', 'm a/G', 'K + b/G', 'c/G', 'dead band')
            values = np.append(fit.theta, fit.deadband_duty)
            cis = np.append(fit.theta_ci95, fit.deadband_ci95)
            for name, value, ci in zip(names, values, cis):
                lines.append(f'{name:30s} {value:12.6g} +/- {ci:.3g} (95 %)')
            lines.append(f'validation on the last {report["held_out_s"]:.1f} s, open loop: '
                         f'wheel-speed error {100 * report["validation_error"]:.1f} %')
            if report['validation_error'] > args.max_validation_error:
                raise IdentificationError(
                    f'the identified model fails its validation: wheel-speed error '
                    f'{100 * report["validation_error"]:.1f} % on the held-out '
                    f'{report["held_out_s"]:.1f} s (at most '
                    f'{100 * args.max_validation_error:.0f} %); record a longer or richer '
                    'excitation, or check the wheel radius, half track and battery voltage')
    except (WmrError, OSError) as error:
        parser.exit(2, f'identify: error: {error}\n')
    sys.stdout.write('\n'.join(lines) + '\n')
    robot = replace(robot, wheel_diameter_ratio=args.wheel_diameter_ratio)
    if args.out:
        out = Path(args.out)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(params_yaml(robot, motor, '\n'.join(lines)), encoding='utf-8')
        except OSError as error:
            parser.exit(2, f'identify: error: cannot write {out}: {error.strerror} (the fit '
                           'is above)\n')
    if args.figure and args.torque:
        plot_fit(Path(args.bag), robot, Path(args.figure))
    return 0


if __name__ == '__main__':
    sys.exit(main())
