"""The live view: a WebSocket client, as the Foxglove app, sees the robot move.

And no client, however it behaves, can hold up the control loop.
"""

import asyncio
import base64
import json
import math
from pathlib import Path
import signal
import socket
import struct
import subprocess
import sys
import threading
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from nav_msgs.msg import Odometry
import pytest
from rclpy.parameter import Parameter
import websockets

from bench import foxglove_client
import layout_helpers
from ros_helpers import Collector, RosHarness
from wmr_control.nodes.viewer import VIEWER_TOPICS

REPO = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def _tracker(*params):
    arguments = [sys.executable, '-m', 'wmr_control.cli.tracker', '--ros-args']
    for param in params:
        arguments += ['-p', param]
    return subprocess.Popen(arguments, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _wait_for_server(port: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection(('127.0.0.1', port), timeout=1.0).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def _decoder(channel):
    """Give a function bytes -> message for an advertised channel, from its own schema."""
    if channel['encoding'] == 'json':
        return lambda data: json.loads(data)
    assert channel['encoding'] == 'protobuf' and channel['schemaEncoding'] == 'protobuf'
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel['schema']))
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    message = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel['schemaName']))
    return message.FromString


async def _watch(port: int, seconds: float, read: bool = True):
    """Connect as Foxglove does, subscribe to every channel; give {topic: [decoded, ...]}."""
    socket_ = await foxglove_client.connect(port)
    async with socket_:
        channels, server = await foxglove_client.subscribe_all(socket_, VIEWER_TOPICS)
        decoders = {channel_id: _decoder(channel) for channel_id, channel in channels.items()}
        received = {channel['topic']: [] for channel in channels.values()}
        received['_server'] = server
        received['_channels'] = {channel['topic']: channel for channel in channels.values()}
        received['_time'] = []      # the server's time messages
        end = time.monotonic() + seconds
        if not read:      # subscribed, and never reads a byte again
            await asyncio.sleep(seconds)
            return received
        while time.monotonic() < end:
            try:
                data = await asyncio.wait_for(socket_.recv(), max(end - time.monotonic(), 0.01))
            except (asyncio.TimeoutError, websockets.ConnectionClosed):   # or the run ended
                break
            if isinstance(data, bytes) and data[0] == 1:     # message data
                subscription, log_time = struct.unpack_from('<IQ', data, 1)
                received[channels[subscription]['topic']].append(
                    (log_time, decoders[subscription](data[13:])))
            elif isinstance(data, bytes) and data[0] == 2:   # time
                received['_time'].append(struct.unpack_from('<Q', data, 1)[0])
    return received


def test_a_foxglove_client_sees_the_robot_move_with_the_odometry(ros_domain):
    port = _free_port()
    ros = RosHarness(ros_domain)
    odometry = Collector(ros.node('odometry_watch'), Odometry, 'odom', 10000)
    tracker = _tracker('trajectory:=figure8', 'duration:=8.0', 'real_time_factor:=1.0',
                       f'viewer:={port}')
    spinning = threading.Event()

    def spin():
        while not spinning.is_set():
            ros.spin_for(0.05)
    spinner = threading.Thread(target=spin)
    spinner.start()
    try:
        received = asyncio.run(_watch(port, 6.0))
    finally:
        spinning.set()
        spinner.join()
        out, err = tracker.communicate(timeout=60)
        ros.close()
    assert tracker.returncode == 0, err[-2000:]
    for topic in VIEWER_TOPICS:
        assert received[topic], f'nothing on {topic}'
    # The scene: the robot drawn to the model, locked to the frame /tf moves (an entity
    # that is not keeps its frame's pose at its timestamp: the start), the paths.
    robot = received['/robot'][-1][1].entities[0]
    assert robot.id == 'robot' and robot.frame_id == 'base_link' and robot.frame_locked
    assert robot.frame_id == received['/tf'][-1][1].transforms[0].child_frame_id
    assert len(robot.cylinders) == 2 and len(robot.spheres) == 2 and len(robot.cubes) == 1
    assert {abs(c.pose.position.y) for c in robot.cylinders} == {0.5}      # half track
    assert robot.cylinders[0].size.x == pytest.approx(0.1)               # wheel diameter
    paths = {entity.id: entity for entity in received['/paths'][-1][1].entities}
    assert len(paths['driven'].lines[0].points) > 10 and paths['reference'].lines[0].points
    # The robot's transform is the odometry's pose at the same stamp.
    poses = {(m.header.stamp.sec, m.header.stamp.nanosec): m.pose.pose
             for m in odometry.messages}
    matched = 0
    for _, message in received['/tf']:
        transform = message.transforms[0]
        assert (transform.parent_frame_id, transform.child_frame_id) == ('odom', 'base_link')
        pose = poses.get((transform.timestamp.seconds, transform.timestamp.nanos))
        if pose is not None:
            matched += 1
            assert (transform.translation.x, transform.translation.y) == (pose.position.x,
                                                                          pose.position.y)
            assert transform.rotation.z == pose.orientation.z
    assert matched > 20
    errors = [message['vector'] for _, message in received['/tracking_error']]
    assert all(math.isfinite(e['x']) and math.isfinite(e['y']) for e in errors)
    statuses = {status['name']: status for status in received['/diagnostics'][-1][1]['status']}
    controller = next(status for name, status in statuses.items()
                      if name.startswith('dynamic_controller'))
    assert 'commands' in {value['key'] for value in controller['values']}
    assert controller['level'] in (0, 1, 2, 3)
    # Named as the ROS messages they mirror (the app picks panels by schema name).
    for topic, channel in received['_channels'].items():
        assert channel['schemaName'] == VIEWER_TOPICS[topic], topic
    # One clock for the whole connection: the graph's, declared and broadcast.
    assert 'time' in received['_server']['capabilities']
    # The time broadcast is the /tf stamps'; the scene is logged at the newest odometry's,
    # at most one `rate` period (20 ms) after the last /tf the client read.
    tf_times = [log_time for log_time, _ in received['/tf']]
    assert len(set(received['_time']) & set(tf_times)) > 10
    # A client that connects as the run starts can hear the first time broadcast before its
    # /tf subscription is in place (time goes to every client): two periods of it at most.
    early = [log_time for log_time in received['_time'] if log_time < min(tf_times)]
    assert len(early) <= 2, early
    for log_time in [t for t in received['_time'] if t not in early] + [
            received[topic][-1][0] for topic in ('/robot', '/paths')]:
        assert min(tf_times) <= log_time <= max(tf_times) + 20_000_000
    # Every plot of the layout fills: its field is in the live message, with its stamp.
    for panel_id, topic, fields, method in layout_helpers.series(layout_helpers.load()):
        message = received[topic][-1][1]
        assert isinstance(layout_helpers.resolve(message, fields), float), (panel_id, fields)
        if method == 'headerStamp':
            assert set(message['header']['stamp']) == {'sec', 'nsec'}, panel_id


def test_a_client_that_never_reads_or_vanishes_does_not_hold_up_the_loop(
        ros_domain, tmp_path):
    """The run ends, and its metrics are exactly those of a run with no viewer at all."""
    port = _free_port()
    with_viewer, without = tmp_path / 'with.json', tmp_path / 'without.json'
    tracker = _tracker('trajectory:=figure8', 'duration:=15.0', 'real_time_factor:=0.0',
                       f'viewer:={port}', f'json:={with_viewer}')

    async def clients():
        stuck = asyncio.ensure_future(_watch(port, 40.0, read=False))
        vanished = await websockets.connect(f'ws://127.0.0.1:{port}',
                                            subprotocols=foxglove_client.SUBPROTOCOLS)
        vanished.transport.abort()          # gone without a close handshake
        await asyncio.sleep(1.0)
        return stuck
    try:
        _wait_for_server(port)
        loop = asyncio.new_event_loop()
        stuck = loop.run_until_complete(clients())
        out, err = tracker.communicate(timeout=120)
        stuck.cancel()
        # Let the cancelled client and its keep-alive wind down before the loop closes.
        loop.run_until_complete(asyncio.gather(stuck, return_exceptions=True))
        loop.run_until_complete(loop.shutdown_asyncgens())
        loop.close()
    finally:
        if tracker.poll() is None:
            tracker.kill()
    assert tracker.returncode == 0, err[-2000:]
    reference = _tracker('trajectory:=figure8', 'duration:=15.0', 'real_time_factor:=0.0',
                         f'json:={without}')
    reference.communicate(timeout=120)
    assert json.loads(with_viewer.read_text())['metrics'] == \
        json.loads(without.read_text())['metrics']


def test_the_viewer_speaks_foxglove_sdk_v1_and_says_so_of_older_clients(ros_domain):
    """foxglove-sdk 0.30.3 (the newest on PyPI) accepts only the foxglove.sdk.v1 subprotocol.

    The protocol is the same under both names; a client that offers only the published
    spec's foxglove.websocket.v1 (Lichtblick before its December 2025 releases,
    @foxglove/ws-protocol clients) is answered HTTP 400, and docs/INTERFACES.md says which
    apps connect. Should a later SDK accept the older name, this test says the docs are due.
    """
    port = _free_port()
    viewer = subprocess.Popen([sys.executable, '-m', 'wmr_control.nodes.viewer', '--ros-args',
                               '-p', f'port:={port}'], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)

    async def offer(subprotocol):
        try:
            async with websockets.connect(f'ws://127.0.0.1:{port}',
                                          subprotocols=[subprotocol]) as socket_:
                return socket_.subprotocol
        except websockets.InvalidStatus as refusal:
            return refusal.response.status_code
    try:
        _wait_for_server(port)
        assert asyncio.run(offer('foxglove.sdk.v1')) == 'foxglove.sdk.v1'
        assert asyncio.run(offer('foxglove.websocket.v1')) == 400
    finally:
        viewer.send_signal(signal.SIGINT)
        viewer.communicate(timeout=30)
    interfaces = (REPO / 'docs' / 'INTERFACES.md').read_text()
    assert 'foxglove.sdk.v1' in interfaces and 'foxglove.websocket.v1' in interfaces


class _Logged:
    """A channel stand-in that keeps each log time."""

    def __init__(self):
        self.times = []

    def log(self, message, log_time=None):
        self.times.append(log_time)


def test_nothing_is_logged_before_the_first_odometry_then_the_scene_at_its_stamp(ros_domain):
    """The latched reference path arrives first: logged at time 0 it sat apart from the run."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMessage
    from std_msgs.msg import Float64MultiArray
    from wmr_control.nodes.viewer import Viewer
    from wmr_control.ros.convert import fill_odometry
    ros = RosHarness(ros_domain)
    try:
        viewer = ros.add(Viewer(context=ros.context, parameter_overrides=[
            Parameter('port', value=_free_port())]))
        channels = {name: _Logged() for name in ('tf_channel', 'robot_channel', 'paths_channel')}
        channels.update({topic: _Logged() for topic in viewer.json_channels})
        for name in ('tf_channel', 'robot_channel', 'paths_channel'):
            setattr(viewer, name, channels[name])
        viewer.json_channels = {topic: channels[topic] for topic in viewer.json_channels}
        path = PathMessage()
        path.poses = [PoseStamped(), PoseStamped()]
        path.poses[1].pose.position.x = 1.0
        viewer.reference_path_callback(path)
        viewer.scene_timer_callback()
        viewer.diagnostics_callback(DiagnosticArray())
        viewer.wheel_duty_callback(Float64MultiArray(data=[0.1, 0.1]))
        assert all(not channel.times for channel in channels.values())
        assert viewer.messages_sent == 0
        viewer.odom_callback(fill_odometry(Odometry(), 7 * 10**9, 'odom', 'base_link',
                                           (0.0, 0.0, 0.0), 0.0, 0.0))
        assert channels['robot_channel'].times == [7 * 10**9]
        assert channels['paths_channel'].times == [7 * 10**9]
        assert channels['tf_channel'].times == [7 * 10**9]
    finally:
        ros.close()
