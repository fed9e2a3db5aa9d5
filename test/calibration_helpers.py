"""What calibrate's params file states, read back the way a user reads it."""

import json
from pathlib import Path
from typing import Dict, Tuple

import yaml

from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import RobotParams


def stated_intervals(params_file: Path) -> Dict[str, Tuple[float, float]]:
    """Give each identified quantity's (value, 95 % half-width) from the file's comments.

    identify writes them as '# NAME  VALUE +/- CI (95 %)' above the parameters.
    """
    stated = {}
    for line in params_file.read_text().splitlines():
        if line.startswith('# ') and '+/-' in line:
            left, right = line[2:].split('+/-')
            name, value = left.rsplit(None, 1)
            stated[name.strip()] = (float(value), float(right.split()[0]))
    return stated


def default_robot_quantities(mass_kg: float) -> Dict[str, float]:
    """Give what identification should find on a robot of default dynamics weighing that.

    Scale-free, over the motor's torque per volt G, as identify states them.
    """
    motor, nominal = MotorParams(), RobotParams()
    per_volt = motor.torque_per_volt_N_m_per_V
    return {'m/G': mass_kg / per_volt, 'J_p/G': nominal.inertia_about_p_kg_m2 / per_volt,
            'm a/G': mass_kg * nominal.com_offset_m / per_volt,
            'K + b/G': motor.wheel_back_emf_V_s_per_rad, 'c/G': 0.0, 'dead band': 0.0}


def assert_within_stated_intervals(params_file: Path, mass_kg: float) -> None:
    """Assert that every identified quantity is within its stated interval of the truth."""
    true = default_robot_quantities(mass_kg)
    stated = stated_intervals(params_file)
    assert set(stated) == set(true)
    for name, (value, interval) in stated.items():
        assert abs(value - true[name]) <= interval, (name, value, interval, true[name])


def assert_calibration_meets_issue_21(out: Path, mass_kg: float) -> None:
    """Assert what issue 21 asks of `calibrate --odometry` (its folder ``out``).

    UMBmark's systematic error at least 10-fold lower; the geometry in the params file; the
    figure-eight's true-pose RMS error at least 5-fold lower and within 2 mm of what the
    odometry reports; the dynamics, identified on the calibrated geometry of a robot with
    the default dynamics, each within its stated interval.
    """
    odometry = json.loads((out / 'odometry.json').read_text())
    assert odometry['umbmark_nominal_m'] / odometry['umbmark_calibrated_m'] >= 10.0
    robot = yaml.safe_load((out / 'robot.yaml').read_text())['/**']['ros__parameters']['robot']
    assert robot['wheel_diameter_ratio'] == odometry['wheel_diameter_ratio']
    assert robot['half_track'] == odometry['half_track_m']
    before = json.loads((out / 'before.json').read_text())['metrics']
    after = json.loads((out / 'after.json').read_text())['metrics']
    assert before['true_rms_position_error_m'] / after['true_rms_position_error_m'] >= 5.0
    assert after['true_rms_position_error_m'] - after['rms_position_error_m'] <= 0.002
    assert_within_stated_intervals(out / 'robot.yaml', mass_kg)
    report = (out / 'report.txt').read_text()
    assert 'UMBmark systematic error' in report and 'true_rms_position_error_m' in report
