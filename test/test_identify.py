"""identify: parameters from a recorded run, written as a params file the tracker loads."""

import os
from pathlib import Path
import subprocess
import sys

import pytest
import yaml

from wmr_control import identify
from wmr_control.core.motor import MotorParams
from wmr_control.ros_params import motor_params

REPO = Path(__file__).resolve().parents[1]

# The simulated robot differs from the defaults by 30 % and more in every parameter.
TRUE = {'robot': {'mass': 14.0, 'inertia': 3.0, 'com_offset': 0.08, 'viscous_friction': 0.03,
                  'coulomb_friction': 0.15},
        'motor': {'torque_constant': 0.0155, 'back_emf_constant': 0.0155}}


def _track(tmp_path, trajectory, bag, *extra, counts_per_rev=3200):
    params = tmp_path / 'true_robot.yaml'
    params.write_text(yaml.safe_dump({'sim_plant': {'ros__parameters': {
        **TRUE, 'encoder': {'counts_per_rev': counts_per_rev}}}}))
    arguments = [sys.executable, '-m', 'wmr_control.tracker', '--ros-args', '-p',
                 f'trajectory:={trajectory}', '-p', 'real_time_factor:=0.0', '-p',
                 f'params_file:={params}', '-p', f'record:={bag}', '-p', 'settle_time:=5.0']
    for param in extra:
        arguments += ['-p', param]
    result = subprocess.run(arguments, cwd=REPO, capture_output=True, text=True, timeout=300,
                            env=dict(os.environ))
    assert result.returncode == 0, result.stderr[-3000:]


def test_identify_recovers_the_robot_and_the_tracker_loads_the_result(tmp_path, ros_domain):
    bag = tmp_path / 'excitation'
    _track(tmp_path, 'excitation', bag)
    out, figure = tmp_path / 'robot.yaml', tmp_path / 'fit.png'
    assert identify.main([str(bag), '--torque', '--out', str(out), '--figure',
                          str(figure)]) == 0
    found = yaml.safe_load(out.read_text())['/**']['ros__parameters']
    for group, values in TRUE.items():
        for name, value in values.items():
            assert found[group][name] == pytest.approx(value, rel=0.05), f'{group}.{name}'
    assert figure.read_bytes()[:4] == b'\x89PNG'
    result = subprocess.run(
        [sys.executable, '-m', 'wmr_control.tracker', '--ros-args', '-p', 'duration:=3.0',
         '-p', 'real_time_factor:=0.0', '-p', f'params_file:={out}'], cwd=REPO,
        capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]


def test_a_bag_without_wheel_torques_is_refused_by_name(tmp_path, ros_domain, capsys):
    bag = tmp_path / 'kinematic'
    _track(tmp_path, 'circle', bag, 'duration:=5.0', 'config:=a')  # no dynamic model at all
    with pytest.raises(SystemExit) as exit_info:
        identify.main([str(bag), '--torque'])
    assert exit_info.value.code == 2
    assert '0 joint_states' in capsys.readouterr().err


def test_identify_from_duty_and_counts_recovers_what_they_can_tell(tmp_path, ros_domain,
                                                                   capsys):
    """The same command a serial bag takes: /wheel_telemetry (counts, applied duty) only."""
    bag = tmp_path / 'excitation'
    _track(tmp_path, 'excitation', bag, counts_per_rev=1600)      # a real encoder's resolution
    out = tmp_path / 'robot.yaml'
    assert identify.main([str(bag), '--mass', '14.0', '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    assert '1600 counts per turn' in printed and 'validation on the last' in printed
    found = yaml.safe_load(out.read_text())['/**']['ros__parameters']
    true_motor = MotorParams(torque_constant_N_m_per_A=0.0155,
                             back_emf_constant_V_s_per_rad=0.0155)
    motor = motor_params({**{f'motor.{k}': v for k, v in found['motor'].items()},
                          'motor.max_current': 0.0, 'motor.battery_resistance': 0.0})
    assert motor.torque_per_volt_N_m_per_V == pytest.approx(
        true_motor.torque_per_volt_N_m_per_V, rel=0.05)
    # K and viscous friction come only as K + b/G: all of it is put in K.
    assert motor.wheel_back_emf_V_s_per_rad == pytest.approx(
        true_motor.wheel_back_emf_V_s_per_rad
        + TRUE['robot']['viscous_friction'] / true_motor.torque_per_volt_N_m_per_V, rel=0.05)
    assert found['robot']['inertia'] == pytest.approx(TRUE['robot']['inertia'], rel=0.05)
    assert found['robot']['com_offset'] == pytest.approx(TRUE['robot']['com_offset'], rel=0.05)
    # Coulomb friction trades off against the dead band on the tracker's forward-only
    # excitation: about 5 % here (within 5 % on a richer excitation, test_identification).
    assert found['robot']['coulomb_friction'] == pytest.approx(
        TRUE['robot']['coulomb_friction'], rel=0.10)
    result = subprocess.run(
        [sys.executable, '-m', 'wmr_control.tracker', '--ros-args', '-p', 'duration:=3.0',
         '-p', 'real_time_factor:=0.0', '-p', f'params_file:={out}'], cwd=REPO,
        capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    # A model that cannot predict the held-out run is refused, saying why.
    with pytest.raises(SystemExit) as exit_info:
        identify.main([str(bag), '--max-validation-error', '0.001'])
    assert exit_info.value.code == 2
    assert 'fails its validation' in capsys.readouterr().err
