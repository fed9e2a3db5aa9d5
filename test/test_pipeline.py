"""End to end: the tracker and the nodes as processes, talking over DDS."""

import collections
import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest
from std_msgs.msg import Float64MultiArray

from ros_helpers import Collector, RosHarness
from wmr_control.cli import study
from wmr_control.errors import InvalidParameterError
from wmr_control.io.bag import read_summary

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _start(module, *params):
    arguments = [sys.executable, '-m', module, '--ros-args']
    for param in params:
        arguments += ['-p', param]
    return subprocess.Popen(arguments, cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _finish(process, timeout_s=20.0):
    try:
        out, err = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
        raise AssertionError(f'{process.args} did not exit in {timeout_s} s:\n{err[-2000:]}')
    return process.returncode, out, err


@pytest.mark.parametrize('config', ['a', 'b', 'c', 'd'])
def test_tracker_agrees_with_study_run(ros_domain, tmp_path, config):
    """The ROS plumbing adds sampling and nothing else: same metrics to 1e-9 relative."""
    tracker_json, study_json = tmp_path / 'tracker.json', tmp_path / 'study.json'
    tracker = _start('wmr_control.cli.tracker', 'trajectory:=figure8', f'config:={config}',
                     'duration:=20.0', 'real_time_factor:=0.0', 'settle_time:=5.0',
                     f'json:={tracker_json}')
    code, out, err = _finish(tracker, 120.0)
    assert code == 0, err[-3000:]
    assert 'rms_position_error_m' in out and '100%' in err
    study.main(['run', '--trajectory', 'figure8', '--config', config, '--duration', '20',
                '--settle-time', '5', '--json', str(study_json), '--quiet'])
    from_ros = json.loads(tracker_json.read_text())
    from_study = json.loads(study_json.read_text())
    context = f'tracker {from_ros}\nstudy {from_study}\nstderr {err[-3000:]}'
    assert from_ros['config']['samples'] == 2001, context
    for key, expected in from_study['metrics'].items():
        if key == 'saturation_intervals_s':
            continue       # the study's own: no topic says which step saturated
        if expected is None:
            assert from_ros['metrics'][key] is None, context
        else:
            assert from_ros['metrics'][key] == pytest.approx(expected, rel=1e-9, abs=1e-12), \
                f'{key}: {context}'


def test_on_hidden_wheels_the_tracker_reports_the_true_error_beside_the_odometrys(
        ros_domain, tmp_path):
    """sim_plant's truth.* wheels move the robot; its encoder odometry counts nominal ones.

    The controller follows the odometry to a fraction of a millimetre; the true pose, which
    the tracker reports beside it as true_*, is centimetres off (issue 21's hidden robot:
    0.5 % wheel diameter mismatch, 2 % track error).
    """
    params = tmp_path / 'hidden.yaml'
    params.write_text('sim_plant:\n  ros__parameters:\n    truth:\n'
                      '      right_wheel_radius: 0.050125\n      left_wheel_radius: 0.049875\n'
                      '      half_track: 0.51\n')
    runs = {}
    for source in ('', 'ground_truth'):
        report = tmp_path / f'tracker{source}.json'
        code, _, err = _finish(_start('wmr_control.cli.tracker', 'trajectory:=figure8',
                                      'measurement:=encoders', 'duration:=30.0',
                                      'settle_time:=5.0', 'real_time_factor:=0.0',
                                      f'params_file:={params}', f'json:={report}',
                                      *([f'true_pose:={source}'] if source else [])), 120.0)
        assert code == 0, err[-3000:]
        runs[source] = json.loads(report.read_text())
    metrics = runs['']['metrics']
    assert metrics['rms_position_error_m'] < 0.001
    assert metrics['true_rms_position_error_m'] > 0.02
    # The same truth read as an external pose topic (-p true_pose:=, a motion capture's way:
    # its own stamps, interpolated, aligned to the odometry at the start) gives the same.
    external = runs['ground_truth']
    assert external['config']['true_pose'] == 'ground_truth' == runs['']['config']['true_pose']
    true_keys = [key for key in metrics if key.startswith('true_')]
    assert len(true_keys) >= 5
    for key in true_keys + ['rms_position_error_m']:
        assert external['metrics'][key] == pytest.approx(metrics[key], rel=1e-9, abs=1e-12), key


def test_a_true_pose_source_that_lags_still_covers_the_whole_run(ros_domain, tmp_path):
    """A pose source's samples come after the odometry's: a motion capture's latency.

    Here sim_plant's ground truth relayed as PoseStamped 0.1 s late, of another type than
    the tracker reads first: the simulation waits until the source is heard, and the end of
    the run waits for its last sample (at most TRUE_POSE_GAP_S), so the true_* metrics
    cover the run (they equal the odometry's: the truth is fed back). Without either wait
    the tracker reported no true pose at all, as calibrate's check runs through the
    firmware showed.
    """
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    ros = RosHarness(ros_domain)
    relay = ros.node('late_truth')
    publisher = relay.create_publisher(PoseStamped, 'late_truth', 100)
    pending = collections.deque()

    def delay(msg):
        pose = PoseStamped(header=msg.header)
        pose.pose = msg.pose.pose
        pending.append((time.monotonic() + 0.1, pose))
    relay.create_subscription(Odometry, 'ground_truth', delay, 100)
    report = tmp_path / 'tracker.json'
    tracker = _start('wmr_control.cli.tracker', 'trajectory:=figure8', 'duration:=3.0',
                     'settle_time:=1.0', 'real_time_factor:=1.0', 'true_pose:=late_truth',
                     f'json:={report}')
    try:
        deadline = time.monotonic() + 60.0
        while tracker.poll() is None and time.monotonic() < deadline:
            ros.executor.spin_once(timeout_sec=0.002)
            while pending and pending[0][0] <= time.monotonic():
                publisher.publish(pending.popleft()[1])
    finally:
        code, _, err = _finish(tracker, 20.0)
        ros.close()
    assert code == 0, err[-3000:]
    metrics = json.loads(report.read_text())['metrics']
    assert 'do not cover' not in err
    for key in ('rms_position_error_m', 'max_position_error_m', 'whole_rms_position_error_m'):
        assert metrics[f'true_{key}'] == pytest.approx(metrics[key], rel=1e-6, abs=1e-9), key


@pytest.mark.parametrize('noise_rad', [0.0, 0.005])
def test_adaptive_on_encoder_odometry_agrees_with_the_study(ros_domain, tmp_path, noise_rad):
    """Run config d on encoder odometry (and noisy encoders) as the study does.

    Its dead zone and period-mean learning are the study's: the metrics agree to 1e-9. The
    noisy robot's seed is in its params file (the tracker's own not set): the file's holds.
    """
    params = tmp_path / 'noise.yaml'
    seeded = noise_rad > 0.0
    params.write_text('sim_plant:\n  ros__parameters:\n' + ('    seed: 3\n' if seeded else '')
                      + f'    encoder:\n      noise: {noise_rad!r}\n')
    tracker_json, study_json = tmp_path / 'tracker.json', tmp_path / 'study.json'
    code, _, err = _finish(_start('wmr_control.cli.tracker', 'trajectory:=figure8', 'config:=d',
                                  'measurement:=encoders', 'duration:=20.0',
                                  'settle_time:=5.0', 'real_time_factor:=0.0',
                                  f'params_file:={params}', f'json:={tracker_json}',
                                  *([] if seeded else ['seed:=3'])), 120.0)
    assert code == 0, err[-3000:]
    assert json.loads(tracker_json.read_text())['config']['seed'] == 3
    study.main(['run', '--trajectory', 'figure8', '--config', 'd', '--duration', '20',
                '--settle-time', '5', '--measurement', 'encoders', '--seed', '3',
                '--encoder-noise', repr(noise_rad), '--json', str(study_json), '--quiet'])
    from_ros = json.loads(tracker_json.read_text())['metrics']
    from_study = json.loads(study_json.read_text())['metrics']
    # What the loop did, the odometry's error (what the controller saw, all a robot knows)
    # and the true pose's beside it, named alike by both.
    for key in ('control_effort_N2m2s', 'commanded_control_effort_N2m2s', 'peak_torque_Nm',
                'commanded_peak_torque_Nm', 'saturation_fraction'):
        assert from_ros[key] == pytest.approx(from_study[key], rel=1e-9), key
    for key in ('rms_position_error_m', 'max_position_error_m', 'whole_rms_position_error_m',
                'iae_position_m_s', 'rms_heading_error_rad'):
        assert from_ros[key] == pytest.approx(from_study[key], rel=1e-9), key
        assert from_ros[f'true_{key}'] == pytest.approx(from_study[f'true_{key}'], rel=1e-9), key
    assert from_ros['rms_position_error_m'] != pytest.approx(
        from_ros['true_rms_position_error_m'], rel=1e-3)
    # Without noise the adaptation moved (this is not configuration c in disguise); with
    # 0.005 rad the dead zone, sized to what counts and noise resolve, blocks every update
    # here, so d is c: what README and MODEL.md say.
    study.main(['run', '--trajectory', 'figure8', '--config', 'c', '--duration', '20',
                '--settle-time', '5', '--measurement', 'encoders', '--seed', '3',
                '--encoder-noise', repr(noise_rad), '--json', str(study_json), '--quiet'])
    fixed = json.loads(study_json.read_text())['metrics']
    moved = abs(fixed['control_effort_N2m2s'] / from_ros['control_effort_N2m2s'] - 1) > 1e-6
    assert moved == (noise_rad == 0.0)


def test_tracker_agrees_with_the_study_when_the_model_is_not_the_robot(
        ros_domain, tmp_path, rng):
    """One convention for the tracked point C: the controllers' model places it, everywhere.

    A plant whose mass, inertia and CoM offset differ from the model's (drawn), tracked
    point C: the tracker and the scalar simulator give the same metrics to 1e-9.
    """
    import dataclasses
    from wmr_control.core.robot import RobotParams
    from wmr_control.core.trajectory_catalog import make_trajectory
    from wmr_sim.closed_loop import LoopConfig, simulate
    plant = RobotParams(mass_kg=float(rng.uniform(8, 16)),
                        inertia_kg_m2=float(rng.uniform(3, 7)),
                        com_offset_m=float(rng.uniform(0.02, 0.1)))
    model = dataclasses.replace(plant, mass_kg=10.0, inertia_kg_m2=5.0,
                                com_offset_m=float(rng.uniform(0.02, 0.1)))

    def section(robot):
        return ('  ros__parameters:\n    robot:\n'
                f'      mass: {robot.mass_kg!r}\n      inertia: {robot.inertia_kg_m2!r}\n'
                f'      com_offset: {robot.com_offset_m!r}\n')
    params = tmp_path / 'mismatch.yaml'
    params.write_text('sim_plant:\n' + section(plant) + 'dynamic_controller:\n'
                      + section(model) + 'kinematic_controller:\n  ros__parameters:\n'
                      f'    robot:\n      com_offset: {model.com_offset_m!r}\n')
    out = tmp_path / 'tracker.json'
    code, _, err = _finish(_start('wmr_control.cli.tracker', 'trajectory:=figure8', 'config:=c',
                                  'tracked_point:=C', 'duration:=20.0', 'settle_time:=5.0',
                                  'real_time_factor:=0.0', f'params_file:={params}',
                                  f'json:={out}'), 120.0)
    assert code == 0, err[-3000:]
    from_ros = json.loads(out.read_text())['metrics']
    expected = simulate(make_trajectory('figure8', duration_s=20.0), LoopConfig(
        config='c', tracked_point='C', duration_s=20.0, settle_time_s=5.0, robot=plant,
        controller_robot=model)).metrics()
    for key in ('rms_position_error_m', 'max_position_error_m', 'iae_position_m_s',
                'control_effort_N2m2s', 'commanded_peak_torque_Nm'):
        assert from_ros[key] == pytest.approx(expected[key], rel=1e-9), key


ROBOT_FILE = ('/**:\n  ros__parameters:\n    robot:\n      com_offset: 0.04\n'
              'sim_plant:\n  ros__parameters:\n    robot:\n      mass: 12.5\n'
              '    truth:\n      right_wheel_radius: 0.0502\n      left_wheel_radius: 0.0499\n'
              '    encoder:\n      counts_per_rev: 1200\n      noise: 0.002\n')


def test_study_run_simulates_the_robot_file_the_tracker_drives(ros_domain, tmp_path):
    """Issue 36: `study run --plant-params` takes the tracker's robot file, to 1e-9.

    sim_plant's section is the robot alone (a mass the model does not know, unequal true
    wheels, other encoders with noise), /** every node's (the tracked point's offset).
    """
    params = tmp_path / 'robot.yaml'
    params.write_text(ROBOT_FILE)
    tracker_json, study_json = tmp_path / 'tracker.json', tmp_path / 'study.json'
    code, _, err = _finish(_start('wmr_control.cli.tracker', 'trajectory:=figure8', 'config:=c',
                                  'tracked_point:=C', 'measurement:=encoders', 'seed:=4',
                                  'duration:=15.0', 'settle_time:=5.0', 'real_time_factor:=0.0',
                                  f'params_file:={params}', f'json:={tracker_json}'), 120.0)
    assert code == 0, err[-3000:]
    assert study.main(['run', '--trajectory', 'figure8', '--config', 'c', '--tracked-point',
                       'C', '--measurement', 'encoders', '--seed', '4', '--duration', '15',
                       '--settle-time', '5', '--plant-params', str(params), '--json',
                       str(study_json), '--quiet']) == 0
    from_ros = json.loads(tracker_json.read_text())['metrics']
    from_study = json.loads(study_json.read_text())['metrics']
    for key in ('rms_position_error_m', 'max_position_error_m', 'true_rms_position_error_m',
                'control_effort_N2m2s'):
        assert from_ros[key] == pytest.approx(from_study[key], rel=1e-9), key
    # The default robot is another run: the file was read, not ignored.
    study.main(['run', '--trajectory', 'figure8', '--config', 'c', '--tracked-point', 'C',
                '--measurement', 'encoders', '--seed', '4', '--duration', '15',
                '--settle-time', '5', '--json', str(study_json), '--quiet'])
    default = json.loads(study_json.read_text())['metrics']
    assert default['true_rms_position_error_m'] != pytest.approx(
        from_study['true_rms_position_error_m'], rel=1e-3)


@pytest.mark.parametrize('text, named', [
    ('sim_plant:\n  ros__parameters:\n    robot:\n      mas: 11.5\n', "'robot.mass'"),
    ('/**:\n  ros__parameters:\n    truth:\n      half_track: 0.3\n', None),
    ('sim_plant:\n  ros__parameters:\n    seed: 3\n', 'give --seed instead'),
    ('sim_plant:\n  ros__parameters:\n    lockstep: false\n', "sim_plant's node setting"),
    ('kinematic_controller:\n  ros__parameters:\n    k_x: 5.0\n', 'a section for '),
    ('sim_plant:\n  ros__parameters:\n    encoder:\n      noise: 0.01\n',
     'differs from --encoder-noise'),
], ids=['typo', 'truth under /**', 'seed', 'node setting', 'another node', 'two noises'])
def test_study_run_uses_or_refuses_every_key_of_a_robot_file(tmp_path, capsys, text, named):
    params = tmp_path / 'robot.yaml'
    params.write_text(text)
    arguments = ['run', '--trajectory', 'square', '--duration', '2', '--quiet',
                 '--measurement', 'encoders', '--encoder-noise', '0.002',
                 '--plant-params', str(params)]
    if named is None:                     # used: the robot's true half track is 0.3 m
        out = tmp_path / 'run.json'
        assert study.main(arguments + ['--json', str(out)]) == 0
        assert json.loads(out.read_text())['config']['truth']['half_track_m'] == 0.3
        return
    with pytest.raises(SystemExit) as exit_info:
        study.main(arguments)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert named in err and '--plant-params' in err and 'Traceback' not in err, err


# The nodes as separate processes, exactly as launch/sim.launch.xml (and docs/INTERFACES.md)
# starts them: test_launch.py.


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_a_run_commands_zero_and_exits_0(ros_domain, signum, tmp_path):
    ros = RosHarness(ros_domain)
    duty = Collector(ros.node('motor_watch'), Float64MultiArray, 'wheel_duty', 1000)
    bag = tmp_path / 'interrupted'
    tracker = _start('wmr_control.cli.tracker', 'trajectory:=square', 'real_time_factor:=1.0',
                     f'record:={bag}')
    try:
        assert ros.spin_until(lambda: len(duty) > 100, timeout_s=60.0)
        assert any(abs(value) > 0.01 for value in duty.last.data)
        tracker.send_signal(signum)
        code, out, err = _finish(tracker)
        ros.spin_for(0.3)
    finally:
        if tracker.poll() is None:
            tracker.kill()
        ros.close()
    assert code == 0, err[-2000:]
    assert list(duty.last.data) == [0.0, 0.0]
    assert 'zero torque was commanded' in err and signal.Signals(signum).name in err
    # The recording ends complete and indexed, the zero commands in it.
    counts = read_summary(bag)
    assert counts['/wheel_duty'] > 100 and (bag / 'metadata.yaml').is_file()
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(next(bag.glob('*.mcap')), 'rb') as stream:
        duties = [list(msg.data) for _, _, _, msg in make_reader(
            stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=['/wheel_duty'])]
    assert duties[-1] == [0.0, 0.0]


@pytest.mark.parametrize('params, message', [
    (['config:=e'], 'config must be one of a, b, c, d'),
    (['trajectory:=spiral'], 'unknown trajectory'),
    (['params_file:=/nonexistent.yaml'], 'params_file /nonexistent.yaml'),
    (['backend:=serial', 'config:=a'], 'config a is the ideal velocity plant'),
    (['start_pose:=[1.0, 2.0]'], 'start_pose must be [x, y, theta]'),
    (['rate:=fast'], "parameter 'rate' to 'fast' of type 'STRING', expecting type 'DOUBLE'"),
    (['rate:=-5'], 'Parameter rate out of range Min: 1.0'),     # an integer is a double too
    (['rate:=-5.0'], 'Parameter rate out of range Min: 1.0'),
    (['robot.mass:=.nan'], 'Parameter robot.mass out of range'),
])
def test_tracker_refuses_bad_parameters_with_a_reason(ros_domain, params, message):
    code, _, err = _finish(_start('wmr_control.cli.tracker', *params))
    assert code == 2 and message in err, err[-2000:]
    assert 'Traceback' not in err


@pytest.mark.parametrize('module', ['wmr_control.cli.tracker',
                                    'wmr_control.nodes.kinematic_controller',
                                    'wmr_control.nodes.recorder'])
def test_an_unreadable_params_file_is_one_line_and_exit_2(ros_domain, module):
    process = subprocess.Popen([sys.executable, '-m', module, '--ros-args', '--params-file',
                                '/nonexistent.yaml'], cwd=REPO, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    code, _, err = _finish(process)
    assert code == 2 and "Couldn't parse params file" in err and '/nonexistent.yaml' in err
    assert 'Traceback' not in err


@pytest.mark.parametrize('section, key, hint', [
    ('kinematic_controller', 'k_xx', "did you mean 'k_x'"),
    ('/**', 'robot.mas', "did you mean 'robot.mass'"),
    ('sim_plant', 'encoder.nosie', "did you mean 'encoder.noise'"),
])
def test_a_typo_in_the_tracker_params_file_is_an_error_naming_the_closest(
        ros_domain, tmp_path, section, key, hint):
    params = tmp_path / 'typo.yaml'
    params.write_text(f'{section}:\n  ros__parameters:\n    {key}: 1.0\n')
    code, _, err = _finish(_start('wmr_control.cli.tracker', f'params_file:={params}'))
    assert code == 2 and f"'{key}'" in err and hint in err, err[-2000:]


@pytest.mark.parametrize('path, section, key, hint', [
    ('-p', '/**', 'k_xx', "did you mean 'k_x'"),
    ('--params-file', '/**', 'k_xx', "did you mean 'k_x'"),
    ('--params-file', 'kinematic_controller', 'k_thetaa', "did you mean 'k_theta'"),
    ('--params-file', '/**/sim_plant', 'encoder.nosie', "did you mean 'encoder.noise'"),
])
def test_a_typo_on_the_tracker_command_line_is_an_error_naming_the_closest(
        ros_domain, tmp_path, path, section, key, hint):
    """`--ros-args -p KEY:=V` and `--ros-args --params-file FILE` are checked like params_file."""
    if path == '-p':      # it reaches every node, as a /** key does
        arguments = ['-p', f'{key}:=1.0']
    else:
        params = tmp_path / 'typo.yaml'
        params.write_text(f'{section}:\n  ros__parameters:\n    {key}: 1.0\n')
        arguments = ['--params-file', str(params)]
    process = subprocess.Popen([sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args',
                                '-p', 'duration:=1.0', '-p', 'real_time_factor:=0.0']
                               + arguments, cwd=REPO, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    code, _, err = _finish(process, 60.0)
    assert code == 2 and f"'{key}'" in err and hint in err, err[-2000:]
    assert 'Traceback' not in err


@pytest.mark.parametrize('file, given, outcome', [
    ({'sim_plant': {'seed': 7}}, {}, {'seed': 7}),
    ({'**': {'seed': 7}}, {}, {'seed': 7}),
    ({'sim_plant': {'seed': 7}}, {'seed': 5}, "sim_plant's seed 7 differs"),
    ({'sim_plant': {'seed': 5}}, {'seed': 5}, {'seed': 5}),
    ({'sim_plant': {'rate': 50.0}}, {}, "sim_plant's rate 50.0 differs from the tracker's 100.0"),
    ({'**': {'measurement': 'encoders'}}, {}, '-p measurement:=encoders'),
    ({'sim_plant': {'rate': 100}}, {}, {'rate': 100.0}),
], ids=['file seed', '/** seed', 'both seeds', 'same seeds', 'file rate', 'file measurement',
        'same rate'])
def test_a_robot_file_value_the_tracker_sets_holds_or_is_refused_never_dropped(file, given,
                                                                               outcome):
    """Issue 36: the tracker's seed silently overrode the params file's sim_plant seed."""
    from wmr_control.cli.pipeline import Pipeline
    values = {'params_file': 'robot.yaml', 'backend': 'sim', 'rate': 100.0,
              'real_time_factor': 0.0, 'measurement': 'truth', 'seed': 0, **given}
    own = {name: values[name] for name in ('rate', 'real_time_factor', 'measurement', 'seed')}
    pipeline = Pipeline(None, values, file, given=given)
    if isinstance(outcome, str):
        with pytest.raises(InvalidParameterError) as refused:
            pipeline.file_or_tracker('sim_plant', own)
        assert outcome in str(refused.value) and 'robot.yaml' in str(refused.value)
    else:
        chosen = pipeline.file_or_tracker('sim_plant', own)
        assert chosen == {**own, **outcome}


def test_a_namespace_proof_section_of_the_tracker_params_file_takes_effect(ros_domain,
                                                                           tmp_path):
    from wmr_control.cli.pipeline import load_params_file
    params = tmp_path / 'sections.yaml'
    params.write_text('/**/kinematic_controller:\n  ros__parameters:\n    k_x: 5.0\n'
                      '/sim_plant:\n  ros__parameters:\n    seed: 3\n'
                      '/**:\n  ros__parameters:\n    robot.mass: 9.0\n')
    assert load_params_file(str(params)) == {'kinematic_controller': {'k_x': 5.0},
                                             'sim_plant': {'seed': 3},
                                             '**': {'robot.mass': 9.0}}


def test_a_typo_reaching_a_single_node_is_warned_with_the_closest_name(ros_domain):
    import rclpy
    from rclpy.parameter import Parameter
    from wmr_control.nodes.kinematic_controller import KinematicController
    from wmr_control.ros import params as ros_params
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = KinematicController(context=context, parameter_overrides=[
            Parameter('k_xx', value=1.0), Parameter('unrelated.thing', value=2)])
        assert ros_params.unknown_overrides(node) == [('k_xx', 'k_x'),
                                                      ('unrelated.thing', None)]
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_tracker_writes_a_summary_figure_of_the_run(ros_domain, tmp_path):
    from matplotlib.image import imread
    figure = tmp_path / 'figures' / 'run.png'
    code, _, err = _finish(_start('wmr_control.cli.tracker', 'duration:=5.0', 'config:=c',
                                  'real_time_factor:=0.0', 'settle_time:=1.0',
                                  f'plot:={figure}'), 60.0)
    assert code == 0, err[-2000:]
    pixels = imread(figure)
    assert pixels.shape[1] > 2 * pixels.shape[0]          # three panels side by side
    # Something is drawn in each third (path, error, duties), not a blank canvas.
    third = pixels.shape[1] // 3
    for k in range(3):
        assert pixels[:, k * third:(k + 1) * third, :3].std() > 0.05


@pytest.mark.parametrize('where', ['under_a_file', 'proc'])
def test_tracker_refuses_an_unwritable_plot_path_before_the_run(ros_domain, where):
    # /proc: a folder that says it is writable (root) and takes no new file.
    path = f'{__file__}/run.png' if where == 'under_a_file' else '/proc/run.png'
    code, _, err = _finish(_start('wmr_control.cli.tracker', f'plot:={path}'))
    assert code == 2 and 'plot' in err and 'cannot write there' in err
    assert 'Traceback' not in err and len(err.strip().splitlines()) == 1


def test_tracker_loads_a_params_file(ros_domain, tmp_path):
    params = tmp_path / 'heavy.yaml'
    params.write_text('/**:\n  ros__parameters:\n    robot:\n      mass: 40.0\n'
                      'kinematic_controller:\n  ros__parameters:\n    k_x: 5.0\n')
    out_json = tmp_path / 'heavy.json'
    code, _, err = _finish(_start('wmr_control.cli.tracker', 'duration:=5.0',
                                  'real_time_factor:=0.0', f'params_file:={params}',
                                  'settle_time:=1.0', f'json:={out_json}'), 60.0)
    assert code == 0, err[-2000:]
    default_json = tmp_path / 'default.json'
    _finish(_start('wmr_control.cli.tracker', 'duration:=5.0', 'real_time_factor:=0.0',
                   'settle_time:=1.0', f'json:={default_json}'), 60.0)
    heavy = json.loads(out_json.read_text())['metrics']
    default = json.loads(default_json.read_text())['metrics']
    # The heavier model commands more torque (what the motors deliver saturates alike).
    assert heavy['commanded_peak_torque_Nm'] > 1.1 * default['commanded_peak_torque_Nm']


def test_a_robot_that_never_answers_ends_the_run_with_a_reason(ros_domain):
    code, _, err = _finish(_start('wmr_control.cli.tracker', 'backend:=serial',
                                  'port:=/nonexistent/tty', 'duration:=1.0',
                                  'start_delay:=0.5'), 30.0)
    assert code == 1
    assert 'did not follow the run' in err and '/nonexistent/tty' in err


def test_two_namespaced_simulated_robots_on_one_domain_run_as_each_would_alone(
        ros_domain, tmp_path):
    """Each tracker's sim_plant is its robot's clock: `clock` in its namespace, not /clock."""
    def tracker(name, namespace=None):
        arguments = [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args',
                     '-p', 'duration:=6.0', '-p', 'real_time_factor:=0.0', '-p',
                     'settle_time:=2.0', '-p', f'json:={tmp_path / name}.json']
        if namespace:
            arguments += ['-r', f'__ns:=/{namespace}', '-p', f'frame_prefix:={namespace}/']
        return subprocess.Popen(arguments, cwd=REPO, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    code, _, err = _finish(tracker('alone'), 120.0)
    assert code == 0, err[-2000:]
    both = [tracker('robot1', 'robot1'), tracker('robot2', 'robot2')]
    for process in both:
        code, _, err = _finish(process, 180.0)
        assert code == 0, err[-2000:]
        assert 'no odometry' not in err and 'no cmd_vel' not in err, err[-2000:]
    alone = json.loads((tmp_path / 'alone.json').read_text())['metrics']
    for name in ('robot1', 'robot2'):
        assert json.loads((tmp_path / f'{name}.json').read_text())['metrics'] == alone, name


def test_a_simulated_robot_whose_encoder_dies_mid_run_stops_and_says_which(
        ros_domain, tmp_path):
    """sim_plant's supervisor, as serial_bridge's, under the tracker on encoder odometry.

    The figure-eight, the left encoder dead from 3 s: the run ends there (exit 1), the
    robot went at most 5 cm after the onset, and the log names the wheel and the fault.
    """
    from wmr_control.cli.analyze import read_run
    params = tmp_path / 'miswired.yaml'
    params.write_text('sim_plant:\n  ros__parameters:\n'
                      '    fault:\n      kind: encoder_dead\n      wheel: left\n'
                      '      from: 3.0\n')
    bag = tmp_path / 'run'
    code, _, err = _finish(_start('wmr_control.cli.tracker', 'duration:=5.0',
                                  'real_time_factor:=0.0', f'params_file:={params}',
                                  'trajectory:=figure8', 'measurement:=encoders',
                                  f'record:={bag}'), 90.0)
    assert code == 1, err[-2000:]
    assert 'motors stopped: left wheel: no_counts' in err
    assert 'tracker: error: the motors were stopped: left wheel: no_counts' in err
    truth = read_run(bag).truth
    times = sorted(truth)
    onset = next(t for t in times if t >= 3_000_000_000)
    after = [truth[t] for t in times if t >= onset]
    assert times[-1] < onset + 1_000_000_000              # it ended at the fault
    moved = max(math.hypot(x - after[0][0], y - after[0][1]) for x, y, *_ in after)
    assert moved <= 0.05
