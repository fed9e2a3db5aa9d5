"""pose_listener: where an external pose source (motion capture, a localizer) puts the robot.

Not an executable of its own: ``calibrate --odometry --external-pose TOPIC`` takes each
UMBmark run's start and end from it instead of a tape measure. The topic carries
geometry_msgs/PoseStamped, PoseWithCovarianceStamped or nav_msgs/Odometry, whichever its
publishers use (ros/runtime.FollowingSubscription, as kinematic_controller's
``external_pose``). ``ExternalPoses`` is what calibrate holds: its own context, this node
and an executor, spun only while a pose is wanted.
"""

import math
import time
from typing import Optional

from rclpy.node import Node

from wmr_control.core.robot import Pose
from wmr_control.errors import MeasurementError
from wmr_control.ros.convert import external_pose, POSE_TYPES
from wmr_control.ros.runtime import FollowingSubscription, init_context, make_executor


class PoseListener(Node):
    """Keeps the newest pose heard on ``topic`` and counts the poses heard."""

    def __init__(self, topic: str, **kwargs):
        super().__init__('calibrate_pose_listener', **kwargs)
        self.newest: Optional[Pose] = None
        self.heard = 0
        self.refused = 0
        self.subscription = FollowingSubscription(self, topic, POSE_TYPES, self.pose_callback,
                                                  1)

    def pose_callback(self, msg) -> None:
        """Keep the pose (one that is not finite is counted and dropped)."""
        pose = external_pose(msg)
        if not all(math.isfinite(value) for value in pose):
            self.refused += 1
            return
        self.newest = pose
        self.heard += 1


class ExternalPoses:
    """A pose source read on demand: ``take`` gives a pose heard after a moment of listening.

    ``settle_s``: how long ``take`` listens before it keeps a pose, so that one queued from
    before (the robot still moving, or placed elsewhere) is never given; ``timeout_s``: how
    long it then waits for one.
    """

    def __init__(self, topic: str, settle_s: float = 0.5, timeout_s: float = 5.0,
                 domain_id: Optional[int] = None):
        self.settle_s = settle_s
        self.timeout_s = timeout_s
        self.context = init_context(domain_id=domain_id)
        self.node = PoseListener(topic, context=self.context)
        self.topic = self.node.subscription.topic          # resolved: '/mocap'
        self.executor = make_executor(self.context)
        self.executor.add_node(self.node)

    def take(self, what: str) -> Pose:
        """Listen ``settle_s``, then give the next pose heard; MeasurementError if none comes."""
        self._spin_until(lambda: False, self.settle_s)
        heard = self.node.heard
        if not self._spin_until(lambda: self.node.heard > heard, self.timeout_s):
            raise MeasurementError(
                f'no pose on {self.topic} within {self.timeout_s:g} s for {what} '
                f'({self.node.heard} usable so far, {self.node.refused} not finite): is '
                'the pose source publishing on that topic, in this ROS domain, as PoseStamped, '
                'PoseWithCovarianceStamped or Odometry?')
        return self.node.newest

    def _spin_until(self, done, seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while not done():
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            self.executor.spin_once(timeout_sec=min(left, 0.05))
        return True

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()

    def __enter__(self) -> 'ExternalPoses':
        return self

    def __exit__(self, *exc) -> None:
        self.close()
