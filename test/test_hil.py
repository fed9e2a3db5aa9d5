"""Hardware in the loop without hardware.

The serial bridge and the tracker against the real firmware, running in simavr under the
project's harness.
"""

import json
import subprocess
import sys
import time

from nav_msgs.msg import Odometry
import pytest
from rclpy.parameter import Parameter
import serial
from std_msgs.msg import Float64MultiArray

from firmware_helpers import build, Harness, REPO
from ros_helpers import Collector, RosHarness
from wmr_control import protocol
from wmr_control.serial_bridge import SerialBridge


@pytest.fixture(scope='module', autouse=True)
def firmware():
    build()


def test_tracker_drives_the_firmware_along_a_trajectory_and_converges(tmp_path, ros_domain):
    harness = Harness(tmp_path / 'link').start()
    report = tmp_path / 'hil.json'
    try:
        result = subprocess.run(
            [sys.executable, '-m', 'wmr_control.tracker', '--ros-args', '-p', 'backend:=serial',
             '-p', f'port:={harness.link}', '-p', 'trajectory:=figure8', '-p', 'duration:=12.0',
             '-p', 'settle_time:=4.0', '-p', f'json:={report}'], cwd=REPO, capture_output=True,
            text=True, timeout=120)
    finally:
        harness.stop()
    assert result.returncode == 0, result.stderr[-3000:]
    metrics = json.loads(report.read_text())['metrics']
    assert metrics['convergence_time_s'] is not None and metrics['convergence_time_s'] < 3.0
    assert metrics['max_position_error_m'] < 0.02
    assert json.loads(report.read_text())['config']['samples'] > 1000  # 100 Hz telemetry


def _bridge(ros, link):
    return ros.add(SerialBridge(context=ros.context, parameter_overrides=[
        Parameter('port', value=str(link)), Parameter('reconnect_period', value=0.2),
        Parameter('link_timeout', value=0.3)]))


def test_bridge_reconnects_after_the_board_goes_away_and_comes_back(tmp_path, ros_domain):
    harness = Harness(tmp_path / 'link').start()
    ros = RosHarness(ros_domain)
    try:
        bridge = _bridge(ros, harness.link)
        odometry = Collector(ros.node('watch'), Odometry, 'odom', 1000)
        assert ros.spin_until(lambda: bridge.link.connected and len(odometry) > 20, 20.0)
        harness.kill()
        assert ros.spin_until(lambda: not bridge.link.connected, 5.0)
        count = len(odometry)
        ros.spin_for(0.3)
        assert len(odometry) == count          # the graph is alive, no stale odometry
        harness.start()
        assert ros.spin_until(lambda: bridge.link.connected and len(odometry) > count + 20,
                              20.0)
        assert bridge.link.connections == 2
        assert bridge.link.decoder.errors >= 0
    finally:
        ros.close()
        harness.stop()


def test_bridge_drives_the_wheels_and_stops_them_on_shutdown(tmp_path, ros_domain):
    harness = Harness(tmp_path / 'link').start()
    ros = RosHarness(ros_domain)
    try:
        bridge = _bridge(ros, harness.link)
        driver = ros.node('driver')
        duty = driver.create_publisher(Float64MultiArray, 'wheel_duty', 10)
        odometry = Collector(driver, Odometry, 'odom', 1000)
        assert ros.spin_until(lambda: bridge.link.connected and len(odometry) > 5, 20.0)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:      # forward, under the firmware's watchdog
            duty.publish(Float64MultiArray(data=[0.5, 0.5]))
            ros.spin_for(0.02)
        duty.publish(Float64MultiArray(data=[float('nan'), 0.5]))  # refused, not sent
        ros.spin_for(0.05)
        assert odometry.last.twist.twist.linear.x > 0.2
        assert odometry.last.pose.pose.position.x > 0.1
        bridge.stop()
        port = serial.Serial(str(harness.link), 115200, timeout=0.01)
        decoder = protocol.FrameDecoder()
        records = []
        deadline = time.monotonic() + 0.1
        while time.monotonic() < deadline:
            records += [r for r in decoder.feed(port.read(256))
                        if isinstance(r, protocol.Telemetry)]
        port.close()
        assert records and (records[-1].left_duty, records[-1].right_duty) == (0, 0)
    finally:
        ros.close()
        harness.stop()
