"""Recording: what the bag holds, who can read it, and what survives faults."""

import json
import math
import os
from pathlib import Path
import resource
import signal
import subprocess
import sys
import time

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
from std_msgs.msg import Float64MultiArray
import yaml

import layout_helpers
from ros_helpers import Collector, RosHarness
from wmr_control.cli import analyze
from wmr_control.errors import RecordingError
from wmr_control.io.bag import (BagWriter, read_summary, recover, ros2msg_definition,
                                STRING_TYPE_HASH, TF_TEXT, TF_TYPE, TF_TYPE_HASH)
from wmr_control.nodes.recorder import (DERIVED_TOPICS, message_class, PIPELINE_TOPICS,
                                        type_hash_text)

REPO = Path(__file__).resolve().parents[1]
PIPELINE_TYPES = {'/' + name.lstrip('/'): kind for name, kind in PIPELINE_TOPICS.items()}
PIPELINE_TYPES.update(DERIVED_TOPICS)       # /tf and /robot_description, the recorder's own


def _run(module, *params, timeout=120, **kwargs):
    arguments = [sys.executable, '-m', module, '--ros-args']
    for param in params:
        arguments += ['-p', param]
    return subprocess.run(arguments, cwd=REPO, capture_output=True, text=True, timeout=timeout,
                          **kwargs)


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """Record a 10 s figure-eight with the tracker; give the bag and what it printed."""
    folder = tmp_path_factory.mktemp('recorded')
    bag, report = folder / 'run', folder / 'run.json'
    domain = str(1 + (os.getpid() * 37 + 150) % 200)
    result = _run('wmr_control.cli.tracker', 'duration:=10.0', 'real_time_factor:=0.0',
                  'settle_time:=5.0', f'record:={bag}', f'json:={report}',
                  env=dict(os.environ, ROS_DOMAIN_ID=domain))
    assert result.returncode == 0, result.stderr[-3000:]
    return bag, json.loads(report.read_text())


def test_bag_is_a_complete_indexed_compressed_mcap_with_ros2msg_schemas(recorded):
    bag, _ = recorded
    with open(next(bag.glob('*.mcap')), 'rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert reader.get_header().profile == 'ros2'
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {'zstd'}
    topics = {channel.topic: channel for channel in summary.channels.values()}
    assert set(topics) == set(PIPELINE_TYPES)
    for channel in topics.values():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == 'cdr' and schema.encoding == 'ros2msg'
        text = TF_TEXT if schema.name == TF_TYPE else None     # tf2_msgs is not installed
        assert schema.data.decode() == ros2msg_definition(schema.name, text=text)
        assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
        profiles = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        # Infinite durations as rosbag2 writes them (rclcpp's INT64_MAX ns), not INT32_MAX.
        for profile in profiles:
            for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
                assert profile[key] == {'sec': 9223372036, 'nsec': 854775807}, key
    odometry = summary.schemas[topics['/odom'].schema_id].data.decode()
    assert '\n' + '=' * 80 + '\nMSG: geometry_msgs/msg/Point\n' in odometry


def test_type_hashes_are_the_ones_rclpy_reports(recorded, ros_domain):
    bag, _ = recorded
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    harness = RosHarness(ros_domain)
    try:
        node = harness.node('hash_probe')
        for entry in info['topics_with_message_count']:
            topic = entry['topic_metadata']
            assert entry['message_count'] > 0, topic['name']
            if topic['type'] == TF_TYPE:
                continue      # not installable here: checked against rosbags' computation
            publisher = node.create_publisher(message_class(topic['type']),
                                              '/probe' + topic['name'], 1)
            reported = node.get_publishers_info_by_topic('/probe' + topic['name'])[0]
            assert topic['type_description_hash'] == type_hash_text(reported.topic_type_hash)
            node.destroy_publisher(publisher)
    finally:
        harness.close()


def test_the_carried_type_hashes_are_what_rosbags_computes_for_jazzy(recorded):
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    assert store.hash_rihs01(TF_TYPE) == TF_TYPE_HASH
    assert store.hash_rihs01('std_msgs/msg/String') == STRING_TYPE_HASH
    # rosbags' computation is rclpy's for every type both have (the bag's hashes are rclpy's).
    bag, _ = recorded
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    for entry in info['topics_with_message_count']:
        topic = entry['topic_metadata']
        assert store.hash_rihs01(topic['type']) == topic['type_description_hash'], topic['type']


def test_the_recorded_tf_is_the_odometry_pose_at_the_same_stamps(recorded):
    """/tf (tf2_msgs/TFMessage, odom -> base_link) decodes, with mcap_ros2 and rosbags alike."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    from wmr_control.ros.convert import quaternion_to_yaw
    bag, _ = recorded
    odometry, transforms = {}, {}
    angles, turns = {}, {}         # the wheels: joint_states' angles, their transforms'
    with open(next(bag.glob('*.mcap')), 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(
                topics=['/odom', '/tf', '/joint_states']):
            if channel.topic == '/odom':
                pose = msg.pose.pose
                odometry[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = (
                    msg.header.frame_id, msg.child_frame_id, pose.position.x, pose.position.y,
                    quaternion_to_yaw(pose.orientation))
            elif channel.topic == '/joint_states':
                for name, angle in zip(msg.name, msg.position):
                    side = name.replace('_joint', '')
                    angles[(msg.header.stamp.sec, msg.header.stamp.nanosec, side)] = angle
            else:
                (transform,) = msg.transforms
                moved = transform.transform
                stamp = (transform.header.stamp.sec, transform.header.stamp.nanosec)
                if transform.child_frame_id.startswith('base_link_'):
                    # A wheel, as robot_state_publisher would give it: at +-L, r up, turned
                    # about y by its angle.
                    side = transform.child_frame_id[len('base_link_'):]
                    assert transform.header.frame_id == 'base_link'
                    assert (moved.translation.y, moved.translation.z) == (
                        0.5 if side == 'left_wheel' else -0.5, 0.05)
                    assert moved.rotation.x == moved.rotation.z == 0.0
                    turns[stamp + (side,)] = 2.0 * math.atan2(moved.rotation.y,
                                                              moved.rotation.w)
                    continue
                transforms[stamp] = (
                    transform.header.frame_id, transform.child_frame_id, moved.translation.x,
                    moved.translation.y, quaternion_to_yaw(moved.rotation))
    assert len(transforms) > 900 and transforms == odometry
    assert len(turns) > 1800 and set(turns) <= set(angles)
    for key, turned in turns.items():
        assert math.remainder(turned - angles[key], 2.0 * math.pi) == pytest.approx(0.0,
                                                                                    abs=1e-9)
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        connections = [c for c in reader.connections if c.topic == '/tf']
        assert connections[0].msgtype == TF_TYPE
        through_rosbags = {}
        for _, _, raw in reader.messages(connections=connections):
            (transform,) = reader.deserialize(raw, TF_TYPE).transforms
            if transform.child_frame_id != 'base_link':
                continue
            moved = transform.transform
            through_rosbags[(transform.header.stamp.sec, transform.header.stamp.nanosec)] = (
                transform.header.frame_id, transform.child_frame_id, moved.translation.x,
                moved.translation.y, quaternion_to_yaw(moved.rotation))
        assert through_rosbags == odometry
        description = [c for c in reader.connections if c.topic == '/robot_description']
        urdf = reader.deserialize(next(reader.messages(connections=description))[2],
                                  'std_msgs/msg/String').data
    # The robot drawn to the model: 5 cm wheels at +-0.5 m, C 5 cm ahead of P.
    for part in ('<cylinder radius="0.05"', '<origin xyz="0 0.5 0.05"/>',
                 '<origin xyz="0 -0.5 0.05"/>', 'base_link_point_C', '<origin xyz="0.05 0 0.1"/>'):
        assert part in urdf, part


def test_mcap_ros2_decoder_reads_every_message_with_both_times(recorded):
    """A simulated run is logged on the graph's (simulated) time: one time line.

    Each message at its own stamp, so that plots by log time and by header stamp agree;
    wheel_duty, which has no header, at the stamp of the wheel torques published with it.
    """
    bag, _ = recorded
    counts = {}
    torque_stamps, duty_times = set(), []
    with open(next(bag.glob('*.mcap')), 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert message.publish_time == message.log_time
            assert type(decoded).__name__ == PIPELINE_TYPES[channel.topic].split('/')[-1]
            stamp = getattr(decoded, 'header', None) or getattr(decoded, 'clock', None)
            stamp = getattr(stamp, 'stamp', stamp)
            if channel.topic == '/tf':
                stamp = decoded.transforms[0].header.stamp
            if stamp is not None:
                assert message.log_time == stamp.sec * 10**9 + stamp.nanosec, channel.topic
            if channel.topic == '/wheel_torque':
                torque_stamps.add(message.log_time)
            elif channel.topic == '/wheel_duty':
                duty_times.append(message.log_time)
    assert counts == read_summary(bag)
    assert counts['/tracking_error'] >= 1001
    assert duty_times == sorted(duty_times) and set(duty_times) <= torque_stamps


def test_the_bag_carries_rosbag2s_metadata_record_as_rosbag2_jazzy_writes_it(recorded):
    """Its MCAP storage: serialized_metadata alone, the bare BagMetadata, at open and close.

    read_metadata decodes each record named rosbag2 in turn (the last one stands) and reads
    version etc. at the map's root: a root key would leave a lone .mcap unreadable.
    """
    bag, _ = recorded
    with open(next(bag.glob('*.mcap')), 'rb') as stream:
        records = [record for record in make_reader(stream).iter_metadata()
                   if record.name == 'rosbag2']
    assert len(records) == 2                          # at open, and at close
    assert all(set(record.metadata) == {'serialized_metadata'} for record in records)
    at_open, at_close = (yaml.safe_load(record.metadata['serialized_metadata'])
                         for record in records)
    assert at_open['version'] == 9 and at_open['message_count'] == 0
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert at_close == info and at_close['ros_distro'] == 'jazzy'
    assert at_close['message_count'] == sum(read_summary(bag).values())


def _bag_with_errors(path: Path, run_record: bool) -> BagWriter:
    """Start a bag of five /tracking_error messages, with the run record or not; not closed."""
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.serialization import serialize_message
    writer = BagWriter(path)
    topic = writer.add_topic('/tracking_error', 'geometry_msgs/msg/Vector3Stamped', '', [])
    for k in range(5):
        message = Vector3Stamped()
        message.header.stamp.nanosec = k * 10_000_000
        message.vector.x = 0.001 * k
        writer.write(topic, serialize_message(message), k * 10_000_000, k * 10_000_000)
    if run_record:
        writer.add_run_metadata({'duration_s': json.dumps(0.02), 'backend': json.dumps('sim')})
    writer.flush()
    return writer


def test_a_recovered_bag_keeps_the_run_record_and_analyze_says_when_one_has_none(
        tmp_path, capsys):
    writer = _bag_with_errors(tmp_path / 'cut', run_record=True)   # killed: never closed
    with pytest.raises(RecordingError, match='no summary'):
        read_summary(tmp_path / 'cut')
    recover(tmp_path / 'cut', tmp_path / 'recovered')
    with open(next((tmp_path / 'recovered').glob('*.mcap')), 'rb') as stream:
        runs = [record.metadata for record in make_reader(stream).iter_metadata()
                if record.name == 'wmr_control.run']
    assert runs == [{'duration_s': '0.02', 'backend': '"sim"'}]
    assert analyze.main([str(tmp_path / 'recovered')]) == 0
    assert 'no wmr_control.run record' not in capsys.readouterr().err
    assert analyze.read_run(tmp_path / 'recovered').run['duration_s'] == 0.02
    writer.close()
    _bag_with_errors(tmp_path / 'bare', run_record=False).close()
    assert analyze.main([str(tmp_path / 'bare')]) == 0
    assert 'has no wmr_control.run record' in capsys.readouterr().err


@pytest.mark.parametrize('where, named', [
    ('existing', 'exists already'),      # a folder of that name is there
    ('under_a_file', 'cannot create the bag'),   # its parent is a file: nothing goes there
])
def test_bag_recover_names_a_destination_it_cannot_write(tmp_path, where, named):
    from rclpy.serialization import serialize_message
    source = tmp_path / 'source'
    writer = BagWriter(source)
    topic = writer.add_topic('/wheel_duty', 'std_msgs/msg/Float64MultiArray', '', [])
    writer.write(topic, serialize_message(Float64MultiArray(data=[0.1, 0.2])), 1, 1)
    writer.close()
    if where == 'existing':
        destination = tmp_path / 'recovered'
        destination.mkdir()
    else:
        (tmp_path / 'a_file').write_text('')
        destination = tmp_path / 'a_file' / 'recovered'
    result = subprocess.run([sys.executable, '-c', 'import sys; from wmr_control.io.bag import '
                             'recover_main; sys.exit(recover_main())', str(source),
                             str(destination)], cwd=REPO, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2
    assert named in result.stderr and 'no message could be read' not in result.stderr


def test_rosbags_anyreader_reads_it_with_types_checked(recorded):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    bag, _ = recorded
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert {c.topic for c in reader.connections} == set(read_summary(bag))
        errors = [c for c in reader.connections if c.topic == '/tracking_error']
        values = [reader.deserialize(raw, c.msgtype).vector.y
                  for c, _, raw in reader.messages(connections=errors)]
        odometry = [c for c in reader.connections if c.topic == '/odom']
        first = next(reader.messages(connections=odometry))
        assert reader.deserialize(first[2], first[0].msgtype).child_frame_id == 'base_link'
        for connection in reader.connections:     # every topic decodes, hashes checked
            assert connection.digest.startswith('RIHS01_') if hasattr(connection, 'digest') \
                else True
            raw = next(reader.messages(connections=[connection]))[2]
            reader.deserialize(raw, connection.msgtype)
    assert len(values) >= 1001 and abs(values[0] + 0.2) < 1e-6  # the robot starts 0.2 m off


def test_analyze_agrees_with_what_the_tracker_printed(recorded, tmp_path, capsys):
    bag, report = recorded
    assert analyze.main([str(bag), '--out', str(tmp_path / 'analysis')]) == 0
    from_bag = json.loads((tmp_path / 'analysis' / 'metrics.json').read_text())
    metrics = next(iter(from_bag.values()))['metrics']
    for key, value in report['metrics'].items():
        if value is None or isinstance(value, (bool, list)):     # list: saturated spans
            assert metrics[key] == value, key
        else:
            assert metrics[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key
    for name in ('path.png', 'errors.png', 'velocities.png', 'torques.png', 'report.md'):
        assert (tmp_path / 'analysis' / name).is_file()
    assert 'rms_position_error_m' in capsys.readouterr().out


def test_analyze_compares_several_bags_side_by_side(recorded, capsys):
    bag, _ = recorded
    assert analyze.main([str(bag), str(bag)]) == 0
    header = capsys.readouterr().out.splitlines()[0]
    assert header.count('run') == 2


def test_killed_recorder_loses_at_most_a_second_and_can_be_recovered(tmp_path, ros_domain):
    bag = tmp_path / 'killed'
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'wmr_control.nodes.recorder', '--ros-args', '-p', f'bag:={bag}'],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    tracker = subprocess.Popen(
        [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args', '-p',
         'trajectory:=square', '-p', 'real_time_factor:=1.0'], cwd=REPO,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        harness = RosHarness(ros_domain)
        duty = Collector(harness.node('watch'), Float64MultiArray, 'wheel_duty', 1000)
        assert harness.spin_until(lambda: len(duty) > 300, timeout_s=60.0)
        harness.close()

        def recorded_bytes():
            files = list(bag.glob('*.mcap'))
            return files[0].stat().st_size if files else 0
        # The recorder may have joined later than the observer: wait until it has flushed a
        # few chunks of data (bounded), then pull the plug.
        deadline = time.monotonic() + 30.0
        while recorded_bytes() < 100_000 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert recorded_bytes() >= 100_000, 'the recorder wrote nothing in 30 s'
        killed_at_ns = time.time_ns()
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(timeout=10)
    finally:
        tracker.send_signal(signal.SIGINT)
        tracker.communicate(timeout=30)
        if recorder.poll() is None:
            recorder.kill()
    with pytest.raises(RecordingError, match='no summary'):
        read_summary(bag)
    counts = recover(bag, tmp_path / 'recovered')
    assert counts['/odom'] > 100
    with open(next((tmp_path / 'recovered').glob('*.mcap')), 'rb') as stream:
        last_ns = max(message.log_time for _, _, message in make_reader(stream).iter_messages())
    assert killed_at_ns - last_ns < 1_000_000_000
    assert read_summary(tmp_path / 'recovered') == counts
    assert (tmp_path / 'recovered' / 'metadata.yaml').is_file()


def test_sigint_ends_a_standalone_recording_with_a_complete_file(tmp_path, ros_domain):
    bag = tmp_path / 'interrupted'
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'wmr_control.nodes.recorder', '--ros-args', '-p', f'bag:={bag}',
         '-p', 'topics:=[wheel_duty]'], cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    harness = RosHarness(ros_domain)
    try:
        node = harness.node('duty_source')
        publisher = node.create_publisher(Float64MultiArray, 'wheel_duty', 100)
        assert harness.spin_until(lambda: publisher.get_subscription_count() > 0, 30.0)
        for _ in range(50):
            publisher.publish(Float64MultiArray(data=[0.1, 0.2]))
        harness.spin_for(0.5)
        recorder.send_signal(signal.SIGINT)
        _, err = recorder.communicate(timeout=30)
    finally:
        harness.close()
    assert recorder.returncode == 0, err[-2000:]
    assert read_summary(bag) == {'/wheel_duty': 50}


@pytest.mark.parametrize('setup, message', [
    (lambda tmp: '/proc/no_such_place/bag', 'cannot create the bag'),
    (lambda tmp: str(tmp), 'exists already'),
])
def test_an_unwritable_bag_is_an_error_at_start(tmp_path, ros_domain, setup, message):
    result = _run('wmr_control.cli.tracker', 'duration:=2.0', 'real_time_factor:=0.0',
                  f'record:={setup(tmp_path)}')
    assert result.returncode == 2 and message in result.stderr
    result = _run('wmr_control.nodes.recorder', f'bag:={setup(tmp_path)}')
    assert result.returncode == 2 and message in result.stderr


def test_a_full_disk_stops_the_robot_and_says_so(tmp_path, ros_domain):
    """Past the file-size limit writes fail like on a full disk (Python ignores SIGXFSZ)."""
    def limit_file_size():
        resource.setrlimit(resource.RLIMIT_FSIZE, (400_000, 400_000))
    harness = RosHarness(ros_domain)
    duty = Collector(harness.node('watch'), Float64MultiArray, 'wheel_duty', 1000)
    tracker = subprocess.Popen(
        [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args', '-p', 'duration:=120.0',
         '-p', 'real_time_factor:=1.0', '-p', f'record:={tmp_path / "full"}'], cwd=REPO,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=limit_file_size,
        env=dict(os.environ, ROS_LOG_DIR=str(tmp_path / 'log')))
    try:
        assert harness.spin_until(lambda: tracker.poll() is not None, timeout_s=120.0)
        harness.spin_for(0.3)
        _, err = tracker.communicate(timeout=10)
    finally:
        if tracker.poll() is None:
            tracker.kill()
        harness.close()
    assert tracker.returncode == 1, err[-2000:]
    assert 'File too large' in err and 'recording stops here' in err
    assert 'zero torque was commanded' in err
    assert len(duty) > 100 and list(duty.last.data) == [0.0, 0.0]


def test_bag_writer_refuses_unknown_types(tmp_path):
    writer = BagWriter(tmp_path / 'bag')
    with pytest.raises(RecordingError, match='no definition of my_msgs/msg/Thing'):
        writer.add_topic('/thing', 'my_msgs/msg/Thing', '', [])
    writer.close()


def test_unknown_message_types_are_refused_by_name():
    with pytest.raises(RecordingError, match='my_msgs/msg/Thing is not installed'):
        message_class('my_msgs/msg/Thing')


def test_foxglove_layout_shows_only_what_the_pipeline_publishes():
    layout = layout_helpers.load()
    panels = set()

    def walk(node):
        if isinstance(node, str):
            panels.add(node)
        else:
            walk(node['first'])
            walk(node['second'])
    walk(layout['layout'])
    assert panels == set(layout['configById'])
    # Every panel is of a type the app has (and the foxglove-sdk's layout model names).
    import foxglove.layouts
    for panel_id, kind in layout_helpers.panel_types(layout).items():
        assert kind in layout_helpers.APP_PANEL_TYPES, f'{panel_id}: no such panel in the app'
        assert hasattr(foxglove.layouts, layout_helpers.APP_PANEL_TYPES[kind])
    # What bags hold (the pipeline's topics, /tf, /robot_description) or the viewer serves.
    from wmr_control.nodes.viewer import VIEWER_TOPICS
    published = set(PIPELINE_TYPES) | set(VIEWER_TOPICS)
    referenced = set()
    for config in layout['configById'].values():
        for path in config.get('paths', []):
            referenced.add(path['value'].split('.')[0])
        referenced.update(config.get('topics', {}))
        referenced.update(layer['topic'] for layer in config.get('layers', {}).values()
                          if 'topic' in layer)
        if 'topicToRender' in config:
            referenced.add(config['topicToRender'])
    assert referenced and referenced <= published
    # The robot in the 3D panel: the bag's URDF, the live view's scene.
    assert {'/robot_description', '/robot', '/paths'} <= referenced
    # What the issue asks to see: path vs reference, errors, velocities, torques, duty.
    for topic in ('/reference_path', '/tracking_error', '/cmd_vel', '/odom', '/wheel_torque',
                  '/wheel_telemetry', '/diagnostics'):
        assert topic in referenced


def test_an_x_y_plot_pairs_each_point_within_one_message_in_foxglove_and_lichtblick():
    """A custom x axis pairs points by index with xAxisPath (Lichtblick ignores a series' own).

    So each such panel plots the fields of one topic only: paired within one message, the
    same points in both apps (the robot's y against the reference's x was not).
    """
    layout = layout_helpers.load()
    custom = {panel_id: config for panel_id, config in layout['configById'].items()
              if config.get('xAxisVal') == 'custom'}
    assert len(custom) == 2
    plotted = set()
    for panel_id, config in custom.items():
        x_topic = config['xAxisPath']['value'].split('.')[0]
        for path in config['paths']:
            assert 'xValuePath' not in path, panel_id
            assert path['value'].split('.')[0] == x_topic, panel_id
        plotted.add(x_topic)
    assert plotted == {'/odom', '/reference'}


def test_every_plot_of_the_layout_finds_its_field_and_its_stamp_in_a_bag(recorded):
    """As the app plays the bag: each series' field is there, and the time it plots by."""
    bag, _ = recorded
    wanted = {topic for _, topic, _, _ in layout_helpers.series(layout_helpers.load())}
    latest = {}
    with open(next(bag.glob('*.mcap')), 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=wanted):
            latest[channel.topic] = decoded
    for panel_id, topic, fields, method in layout_helpers.series(layout_helpers.load()):
        assert topic in latest, f'{panel_id}: the bag has no {topic}'
        assert isinstance(layout_helpers.resolve(latest[topic], fields), float), \
            f'{panel_id}: {topic} has no field {fields}'
        assert method in layout_helpers.TIMESTAMP_METHODS
        if method == 'headerStamp':
            # The app decodes builtin_interfaces/Time into its {sec, nsec}.
            stamp = latest[topic].header.stamp
            assert stamp.sec > 0 or stamp.nanosec > 0, f'{panel_id}: {topic} is not stamped'
