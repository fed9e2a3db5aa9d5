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
        if self.robot.wheel_diameter_ratio == 1.0:
            distance, rotation = wheels_to_body(self.robot, d_right_counts * self._rad_per_count,
                                                d_left_counts * self._rad_per_count)
        else:
            # Each wheel rolls its own radius (a calibrated diameter ratio).
            right = d_right_counts * self._rad_per_count * self.robot.right_wheel_radius_m
            left = d_left_counts * self._rad_per_count * self.robot.left_wheel_radius_m
            distance = (right + left) / 2.0
            rotation = (right - left) / (2.0 * self.robot.half_track_m)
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


def encoder_covariances(robot: RobotParams, counts_per_rev: int, noise_rad: float,
                        period_s: float) -> Tuple[Tuple[float, ...], Tuple[float, ...]]:
    """Give the (pose, twist) covariance diagonals [x, y, z, roll, pitch, yaw] of odometry.

    Each wheel angle is read to one count, a uniform error of variance q^2 / 12 (q = 2 pi /
    counts_per_rev), plus the angle noise sigma^2. A speed over one period differs two such
    readings: per wheel var = 2 (q^2 / 12 + sigma^2) / period^2; v = R (right + left) / 2 and
    w = R (right - left) / (2 L) take R^2 / 2 and R^2 / (2 L^2) of it. The pose's own reading
    error is the same without the period: x and y along the path R^2 / 2, yaw R^2 / (2 L^2)
    times the per-wheel angle variance. That is what the encoders resolve at one instant;
    the drift of dead reckoning (slip, a wrong wheel radius) is not modelled and grows with
    distance. The planar robot's z, roll and pitch are known: 0.
    """
    if counts_per_rev <= 0 or not period_s > 0.0 or noise_rad < 0.0:
        raise InvalidParameterError(
            f'encoder_covariances needs counts_per_rev > 0, period_s > 0 and noise_rad >= 0; '
            f'got {counts_per_rev!r}, {period_s!r}, {noise_rad!r}')
    quantum = 2.0 * math.pi / counts_per_rev
    angle_var = quantum * quantum / 12.0 + noise_rad * noise_rad
    r2, l2 = robot.wheel_radius_m ** 2, robot.half_track_m ** 2
    pose = (r2 * angle_var / 2.0, r2 * angle_var / 2.0, 0.0, 0.0, 0.0, r2 * angle_var / (2 * l2))
    speed_var = 2.0 * angle_var / (period_s * period_s)
    twist = (r2 * speed_var / 2.0, 0.0, 0.0, 0.0, 0.0, r2 * speed_var / (2 * l2))
    return pose, twist
