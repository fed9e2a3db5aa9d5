"""identify: parameters from a recorded run, written as a params file the tracker loads."""

import os
from pathlib import Path
import subprocess
import sys

import pytest
import yaml

from wmr_control import identify

REPO = Path(__file__).resolve().parents[1]

# The simulated robot differs from the defaults by 30 % and more in every parameter.
TRUE = {'robot': {'mass': 14.0, 'inertia': 3.0, 'com_offset': 0.08, 'viscous_friction': 0.03,
                  'coulomb_friction': 0.15},
        'motor': {'torque_constant': 0.0155, 'back_emf_constant': 0.0155}}


def _track(tmp_path, trajectory, bag, *extra):
    params = tmp_path / 'true_robot.yaml'
    params.write_text(yaml.safe_dump({'sim_plant': {'ros__parameters': TRUE}}))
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
    assert identify.main([str(bag), '--out', str(out), '--figure', str(figure)]) == 0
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
        identify.main([str(bag)])
    assert exit_info.value.code == 2
    assert '0 joint_states' in capsys.readouterr().err
