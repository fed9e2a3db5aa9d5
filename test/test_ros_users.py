"""Where ROS users connect: /tf and the robot description, planners, teleop, several robots.

In-process nodes over real DDS, each test in a context and domain of its own, bounded waits.
Each test plays the consumer as it really behaves: a tf listener reading /tf, a planner
publishing with default QoS, teleop sending unstamped Twist.
"""

import math
import xml.etree.ElementTree as ElementTree

from nav_msgs.msg import Odometry
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from tf2_msgs.msg import TFMessage

from ros_helpers import Collector, RosHarness
from wmr_control.ros_convert import stamp_to_ns
from wmr_sim.sim_plant import SimPlant


@pytest.fixture
def ros(ros_domain):
    harness = RosHarness(ros_domain)
    yield harness
    harness.close()


def free_running_plant(ros, *extra):
    """A sim_plant stepping on its own (no lockstep), five times real time."""
    return ros.add(SimPlant(context=ros.context, parameter_overrides=[
        Parameter('lockstep', value=False), Parameter('real_time_factor', value=5.0),
        Parameter('start.x', value=1.0), Parameter('start.theta', value=0.5),
        Parameter('cmd_timeout', value=60.0), *extra]))


def test_sim_plant_puts_the_odometry_on_tf_at_its_stamp_with_the_frame_prefix(ros):
    free_running_plant(ros, Parameter('frame_prefix', value='robot1/'))
    listener = ros.node('tf_listener')
    transforms = Collector(listener, TFMessage, '/tf', QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE))
    odometry = Collector(listener, Odometry, 'odom', 100)
    duty = listener.create_publisher(Float64MultiArray, 'wheel_duty', 10)
    assert ros.spin_until(lambda: len(odometry) > 2)
    duty.publish(Float64MultiArray(data=[0.3, 0.5]))       # it turns: x, y and yaw change
    assert ros.spin_until(lambda: len(odometry) > 60 and len(transforms) > 60, 20.0)
    by_stamp = {}
    for message in transforms.messages:
        for transform in message.transforms:
            by_stamp[stamp_to_ns(transform.header.stamp)] = transform
    matched = 0
    for odom in odometry.messages:
        transform = by_stamp.get(stamp_to_ns(odom.header.stamp))
        if transform is None:
            continue
        matched += 1
        assert transform.header.frame_id == 'robot1/odom' == odom.header.frame_id
        assert transform.child_frame_id == 'robot1/base_link' == odom.child_frame_id
        pose = odom.pose.pose
        assert (transform.transform.translation.x, transform.transform.translation.y) == \
            (pose.position.x, pose.position.y)
        assert transform.transform.rotation == pose.orientation
    assert matched >= 0.9 * len(odometry)
    last = odometry.last.pose.pose
    assert math.hypot(last.position.x - 1.0, last.position.y) > 0.01    # it moved


def test_enable_odom_tf_false_leaves_tf_alone(ros):
    free_running_plant(ros, Parameter('enable_odom_tf', value=False))
    listener = ros.node('tf_listener')
    transforms = Collector(listener, TFMessage, '/tf', 100)
    odometry = Collector(listener, Odometry, 'odom', 100)
    assert ros.spin_until(lambda: len(odometry) > 20, 20.0)
    assert len(transforms) == 0


def test_the_robot_description_is_latched_and_names_the_joints_of_joint_states(ros):
    free_running_plant(ros, Parameter('frame_prefix', value='robot1/'),
                       Parameter('robot.wheel_radius', value=0.04))
    late = ros.node('late_joiner')
    joints = Collector(late, JointState, 'joint_states', 100)
    assert ros.spin_until(lambda: len(joints) > 5, 20.0)
    # Joins after the one publication, as RViz or robot_state_publisher may.
    description = Collector(late, String, 'robot_description', QoSProfile(
        depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
        reliability=ReliabilityPolicy.RELIABLE))
    assert ros.spin_until(lambda: len(description) == 1, 10.0)
    robot = ElementTree.fromstring(description.last.data)
    links = {link.get('name') for link in robot.iter('link')}
    assert 'robot1/base_link' in links
    joint_names = {joint.get('name') for joint in robot.iter('joint')}
    assert set(joints.last.name) <= joint_names
    wheels = [joint for joint in robot.iter('joint') if joint.get('name') in joints.last.name]
    for joint in wheels:
        assert joint.find('parent').get('link') == 'robot1/base_link'
        child = joint.find('child').get('link')
        cylinder = next(link for link in robot.iter('link') if link.get('name') == child) \
            .find('visual/geometry/cylinder')
        assert float(cylinder.get('radius')) == 0.04
