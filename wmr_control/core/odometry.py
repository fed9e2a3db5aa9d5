"""Odometry from wheel encoder counts, like ros2_controllers' diff_drive_controller Odometry.

Pure: it is fed tick counts and the time step, and keeps the pose of P and the body
velocities estimated from the last tick difference.
"""

import math
from typing import Tuple

from wmr_control.core.robot import Pose, RobotParams, wheels_to_body, wrap_angle
from wmr_control.errors import InvalidParameterError


class EncoderOdometry:
    """Integrate (right, left) encoder counts into a pose of P and body velocities."""

    def __init__(self, robot: RobotParams, counts_per_rev: int,
                 start_pose: Pose = (0.0, 0.0, 0.0)):
        if counts_per_rev <= 0:
            raise InvalidParameterError(
                f'counts_per_rev must be a positive integer, got {counts_per_rev!r}')
        self.robot = robot
        self._rad_per_count = 2.0 * math.pi / counts_per_rev
        self.x, self.y, self.theta = start_pose
        self.v = 0.0
        self.w = 0.0
        self._last_ticks = None

    def reset(self, pose: Pose, ticks: Tuple[int, int]) -> None:
        """Set the pose and take ``ticks`` as the counts there."""
        self.x, self.y, self.theta = pose
        self.v = self.w = 0.0
        self._last_ticks = ticks

    def update(self, ticks: Tuple[int, int], dt_s: float) -> None:
        """Advance with the counts read ``dt_s`` seconds after the previous ones."""
        if self._last_ticks is None:
            self._last_ticks = ticks
            return
        previous, self._last_ticks = self._last_ticks, ticks
        self.advance(ticks[0] - previous[0], ticks[1] - previous[1], dt_s)

    def advance(self, d_right_counts: int, d_left_counts: int, dt_s: float) -> None:
        """Advance by count steps measured over ``dt_s`` seconds.

        For a link whose counters wrap or restart, the caller forms the steps (see
        protocol.LinkMonitor), and the pose never jumps.
        """
        if not dt_s > 0.0:
            raise InvalidParameterError(f'odometry dt_s must be > 0, got {dt_s!r}')
        distance, rotation = wheels_to_body(self.robot, d_right_counts * self._rad_per_count,
                                            d_left_counts * self._rad_per_count)
        # Second-order (midpoint) integration of the arc, as diff_drive_controller does.
        heading = self.theta + rotation / 2.0
        self.x += distance * math.cos(heading)
        self.y += distance * math.sin(heading)
        self.theta = wrap_angle(self.theta + rotation)
        self.v = distance / dt_s
        self.w = rotation / dt_s

    @property
    def pose(self) -> Pose:
        """(x, y, theta) of P."""
        return (self.x, self.y, self.theta)
