"""identify: parameters from a recorded run, written as a params file the tracker loads."""

import json
import os
from pathlib import Path
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from calibration_helpers import assert_calibration_meets_issue_21
from wmr_control.cli import identify
from wmr_control.core.motor import MotorParams
from wmr_control.ros.params import motor_params

REPO = Path(__file__).resolve().parents[1]

# The simulated robot differs from the defaults by 30 % and more in every parameter.
TRUE = {'robot': {'mass': 14.0, 'inertia': 3.0, 'com_offset': 0.08, 'viscous_friction': 0.03,
                  'coulomb_friction': 0.15},
        'motor': {'torque_constant': 0.0155, 'back_emf_constant': 0.0155}}


def _track(tmp_path, trajectory, bag, *extra, counts_per_rev=3200):
    params = tmp_path / 'true_robot.yaml'
    params.write_text(yaml.safe_dump({'sim_plant': {'ros__parameters': {
        **TRUE, 'encoder': {'counts_per_rev': counts_per_rev}}}}))
    arguments = [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args', '-p',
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
        [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args', '-p', 'duration:=3.0',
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
        [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args', '-p', 'duration:=3.0',
         '-p', 'real_time_factor:=0.0', '-p', f'params_file:={out}'], cwd=REPO,
        capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    # A model that cannot predict the held-out run is refused, saying why.
    with pytest.raises(SystemExit) as exit_info:
        identify.main([str(bag), '--max-validation-error', '0.001'])
    assert exit_info.value.code == 2
    assert 'fails its validation' in capsys.readouterr().err


# --- Reading a bridge's telemetry: frames paired with their firmware time -----------------

COUNTS_PER_REV = 1600


def _telemetry_bag(path, frames):
    """Write a bag as serial_bridge records one.

    Per frame joint_states, wheel_telemetry, then firmware_time; each frame is (host stamp
    ns, firmware time ns, boot, (right, left) counts).
    """
    import math
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState, TimeReference
    from wmr_control.io.bag import BagWriter, qos_dict
    from wmr_control.ros.convert import ns_to_stamp
    writer = BagWriter(path)
    qos = [qos_dict('reliable', 'volatile', 10)]
    joints = writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState', '', qos)
    telemetry = writer.add_topic('/wheel_telemetry', 'sensor_msgs/msg/JointState', '', qos)
    firmware = writer.add_topic('/firmware_time', 'sensor_msgs/msg/TimeReference', '', qos)
    log_ns = 10**9
    for stamp, time_ref, boot, (right, left) in frames:
        angles = JointState(position=[left * 2 * math.pi / COUNTS_PER_REV,
                                      right * 2 * math.pi / COUNTS_PER_REV])
        raw = JointState(position=[float(left), float(right)], effort=[0.3, 0.4])
        angles.header.stamp = raw.header.stamp = ns_to_stamp(stamp)
        time = TimeReference(time_ref=ns_to_stamp(time_ref), source=f'wmr_firmware boot {boot}')
        time.header.stamp = ns_to_stamp(stamp)
        for topic, message in ((joints, angles), (telemetry, raw), (firmware, time)):
            log_ns += 1000
            writer.write(topic, serialize_message(message), log_ns, log_ns)
    writer.close()


def _frames(count=600, boot=1):
    """Give frames every 10 ms of firmware time, the counts rising by 12 and 10 a frame."""
    return [(10**12 + k * 10**7, 5 * 10**9 + k * 10**7, boot, (1000 + 12 * k, 1000 + 10 * k))
            for k in range(count)]


def test_frames_whose_host_stamps_repeat_or_go_back_keep_their_own_firmware_time(tmp_path):
    frames = _frames()
    for k in range(10, len(frames), 7):                      # the host's stamps misbehave
        stamp, *rest = frames[k]
        frames[k] = (frames[k - 1][0] if k % 2 else frames[k - 1][0] - 2 * 10**6, *rest)
    _telemetry_bag(tmp_path / 'bag', frames)
    times, counts, duties, counts_per_rev = identify.read_telemetry(tmp_path / 'bag')
    assert len(times) == len(frames) and counts_per_rev == COUNTS_PER_REV
    assert list(times) == pytest.approx([frame[1] * 1e-9 for frame in frames])
    assert [tuple(row) for row in counts] == [frame[3] for frame in frames]
    assert duties.shape == (len(frames) - 1, 2)


def test_a_frame_published_twice_counts_once(tmp_path):
    frames = _frames()
    frames.insert(100, frames[99])
    _telemetry_bag(tmp_path / 'bag', frames)
    times, *_ = identify.read_telemetry(tmp_path / 'bag')
    assert len(times) == len(frames) - 1


def test_a_restart_is_what_the_boot_count_says(tmp_path):
    _telemetry_bag(tmp_path / 'bag', _frames(300, boot=3) + _frames(300, boot=4)[1:])
    with pytest.raises(identify.IdentificationError, match='boot 3 then 4'):
        identify.read_telemetry(tmp_path / 'bag')


def _run_identify(*arguments):
    return subprocess.run([sys.executable, '-m', 'wmr_control.cli.identify', *map(str, arguments)],
                          cwd=REPO, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('damage', ['cut', 'scrambled', 'summary offset'])
def test_a_damaged_bag_is_refused_in_one_line_that_says_how_to_recover_it(tmp_path, damage):
    import random
    import struct
    _telemetry_bag(tmp_path / 'bag', _frames())
    mcap = next((tmp_path / 'bag').glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    if damage == 'cut':
        data = data[:len(data) // 2] + b'\x01\x02\x03'
    elif damage == 'scrambled':
        scramble = random.Random(1)
        for _ in range(2000):
            data[scramble.randrange(100, len(data))] = scramble.randrange(256)
    else:       # the footer's summary_start past the file's end (the mcap library seeks there)
        struct.pack_into('<Q', data, len(data) - 8 - 29 + 9, 2**63 + 5)
    mcap.write_bytes(bytes(data))
    result = _run_identify(tmp_path / 'bag')
    assert result.returncode == 2 and 'Traceback' not in result.stderr, result.stderr[-2000:]
    assert len(result.stderr.strip().splitlines()) == 1
    assert 'cannot be read' in result.stderr and 'bag_recover' in result.stderr


def test_a_damaged_bag_is_refused_or_read_unchanged_never_misread(tmp_path):
    """Bytes changed anywhere: the summary's and the chunks' CRCs catch what would mislead.

    The bytes of a bag differ from run to run (its metadata), so the damage is drawn afresh:
    a fixed seed is no fixed case, and many draws cover what one could miss.
    """
    import random
    from wmr_control.errors import RecordingError
    _telemetry_bag(tmp_path / 'bag', _frames())
    mcap = next((tmp_path / 'bag').glob('*.mcap'))
    intact = mcap.read_bytes()
    expected = identify.read_telemetry(tmp_path / 'bag')
    draw = random.Random(7)
    outcomes = {'refused': 0, 'unchanged': 0}
    for changed_bytes in (1, 3, 30) * 40:
        data = bytearray(intact)
        for _ in range(changed_bytes):
            data[draw.randrange(len(data))] = draw.randrange(256)
        mcap.write_bytes(bytes(data))
        try:
            result = identify.read_telemetry(tmp_path / 'bag')
        except RecordingError as error:
            assert 'cannot be read' in str(error) and 'bag_recover' in str(error)
            outcomes['refused'] += 1
            continue
        for got, want in zip(result, expected):
            np.testing.assert_array_equal(got, want)
        outcomes['unchanged'] += 1
    assert outcomes['refused'] > 60, outcomes


def test_an_output_identify_cannot_write_is_refused_before_the_fit(tmp_path):
    _telemetry_bag(tmp_path / 'bag', _frames())
    result = _run_identify(tmp_path / 'bag', '--out', '/proc/wmr/robot.yaml')
    assert result.returncode == 2 and result.stdout == ''           # no fit was made
    assert result.stderr.strip() == ('identify: error: the params file (--out) '
                                     '/proc/wmr/robot.yaml: cannot write there; choose a file '
                                     'in a folder you can write to')


@pytest.mark.parametrize('arguments, named', [
    (['--mass', '-1'], '--mass must be a positive number, got -1.0'),
    (['--excitation-duration', 'nan'], '--excitation-duration must be a positive number'),
    (['--check-duration', '0'], '--check-duration must be a positive number'),
    (['--half-track', '0'], '--half-track must be a positive number'),
    (['--check-trajectory', 'eight'], "unknown trajectory 'eight'"),
    (['--backend', 'serial', '--plant-params', 'robot.yaml'], 'it needs --backend sim'),
    (['--plant-params', '/nonexistent/robot.yaml'], '--plant-params /nonexistent/robot.yaml'),
    (['--odometry', '--square-side', '-2'], '--square-side must be a positive number'),
    (['--odometry', '--odometry-runs', '0'], '--odometry-runs must be at least 1'),
    (['--odometry', '--tape', 'nan'], '--tape must be a length >= 0'),
])
def test_calibrate_refuses_a_bad_argument_before_anything_moves(tmp_path, arguments, named):
    out = tmp_path / 'calibration'
    started = time.monotonic()
    result = subprocess.run([sys.executable, '-m', 'wmr_control.cli.calibrate', '--out', str(out),
                             *arguments], cwd=REPO, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2 and named in result.stderr, result.stderr[-2000:]
    assert result.stderr.startswith('calibrate: error: ')
    assert len(result.stderr.strip().splitlines()) == 1
    assert not out.exists()                        # a rerun can use the same folder
    assert 'excitation' not in result.stdout and time.monotonic() - started < 30


def test_calibrate_reads_the_simulated_robot_as_rcl_gives_it_to_sim_plant(tmp_path):
    from wmr_control.cli.pipeline import simulated_robot
    from wmr_control.errors import InvalidParameterError
    params = tmp_path / 'robot.yaml'
    params.write_text('/**:\n  ros__parameters:\n    robot:\n      mass: 14.3\n'
                      '      inertia: 3.1\n    truth:\n      half_track: 0.51\n'
                      'sim_plant:\n  ros__parameters:\n    robot:\n      inertia: 2.9\n')
    # The layout config/wmr_control.yaml uses: the robot under /**, a node section winning;
    # every key sim_plant declares is used, truth.* under /** too.
    assert simulated_robot(str(params)) == {'robot.mass': 14.3, 'robot.inertia': 2.9,
                                            'truth.half_track': 0.51}
    # Every other key is refused, naming it: a typo under either, another node's key, a
    # section for another node.
    for text, named in [
            ('sim_plant:\n  ros__parameters:\n    robot:\n      mas: 14.3\n',
             "under sim_plant: 'robot.mas' is not a parameter of sim_plant; did you mean "
             "'robot.mass'?"),
            ('/**:\n  ros__parameters:\n    robot:\n      mas: 11.5\n',
             "under /**: 'robot.mas' is not a parameter of sim_plant; did you mean "
             "'robot.mass'?"),
            ('/**:\n  ros__parameters:\n    k_x: 5.0\n',
             "under /**: 'k_x' is not a parameter of sim_plant"),
            ('kinematic_controller:\n  ros__parameters:\n    k_x: 5.0\n',
             'a section for kinematic_controller: the simulated robot takes /** and sim_plant '
             'only')]:
        params.write_text(text)
        with pytest.raises(InvalidParameterError) as refused:
            simulated_robot(str(params))
        assert named in str(refused.value)


def test_calibrate_odometry_finds_the_hidden_wheels_and_cuts_the_true_error(tmp_path):
    """Issue 21 in simulation: 0.5 % wheel diameters and 2 % track, found by UMBmark's squares.

    The systematic end error falls at least 10-fold, the figure-eight's true-pose error at
    least 5-fold and to within 2 mm of what the odometry reports, and the params file
    carries the geometry to every node. Squares of 0.5 m (as through the firmware) and 10 s
    of the figure-eight (2 m and 20 s by default) meet the same targets; the 60-s excitation
    stays (on 30 s the mass interval missed the truth).
    """
    hidden = tmp_path / 'hidden.yaml'
    hidden.write_text('sim_plant:\n  ros__parameters:\n    truth:\n'
                      '      right_wheel_radius: 0.050125\n      left_wheel_radius: 0.049875\n'
                      '      half_track: 0.51\n')
    out = tmp_path / 'calibration'
    result = subprocess.run([sys.executable, '-m', 'wmr_control.cli.calibrate', '--out', str(out),
                             '--plant-params', str(hidden), '--odometry', '--mass', '10.0',
                             '--square-side', '0.5', '--odometry-runs', '1',
                             '--check-duration', '10.0'],
                            cwd=REPO, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    odometry = json.loads((out / 'odometry.json').read_text())
    assert odometry['wheel_diameter_ratio'] == pytest.approx(1.0025 / 0.9975, abs=2e-4)
    assert odometry['half_track_m'] == pytest.approx(0.51, abs=5e-4)
    assert_calibration_meets_issue_21(out, 10.0)
