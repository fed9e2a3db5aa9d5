"""An external pose (motion capture, a localizer) fused with the odometry, without jumps.

The odometry is smooth but drifts (wheels that are not what it counts with, slip); an
external pose does not drift but comes late, slowly and noisily, and a raw correction would
make the controller jump. ``PoseCorrection`` keeps the transform from the odometry frame to
the external one and moves it a little at each external pose: the robot's corrected pose is
pulled toward the measured one with a first-order lag of ``time_constant_s``, at the robot
(so that a heading correction does not swing it about the odometry's distant origin). Between
external poses the odometry carries the pose; over minutes, the external frame does.

Poses are (x [m], y [m], theta [rad]); a transform T maps an odometry pose p to T o p.
"""

import bisect
from dataclasses import dataclass
import math
from typing import List, Optional, Sequence, Tuple

from wmr_control.core.robot import Pose, wrap_angle
from wmr_control.core.validation import check_non_negative

Transform = Tuple[float, float, float]
IDENTITY: Transform = (0.0, 0.0, 0.0)


def compose(first: Transform, second: Pose) -> Pose:
    """Give first o second: ``second`` expressed in the frame ``first`` maps from."""
    x, y, theta = first
    cos_t, sin_t = math.cos(theta), math.sin(theta)
    return (x + cos_t * second[0] - sin_t * second[1],
            y + sin_t * second[0] + cos_t * second[1], wrap_angle(theta + second[2]))


def transform_between(odometry_pose: Pose, external_pose: Pose) -> Transform:
    """Give the T with T o odometry_pose = external_pose."""
    theta = wrap_angle(external_pose[2] - odometry_pose[2])
    cos_t, sin_t = math.cos(theta), math.sin(theta)
    return (external_pose[0] - (cos_t * odometry_pose[0] - sin_t * odometry_pose[1]),
            external_pose[1] - (sin_t * odometry_pose[0] + cos_t * odometry_pose[1]), theta)


def interpolate_pose(first: Pose, second: Pose, share: float) -> Pose:
    """Give the pose ``share`` (0 to 1) of the way from ``first`` to ``second``."""
    return (first[0] + share * (second[0] - first[0]), first[1] + share * (second[1] - first[1]),
            wrap_angle(first[2] + share * wrap_angle(second[2] - first[2])))


@dataclass(frozen=True)
class FusionParams:
    """How the external pose corrects the odometry.

    ``time_constant_s``: the lag with which the corrected pose follows the external one (0:
    at once, a raw correction). ``first_at_once``: the first external pose sets the
    transform (the robot's placement in the external frame) rather than being lagged to.
    """

    time_constant_s: float = 1.0
    first_at_once: bool = True

    def __post_init__(self):
        check_non_negative('FusionParams', 'time_constant_s', self.time_constant_s)


class PoseCorrection:
    """The odometry -> external frame transform, followed smoothly from external poses."""

    def __init__(self, params: FusionParams = FusionParams(), transform: Transform = IDENTITY):
        self.params = params
        self.transform = transform
        self._last_t_s: Optional[float] = None
        self.updates = 0

    def apply(self, odometry_pose: Pose) -> Pose:
        """Give the corrected pose of an odometry pose (in the external frame)."""
        return compose(self.transform, odometry_pose)

    def update(self, t_s: float, external_pose: Pose, odometry_pose: Pose) -> None:
        """Take an external pose of time ``t_s`` and the odometry's pose at the same time."""
        measured = transform_between(odometry_pose, external_pose)
        tau = self.params.time_constant_s
        if (self._last_t_s is None and self.params.first_at_once) or tau == 0.0:
            self.transform = measured
        else:
            dt = 0.0 if self._last_t_s is None else max(t_s - self._last_t_s, 0.0)
            gain = 1.0 - math.exp(-dt / tau) if self._last_t_s is not None else 0.0
            # Move the corrected pose toward the measured one at the robot, then take the
            # transform that gives it: a heading step turns the robot where it is.
            corrected = self.apply(odometry_pose)
            pulled = (corrected[0] + gain * (external_pose[0] - corrected[0]),
                      corrected[1] + gain * (external_pose[1] - corrected[1]),
                      wrap_angle(corrected[2]
                                 + gain * wrap_angle(external_pose[2] - corrected[2])))
            self.transform = transform_between(odometry_pose, pulled)
        self._last_t_s = t_s
        self.updates += 1


def poses_at(sample_t_s: Sequence[float], sample_poses: Sequence[Pose], t_s: Sequence[float],
             max_gap_s: float) -> Optional[List[Pose]]:
    """Give the poses at times ``t_s`` [s], interpolated between timed samples.

    ``sample_t_s`` increasing. None when a time lies outside the samples or between two that
    are more than ``max_gap_s`` apart (a source that stopped, or came late): a pose is never
    made up where none was measured.
    """
    poses = []
    last = len(sample_t_s) - 1
    for t in t_s:
        k = bisect.bisect_right(sample_t_s, t) - 1
        if k < 0 or (k == last and t > sample_t_s[last]):
            return None
        if t == sample_t_s[k]:
            poses.append(tuple(sample_poses[k]))
            continue
        span = sample_t_s[k + 1] - sample_t_s[k]
        if span > max_gap_s:
            return None
        poses.append(interpolate_pose(sample_poses[k], sample_poses[k + 1],
                                      (t - sample_t_s[k]) / span))
    return poses
