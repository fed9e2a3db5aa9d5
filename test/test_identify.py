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
    from wmr_control.bag import BagWriter, qos_dict
    from wmr_control.ros_convert import ns_to_stamp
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
