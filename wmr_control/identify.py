"""identify: fit the robot's dynamic parameters to a recorded run, write a params file.

    tracker --ros-args -p trajectory:=excitation -p record:=out/excite
    identify out/excite --out robot.yaml [--figure fit.png]
    tracker --ros-args -p params_file:=robot.yaml

Uses /joint_states (wheel speeds; effort = the mean drive torque over each step, which
sim_plant reports) and /wheel_duty (the duty of each step). Fits the rigid body (m, I_c + m a^2,
m a, viscous and Coulomb friction per wheel) and the motor (torque per volt G, wheel back-EMF K)
by least squares with 95 % intervals (core/identification.py), refuses a run with too little
excitation, and writes the result in the `/**: ros__parameters:` form the tracker loads.
Wheel radius and half track are measured with a ruler: give them if they are not the defaults.
Without torques (the real robot's joint_states have none) the scale is not identifiable;
see docs/MODEL.md.
"""

import argparse
from pathlib import Path
import sys
from typing import Optional, Sequence

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import yaml

from wmr_control.bag import mcap_file
from wmr_control.core.identification import fit_motor, fit_rigid_body, to_params
from wmr_control.core.motor import DcMotor, MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.errors import IdentificationError, WmrError
from wmr_control.ros_convert import stamp_to_ns


def read_wheels(bag: Path):
    """(stamps [s], speeds (N, 2) right/left, torques (N, 2), duty of each interval (N, 2))."""
    stamps, speeds, torques, duty_after = [], [], [], []
    last_duty = None
    with open(mcap_file(bag), 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(
                topics=['/joint_states', '/wheel_duty'], log_time_order=True):
            if channel.topic == '/wheel_duty':
                # The duty that follows a joint_states sample drives the interval after it.
                if duty_after and duty_after[-1] is None and len(msg.data) == 2:
                    duty_after[-1] = (msg.data[1], msg.data[0])
                last_duty = msg.data
                continue
            if len(msg.velocity) != 2 or len(msg.effort) != 2:
                raise IdentificationError(f'{bag}: joint_states without wheel torques (effort); '
                                          'only sim_plant records them, see docs/MODEL.md')
            stamps.append(stamp_to_ns(msg.header.stamp) * 1e-9)
            speeds.append((msg.velocity[1], msg.velocity[0]))
            torques.append((msg.effort[1], msg.effort[0]))
            duty_after.append(None)
    if len(stamps) < 100 or last_duty is None:
        raise IdentificationError(f'{bag}: {len(stamps)} joint_states and '
                                  f'{"no" if last_duty is None else "some"} wheel_duty: '
                                  'record a run of the pipeline with the dynamic model')
    return (np.array(stamps), np.array(speeds), np.array(torques),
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


def params_yaml(robot: RobotParams, motor: MotorParams, comment: str) -> str:
    """Format the params file the tracker loads (robot and motor for every node)."""
    tree = {'/**': {'ros__parameters': {
        'robot': {'mass': robot.mass_kg, 'inertia': robot.inertia_kg_m2,
                  'wheel_radius': robot.wheel_radius_m, 'half_track': robot.half_track_m,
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
    from wmr_control.report import plt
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
    parser.add_argument('bag', help='bag folder (or .mcap) of a run with the dynamic model')
    parser.add_argument('--out', default=None, help='write the params file here')
    parser.add_argument('--figure', default=None, help='write a fit-quality PNG here')
    parser.add_argument('--wheel-radius', type=float, default=RobotParams().wheel_radius_m)
    parser.add_argument('--half-track', type=float, default=RobotParams().half_track_m)
    parser.add_argument('--window', type=int, default=11, help='smoothing window [samples]')
    args = parser.parse_args(argv)
    try:
        robot, motor, body, drive = identify(Path(args.bag), args.wheel_radius, args.half_track,
                                             MotorParams(), args.window)
    except (WmrError, OSError) as error:
        parser.exit(2, f'identify: error: {error}\n')
    lines = [f'identified from {args.bag}: {body.samples} equations, condition '
             f'{body.condition:.3g}, residual {body.rms_residual:.3g}']
    for fit in (body, drive):
        for name, value, ci in zip(fit.names, fit.values, fit.ci95):
            lines.append(f'{name:30s} {value:12.6g} +/- {ci:.3g} (95 %)')
    sys.stdout.write('\n'.join(lines) + '\n')
    if args.out:
        Path(args.out).write_text(params_yaml(robot, motor, '\n'.join(lines)), encoding='utf-8')
    if args.figure:
        plot_fit(Path(args.bag), robot, Path(args.figure))
    return 0


if __name__ == '__main__':
    sys.exit(main())
