"""A planner's path (poses, no timing) made into the fastest trajectory the robot follows.

Two steps:

1. **Geometry.** ``SmoothPath.from_waypoints``: the polyline through the waypoints, sampled
   every ``spacing_m`` of its length, extended at each end by its point reflection and
   smoothed by a Gaussian of width ``corner_m`` / 3. A corner becomes a curve of
   continuous curvature that cuts it by less than ``corner_m``; a densely sampled arc (what
   a planner sends) stays the arc; the ends keep their points (at zero curvature) and
   their headings if no corner is within 4/3 ``corner_m`` of them. (A polyline corner has
   infinite curvature, a circular arc a curvature step that asks an infinite angular
   acceleration at any speed; a fillet at each vertex of a dense path would make its
   curvature a row of bumps. Rounding is the package's choice over stopping and turning in
   place: a planner's 90 degree corner is driven through, slowly enough.) A 180 degree
   turn is refused. The path is then resampled by arc length: position, heading,
   curvature kappa and its rate dkappa/ds.

   A plan that reverses (a planner's cusps, Nav2 Smac's with reverse allowed) comes as
   poses whose headings go on where the positions turn back: ``plan_pieces`` cuts it at
   each cusp (consecutive chords turning by more than CUSP_TURN_RAD) and each piece is
   driven forward or backing (trajectories.Backward), from rest to rest, as its poses'
   headings say; where rounding has moved a piece's end heading, the robot turns that
   much on the spot at the cusp, and at the goal it turns to the last pose's heading. A
   plan without cusps is driven forward whatever its headings, a plan without headings
   (a path file of ``x,y``; the node's plans whose orientations are all the identity, or
   all but the goal's, as NavFn gives them) is one piece whatever it does, and a cusp
   whose headings do not say how the robot drives on either side is refused.

2. **Timing.** ``time_optimal``: the speed profile v(s) under the model's limits, by the
   forward-backward pass of time-optimal path parameterisation (Bobrow; Pham's
   numerical integration). At each s and speed v the wheel speeds are v (1 +- L kappa) / r
   and the wheel torques the model needs are affine in the path acceleration a (w = kappa
   v, w_dot = kappa a + dkappa/ds v^2, friction and the Coriolis terms included); each must
   lie within what its motor gives at that wheel speed at (1 - margin) of the battery
   voltage (and of the current limit): ``MotorEnvelope``, the same budget as the cmd_vel
   shaping. Then grip: no wheel's ground contact accelerates by more than
   ``max_accel_m_s2`` along the path (a (1 +- L kappa) +- L dkappa/ds v^2) or across it
   (its speed times w). That gives a_min(s, v) <= a <= a_max(s, v) and, where the interval
   closes or a wheel would spin beyond what the budget sustains, the maximum velocity
   curve. (The motors alone would brake from full speed at over 1 g, back-EMF helping: no
   wheel grips that, and through the serial link, a step late, the feedback could not
   follow such a jump in acceleration without saturating.) Forward
   from the start speed at a_max, backward from rest at the end at a_min, the smaller of
   the two and the curve: continuous speed, bounded acceleration, the rest of the budget
   (the margin) left to the feedback. A piece driven backing is timed on the robot turned
   around: the same robot with its centre of mass behind the axle (com_offset negated;
   the left and right wheels swap, which the two-sided budget does not mind).

Pure: numpy and the standard library.
"""

from dataclasses import dataclass, replace
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

from wmr_control.core.computed_torque import ComputedTorqueController, DynamicGains
from wmr_control.core.motor import MotorParams
from wmr_control.core.robot import body_to_wheels, RobotParams
from wmr_control.core.shaping import MotorEnvelope
from wmr_control.core.trajectories import (Backward, read_csv_rows, ReferenceSample,
                                           Trajectory, TurnInPlace)
from wmr_control.core.validation import check_non_negative, check_positive, check_range
from wmr_control.errors import InvalidParameterError, TrajectoryError


@dataclass(frozen=True)
class SampledPath:
    """A path sampled every ``spacing_m`` of arc length, arrays of shape (N,)."""

    s_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    theta_rad: np.ndarray          # unwrapped
    kappa_1_m: np.ndarray          # curvature
    kappa_s_1_m2: np.ndarray       # d kappa / d s

    @property
    def length_m(self) -> float:
        """Arc length of the path."""
        return float(self.s_m[-1])


class SmoothPath:
    """Builds the sampled path through waypoints with rounded corners (see the module)."""

    @staticmethod
    def from_waypoints(waypoints: Sequence[Tuple[float, float]], corner_m: float = 0.3,
                       spacing_m: float = 0.005, source: str = 'path') -> SampledPath:
        """Sample the polyline through ``waypoints`` [(x, y) m], corners rounded."""
        check_positive('SmoothPath', 'corner_m', corner_m)
        check_positive('SmoothPath', 'spacing_m', spacing_m)
        points = _distinct(waypoints, source)
        chords = np.diff(points, axis=0)
        lengths = np.hypot(chords[:, 0], chords[:, 1])
        units = chords / lengths[:, None]
        turning = np.einsum('ij,ij->i', units[:-1], units[1:])
        if np.any(turning < -1.0 + 1e-6):
            k = int(np.argmax(turning < -1.0 + 1e-6)) + 1
            raise TrajectoryError(
                f'{source}: waypoint {k + 1} {tuple(points[k])} turns the path back on itself '
                '(a 180 degree corner): a differential drive cannot round it; add a waypoint '
                'to the side')
        # The polyline at uniform steps, smoothed by a Gaussian of width corner_m / 3: a
        # corner becomes a curve of continuous curvature, a densely sampled arc (a
        # planner's) stays the arc. Each end is extended by its point reflection (2 p_end -
        # p), so the smoothing keeps the end points, with zero curvature there, and the
        # end headings wherever no corner lies within 4/3 corner_m of an end.
        sigma = corner_m / 3.0
        s_polyline = np.concatenate(([0.0], np.cumsum(lengths)))
        grid = np.arange(0.0, s_polyline[-1] + 0.5 * spacing_m, spacing_m)
        grid[-1] = s_polyline[-1]
        raw = np.column_stack([np.interp(grid, s_polyline, points[:, 0]),
                               np.interp(grid, s_polyline, points[:, 1])])
        pad = int(math.ceil(4.0 * sigma / spacing_m))
        reach = min(pad, len(raw) - 1)
        before = 2.0 * raw[0] - raw[reach:0:-1]
        after = 2.0 * raw[-1] - raw[-2:-reach - 2:-1]
        if reach < pad:                  # a path shorter than the kernel: extend it straight
            before = np.vstack([np.repeat(before[:1], pad - reach, axis=0), before])
            after = np.vstack([after, np.repeat(after[-1:], pad - reach, axis=0)])
        kernel = np.exp(-0.5 * (np.arange(-pad, pad + 1) * spacing_m / sigma) ** 2)
        kernel /= kernel.sum()
        padded = np.vstack([before, raw, after])
        smooth = tuple(np.convolve(padded[:, axis], kernel, mode='valid') for axis in (0, 1))
        derivatives = []
        for values in smooth:
            first = np.gradient(values, spacing_m)
            second = np.gradient(first, spacing_m)
            derivatives.append((values, first, second, np.gradient(second, spacing_m)))
        (x, dx, ddx, dddx), (y, dy, ddy, dddy) = derivatives
        if np.min(np.hypot(dx, dy)) < 0.2:
            raise TrajectoryError(f'{source}: the rounded path nearly stops on itself (corners '
                                  f'closer than corner {corner_m:g} m allows): space the '
                                  'waypoints out or lower the corner')
        return _resample([np.column_stack([x, y, dx, dy, ddx, ddy, dddx, dddy])], spacing_m)


def _distinct(waypoints: Sequence[Tuple[float, float]], source: str) -> np.ndarray:
    points = []
    for index, point in enumerate(waypoints, start=1):
        if len(point) != 2 or not all(math.isfinite(float(c)) for c in point):
            raise TrajectoryError(f'{source}: waypoint {index} must be two finite numbers '
                                  f'(x, y) in metres, got {point!r}')
        if not points or math.hypot(point[0] - points[-1][0], point[1] - points[-1][1]) > 1e-9:
            points.append((float(point[0]), float(point[1])))
    if len(points) < 2:
        raise TrajectoryError(f'{source}: needs at least 2 distinct waypoints, got '
                              f'{len(points)}')
    return np.array(points)


def _resample(pieces: List[np.ndarray], spacing_m: float) -> SampledPath:
    """Join the pieces, measure arc length, and sample at uniform spacing."""
    rows = np.vstack([piece if k == 0 else piece[1:] for k, piece in enumerate(pieces)])
    x, y, dx, dy, ddx, ddy, dddx, dddy = rows.T
    speed = np.hypot(dx, dy)
    cross = dx * ddy - dy * ddx
    kappa = cross / speed ** 3
    dcross = dx * dddy - dy * dddx
    dkappa_du = (dcross * speed ** 2 - 3 * cross * (dx * ddx + dy * ddy)) / speed ** 5
    kappa_s = dkappa_du / speed
    chord = np.hypot(np.diff(x), np.diff(y))
    s = np.concatenate(([0.0], np.cumsum(chord)))
    theta = np.unwrap(np.arctan2(dy, dx))
    count = max(2, int(math.ceil(s[-1] / spacing_m)) + 1)
    grid = np.linspace(0.0, s[-1], count)
    keep = np.concatenate(([True], np.diff(s) > 0))     # joins repeat no point
    s, x, y, theta, kappa, kappa_s = (array[keep] for array in (s, x, y, theta, kappa,
                                                                kappa_s))
    return SampledPath(grid, np.interp(grid, s, x), np.interp(grid, s, y),
                       np.interp(grid, s, theta), np.interp(grid, s, kappa),
                       np.interp(grid, s, kappa_s))


#: The default grip [m/s^2]: no wheel's ground contact accelerates more than this, along or
#: across the path (Nav2's velocity smoother limits the body to the same by default).
MAX_ACCEL_M_S2 = 2.5


class TimingModel:
    """The acceleration bounds a_min(s, v), a_max(s, v) and the wheel-speed limit."""

    def __init__(self, robot: RobotParams, motor: MotorParams, margin: float = 0.25,
                 max_accel_m_s2: float = MAX_ACCEL_M_S2):
        check_range('TimingModel', 'margin', margin, 0.0, 1.0, high_open=True)
        check_non_negative('TimingModel', 'max_accel_m_s2', max_accel_m_s2)
        self.robot = robot
        # Grip: no wheel's ground contact accelerates more than this, along the path or
        # across it (0: no limit but the motors').
        self.max_accel_m_s2 = max_accel_m_s2 or math.inf
        self.envelope = MotorEnvelope(robot, motor, margin)
        self.max_wheel_speed_rad_s = self.envelope.max_wheel_speed_rad_s
        # The computed torque's model (computed_torque.py) at zero velocity error, written
        # affine in the path acceleration a: tau = base(kappa, kappa_s, v) + slope(kappa) a.
        # Unrolled to plain floats: bounds() runs some 10^5 times per path (the passes
        # and their repairs), and the controller's call costs ten times as much.
        # test_path_timing holds the two equal.
        r, half_track = robot.wheel_radius_m, robot.half_track_m
        self._r, self._half_track = r, half_track
        self._half_r = 0.5 * r
        self._m = robot.mass_kg
        self._m_a = robot.mass_kg * robot.com_offset_m
        self._inertia = robot.inertia_about_p_kg_m2
        self._viscous = robot.viscous_friction_N_m_s
        self._coulomb = robot.coulomb_friction_N_m
        self._coulomb_speed = robot.coulomb_speed_rad_s
        envelope = self.envelope
        self._gain = motor.torque_per_volt_N_m_per_V
        self._emf = motor.wheel_back_emf_V_s_per_rad
        self._volts = envelope.share * motor.max_duty * envelope.battery_V
        self._cap = envelope.share * motor.max_torque_N_m
        self._speed_limit = self.max_wheel_speed_rad_s * (1 + 1e-12)

    def wheel_speeds(self, v: float, kappa: float) -> Tuple[float, float]:
        """Right and left wheel speeds [rad/s] at path speed ``v`` and curvature ``kappa``."""
        robot = self.robot
        return ((v + robot.half_track_m * kappa * v) / robot.wheel_radius_m,
                (v - robot.half_track_m * kappa * v) / robot.wheel_radius_m)

    def bounds(self, kappa: float, kappa_s: float, v: float) -> Tuple[float, float]:
        """(a_min, a_max) [m/s^2] at this point and speed; a_min > a_max: infeasible."""
        w = kappa * v
        force = -self._m_a * w * w                                  # at a = 0
        turn = (self._inertia * kappa_s * v * v + self._m_a * v * w) / self._half_track
        slope_force = self._m                                       # per unit of a
        slope_turn = self._inertia * kappa / self._half_track
        low_a, high_a = -math.inf, math.inf
        grip = self.max_accel_m_s2
        for sense in (1.0, -1.0):                                   # right, then left
            ground = v + sense * self._half_track * w               # the contact's speed
            speed = ground / self._r
            if abs(speed) > self._speed_limit or abs(w * ground) > grip:   # across the path
                return math.inf, -math.inf
            if grip < math.inf:
                # Along the path the contact accelerates by a (1 +- L kappa) +- L dkappa/ds
                # v^2: within +-grip.
                along0 = sense * self._half_track * kappa_s * v * v
                along1 = 1.0 + sense * self._half_track * kappa
                if along1 == 0.0:
                    if abs(along0) > grip:
                        return math.inf, -math.inf
                else:
                    a1, a2 = (-grip - along0) / along1, (grip - along0) / along1
                    if a1 > a2:
                        a1, a2 = a2, a1
                    low_a, high_a = max(low_a, a1), min(high_a, a2)
            friction = self._viscous * speed
            if self._coulomb:
                friction += self._coulomb * math.tanh(speed / self._coulomb_speed)
            tau0 = self._half_r * (force + sense * turn) + friction
            slope = self._half_r * (slope_force + sense * slope_turn)
            back_emf = self._emf * speed
            low = max(self._gain * (-self._volts - back_emf), -self._cap)
            high = min(self._gain * (self._volts - back_emf), self._cap)
            if slope == 0.0:
                if not low <= tau0 <= high:
                    return math.inf, -math.inf
                continue
            a1, a2 = (low - tau0) / slope, (high - tau0) / slope
            if a1 > a2:
                a1, a2 = a2, a1
            if a1 > low_a:
                low_a = a1
            if a2 < high_a:
                high_a = a2
        return low_a, high_a

    def max_speed(self, kappa: float, kappa_s: float, cap_m_s: float = 10.0) -> float:
        """Largest path speed with a non-empty acceleration interval here (bisection)."""
        robot = self.robot
        # No faster than the outer wheel's limit; on a straight that is all (one check).
        spin = self.max_wheel_speed_rad_s * robot.wheel_radius_m / (
            1.0 + robot.half_track_m * abs(kappa))
        low, high = 0.0, min(cap_m_s, spin)
        if self._feasible(kappa, kappa_s, high):
            return high
        if not self._feasible(kappa, kappa_s, 0.0):
            return 0.0
        for _ in range(50):
            middle = 0.5 * (low + high)
            if self._feasible(kappa, kappa_s, middle):
                low = middle
            else:
                high = middle
        return low

    def _feasible(self, kappa: float, kappa_s: float, v: float) -> bool:
        low, high = self.bounds(kappa, kappa_s, v)
        return low <= high


@dataclass(frozen=True)
class SpeedProfile:
    """v(s) on the path's samples [m/s] and the time at each sample [s]."""

    v_m_s: np.ndarray
    t_s: np.ndarray

    @property
    def duration_s(self) -> float:
        """Time from the start to the end of the path."""
        return float(self.t_s[-1])


def times_of(s_m: np.ndarray, v_m_s: np.ndarray) -> np.ndarray:
    """Time at each sample for v(s) with constant acceleration between samples."""
    step = np.diff(s_m)
    mean = v_m_s[:-1] + v_m_s[1:]
    if np.any(mean <= 0.0):
        raise TrajectoryError('the speed profile stands still inside the path: the robot '
                              'cannot follow it (a limit too tight for its curvature?)')
    return np.concatenate(([0.0], np.cumsum(2.0 * step / mean)))


#: Where a repair is needed, the limit curve is lowered by this factor per pass.
REPAIR = 0.98


def time_optimal(path: SampledPath, model: TimingModel, v_start_m_s: float = 0.0,
                 max_v_m_s: float = 0.0, max_repairs: int = 200) -> SpeedProfile:
    """Give the forward-backward speed profile, from ``v_start_m_s`` to rest at the end.

    ``max_v_m_s``: a speed limit of the user's (0: none but the motors'). Where the profile
    rides the maximum velocity curve, the curve's own slope need not be an acceleration the
    motors give there (the interval has shrunk to a point): every interval is checked at
    both ends, the curve lowered by 2 % where one fails, and the passes run again.
    """
    check_non_negative('time_optimal', 'v_start_m_s', v_start_m_s)
    check_non_negative('time_optimal', 'max_v_m_s', max_v_m_s)
    count = len(path.s_m)
    cap = max_v_m_s or 10.0
    limit = np.array([min(model.max_speed(path.kappa_1_m[k], path.kappa_s_1_m2[k], cap), cap)
                      for k in range(count)])
    passes = _Passes(path, model, limit, min(v_start_m_s, limit[0]))
    for _ in range(max_repairs):
        failing = passes.violations()
        if not failing.size:
            speeds = np.array(passes.backward)
            return SpeedProfile(speeds, times_of(path.s_m, speeds))
        passes.lower(failing, REPAIR)
    raise TrajectoryError(f'the speed profile still asks more than the motors give after '
                          f'{max_repairs} repairs at s = {path.s_m[failing[0]]:.3f} m: '
                          'round the corners more (a larger corner) or lower the speed')


class _Passes:
    """The forward and backward passes under a limit curve, redone only where it is lowered.

    Forward at a_max from the start speed, backward at a_min from rest, under ``limit``.
    Each speed depends only on its neighbour's and, there, the limit (forward) or the
    forward speed (backward): after a repair each pass is redone from the changed samples
    only until it meets its earlier values, which gives the same profile as whole passes
    (a path's repairs are at its corners: this is what makes timing fast). Plain floats
    throughout: numpy scalars are slower in these loops.
    """

    def __init__(self, path: SampledPath, model: TimingModel, limit: np.ndarray,
                 v_start: float):
        self.bounds = model.bounds
        self.kappa, self.kappa_s = path.kappa_1_m.tolist(), path.kappa_s_1_m2.tolist()
        self.two_step = (2.0 * np.diff(path.s_m)).tolist()
        self.limit = limit.tolist()
        count = len(self.limit)
        self.forward = [float(v_start)] * count
        self.backward = [0.0] * count
        everything = list(range(count))
        self._backward_pass(self._forward_pass(everything, force=True), force=True)
        self.intervals = [self.bounds(k, k_s, v) for k, k_s, v in
                          zip(self.kappa, self.kappa_s, self.backward)]

    def lower(self, indices: np.ndarray, factor: float) -> None:
        """Lower the limit at ``indices`` (ascending) below the speed there; redo the passes."""
        indices = indices.tolist()
        for index in indices:
            self.limit[index] = factor * min(self.limit[index], self.backward[index])
        for k in self._backward_pass(self._forward_pass(indices)):
            self.intervals[k] = self.bounds(self.kappa[k], self.kappa_s[k], self.backward[k])

    def _forward_pass(self, lowered: List[int], force: bool = False) -> List[int]:
        """Redo the forward speeds from the ``lowered`` limits on; give those that changed."""
        bounds, forward, limit = self.bounds, self.forward, self.limit
        kappa, kappa_s, two_step = self.kappa, self.kappa_s, self.two_step
        changed = []
        pending = iter(lowered)
        target = next(pending, None)
        if target == 0 and limit[0] < forward[0]:     # the start speed is capped too
            forward[0] = limit[0]
            changed.append(0)
        k = max(target - 1, 0)
        while k < len(forward) - 1:
            # Each step's acceleration holds at both of its ends (predicted, then the
            # smaller of the two bounds): the bounds change with the speed (back-EMF), so
            # a step taken at its start's bound alone would ask more than the motors give
            # at its end.
            _, a_start = bounds(kappa[k], kappa_s[k], forward[k])
            predicted = math.sqrt(forward[k] ** 2 + max(a_start, 0.0) * two_step[k])
            _, a_end = bounds(kappa[k + 1], kappa_s[k + 1], min(predicted, limit[k + 1]))
            reach = forward[k] ** 2 + max(min(a_start, a_end), 0.0) * two_step[k]
            speed = min(math.sqrt(reach), limit[k + 1])
            while target is not None and target <= k + 1:
                target = next(pending, None)
            if speed == forward[k + 1] and not force:
                if target is None:
                    break
                k = max(target - 1, k + 1)     # unchanged up to the next lowered limit
                continue
            forward[k + 1] = speed
            changed.append(k + 1)
            k += 1
        return changed

    def _backward_pass(self, changed_forward: List[int], force: bool = False) -> List[int]:
        """Redo the backward speeds down from the changed forward ones; give those changed."""
        bounds, forward, backward = self.bounds, self.forward, self.backward
        kappa, kappa_s, two_step = self.kappa, self.kappa_s, self.two_step
        changed = []
        pending = iter(reversed(changed_forward))
        target = next(pending, None)
        if target is None:
            return changed
        k = min(target, len(backward) - 2)
        while k >= 0:
            a_end, _ = bounds(kappa[k + 1], kappa_s[k + 1], backward[k + 1])
            predicted = math.sqrt(backward[k + 1] ** 2 - min(a_end, 0.0) * two_step[k])
            a_start, _ = bounds(kappa[k], kappa_s[k], min(predicted, forward[k]))
            reach = backward[k + 1] ** 2 - min(max(a_start, a_end), 0.0) * two_step[k]
            speed = min(math.sqrt(reach), forward[k])
            while target is not None and target >= k:
                target = next(pending, None)
            if speed == backward[k] and not force:
                if target is None:
                    break
                k = min(target, k - 1)         # unchanged down to the next changed forward
                continue
            backward[k] = speed
            changed.append(k)
            k -= 1
        return changed

    def violations(self, tolerance_m_s2: float = 1e-6) -> np.ndarray:
        """Give the samples at either end of an interval whose acceleration fails a bound."""
        backward, intervals, two_step = self.backward, self.intervals, self.two_step
        failing = set()
        for k in range(len(backward) - 1):
            a = (backward[k + 1] ** 2 - backward[k] ** 2) / two_step[k]
            for low, high in (intervals[k], intervals[k + 1]):
                if not low - tolerance_m_s2 <= a <= high + tolerance_m_s2:
                    failing.update((k, k + 1))
        return np.array(sorted(failing), dtype=int)


def constant_speed(path: SampledPath, speed_m_s: float) -> SpeedProfile:
    """Give the naive timing for comparison: one speed from start to end (steps at both)."""
    check_positive('constant_speed', 'speed_m_s', speed_m_s)
    speeds = np.full(len(path.s_m), float(speed_m_s))
    return SpeedProfile(speeds, path.s_m / speed_m_s)


class TimedPath(Trajectory):
    """A sampled path (``geometry``) with a speed profile: the reference at any time."""

    def __init__(self, path: SampledPath, profile: SpeedProfile, start_t_s: float = 0.0):
        self.geometry = path
        self.profile = profile
        self.start_t_s = start_t_s
        step = np.diff(path.s_m)
        v = profile.v_m_s
        # Constant acceleration on each interval (a jump where the profile switches).
        self._accel = (v[1:] ** 2 - v[:-1] ** 2) / (2.0 * step)
        self.default_start_pose = (float(path.x_m[0]), float(path.y_m[0]),
                                   float(path.theta_rad[0]))

    @property
    def duration_s(self) -> float:
        """Time from the start of the path to its end."""
        return self.profile.duration_s

    @property
    def length_m(self) -> float:
        """Length of the path [m]."""
        return self.geometry.length_m

    @property
    def peak_speed_m_s(self) -> float:
        """The highest speed along the path [m/s]."""
        return float(np.max(self.profile.v_m_s))

    def sample(self, t_s: float) -> ReferenceSample:
        """Give the reference at ``t_s``: at rest on the end points outside the path's time."""
        times, path, v = self.profile.t_s, self.geometry, self.profile.v_m_s
        if t_s <= times[0] or t_s >= times[-1]:
            k = 0 if t_s <= times[0] else len(times) - 1
            speed = v[k] if t_s <= times[0] and times[0] == t_s else 0.0
            return ReferenceSample(t_s, float(path.x_m[k]), float(path.y_m[k]),
                                   float(path.theta_rad[k]), float(speed),
                                   float(path.kappa_1_m[k] * speed), 0.0, 0.0)
        k = int(np.searchsorted(times, t_s, side='right')) - 1
        tau = t_s - times[k]
        accel = float(self._accel[k])
        along = v[k] * tau + 0.5 * accel * tau * tau
        speed = float(v[k] + accel * tau)
        fraction = along / (path.s_m[k + 1] - path.s_m[k])

        def at(array):
            return float(array[k] + fraction * (array[k + 1] - array[k]))
        kappa, kappa_s = at(path.kappa_1_m), at(path.kappa_s_1_m2)
        return ReferenceSample(t_s, at(path.x_m), at(path.y_m), at(path.theta_rad), speed,
                               kappa * speed, accel, kappa * accel + kappa_s * speed * speed)


def read_waypoints(path: str) -> List[Tuple[float, float]]:
    """Read an untimed path from a CSV file with the header ``x,y`` [m]; ``#`` comments.

    Every problem names the file and the line.
    """
    return read_csv_rows(path, ('x', 'y'), 'path file')


def read_plan(path: str) -> List[Tuple[float, float, float]]:
    """Read a plan from a CSV file, ``x,y`` [m] or ``x,y,theta`` [m, m, rad]: its poses.

    Without theta the headings are nan (none: a cusp is refused, see plan_pieces).
    """
    return read_csv_rows(path, ('x', 'y'), 'path file', optional=('theta',))


#: Consecutive chords of a plan that turn by more than this reverse its direction (a cusp).
CUSP_TURN_RAD = math.radians(150.0)
#: A heading the path leaves within this of the one wanted is not turned to on the spot.
TURN_TOLERANCE_RAD = 1e-6


@dataclass(frozen=True)
class PlanPiece:
    """A stretch of a plan between cusps: its points [(x, y) m] and how the robot drives it."""

    points: List[Tuple[float, float]]
    backing: bool


def plan_pieces(poses: Sequence[Tuple[float, float, float]], source: str = 'plan',
                backing: bool = False) -> List[PlanPiece]:
    """Cut a plan of poses [(x, y m, heading rad or nan: none)] at its cusps (the module).

    Without a cusp, or without headings (any nan): one piece, driven forward (or backing
    if ``backing``: a plan that goes on from a robot backing now). At a cusp the headings
    decide: a piece is backed along where most of its chords point against the headings of
    their first poses, and the pieces on the two sides of a cusp must go opposite ways.
    """
    kept: List[Tuple[float, float, float]] = []
    for x, y, heading in poses:
        if not kept or math.hypot(x - kept[-1][0], y - kept[-1][1]) > 1e-9:
            kept.append((float(x), float(y), float(heading)))
    points = [(x, y) for x, y, _ in kept]
    if len(kept) < 3 or not all(math.isfinite(heading) for _, _, heading in kept):
        # No headings: no cusps either (a turn back is SmoothPath's to refuse, as ever).
        return [PlanPiece(points, backing)]
    chords = np.diff(np.array(points), axis=0)
    directions = np.arctan2(chords[:, 1], chords[:, 0])
    turns = np.abs(np.angle(np.exp(1j * np.diff(directions))))
    cusps = [k + 1 for k in np.flatnonzero(turns > CUSP_TURN_RAD)]
    if not cusps:
        return [PlanPiece(points, backing)]
    headings = np.array([heading for _, _, heading in kept[:-1]])
    against = np.cos(directions - headings) < 0.0          # per chord: backing along it
    pieces = []
    for start, end in zip([0] + cusps, cusps + [len(kept) - 1]):
        backing = bool(np.count_nonzero(against[start:end]) * 2 > end - start)
        if pieces and pieces[-1].backing == backing:
            x, y = points[start]
            raise TrajectoryError(
                f'{source}: pose {start + 1} ({x:.3f}, {y:.3f}) turns the path back on itself '
                'and the headings say the robot drives on the same way (forward or backing) '
                'on both sides: a cusp needs headings that stay with the robot (as Nav2 '
                "Smac's reversing plans give them); otherwise add a pose to the side")
        pieces.append(PlanPiece(points[start:end + 1], backing))
    return pieces


class TimedPlan(Trajectory):
    """A plan's pieces one after the other, each from rest to rest (at the cusps)."""

    def __init__(self, pieces: Sequence[Trajectory]):
        self.pieces = list(pieces)
        durations = [piece.duration_s for piece in self.pieces]
        self.starts_s = np.concatenate(([0.0], np.cumsum(durations)))
        self.default_start_pose = self.pieces[0].default_start_pose

    @property
    def duration_s(self) -> float:
        """Time from the plan's start to its end."""
        return float(self.starts_s[-1])

    @property
    def length_m(self) -> float:
        """Length of the plan [m], every piece's."""
        return sum(path.length_m for path in self.paths())

    @property
    def peak_speed_m_s(self) -> float:
        """The highest speed along the plan, forward or backing [m/s]."""
        return max((path.peak_speed_m_s for path in self.paths()), default=0.0)

    def paths(self) -> List['TimedPath']:
        """Give the timed paths of the pieces (the turns on the spot at cusps left out)."""
        return [piece.trajectory if isinstance(piece, Backward) else piece
                for piece in self.pieces if not isinstance(piece, TurnInPlace)]

    def sample(self, t_s: float) -> ReferenceSample:
        """Give the reference of the piece under way at ``t_s`` (at rest past the end)."""
        k = int(np.searchsorted(self.starts_s, t_s, side='right')) - 1
        k = min(max(k, 0), len(self.pieces) - 1)
        return self.pieces[k].sample(t_s - self.starts_s[k])._replace(t_s=t_s)


def turned_around(robot: RobotParams) -> RobotParams:
    """Give the robot as it drives backing: its centre of mass behind the axle (the module)."""
    return replace(robot, com_offset_m=-robot.com_offset_m)


def timed_plan(poses: Sequence[Tuple[float, float, float]], robot: RobotParams,
               motor: MotorParams, corner_m: float = 0.3, margin: float = 0.25,
               max_v_m_s: float = 0.0, v_start_m_s: float = 0.0, source: str = 'plan',
               max_accel_m_s2: float = MAX_ACCEL_M_S2, backing: bool = False,
               start_heading_rad: float = math.nan) -> Trajectory:
    """Give the fastest trajectory along a plan of poses, backing where its cusps say.

    ``v_start_m_s`` is the speed (>= 0) the first piece starts at, in its own direction;
    ``backing``: how a plan without cusps is driven (plan_pieces). Where the last pose has
    a heading (not nan), the robot ends facing it: it turns on the spot at the goal by what
    the path's end leaves (rounding, or a goal heading across the approach). A robot at
    rest facing ``start_heading_rad`` (not nan) first turns on the spot to the plan's
    start. A plan without headings, or one driven forward and ending at the heading its
    path ends with, gives what timed_path gives for its points.
    """
    pieces = plan_pieces(poses, source, backing)
    timed: List[Trajectory] = []
    if math.isfinite(start_heading_rad) and v_start_m_s != 0.0:
        raise InvalidParameterError('timed_plan: a start heading is for a robot at rest (it '
                                    f'turns on the spot first), got v_start_m_s={v_start_m_s}')
    for index, piece in enumerate(pieces):
        model = turned_around(robot) if piece.backing else robot
        path = timed_path(piece.points, model, motor, corner_m, margin, max_v_m_s,
                          v_start_m_s if index == 0 else 0.0,
                          f'{source}, piece {index + 1}' if len(pieces) > 1 else source,
                          max_accel_m_s2)
        piece_trajectory = Backward(path) if piece.backing else path
        begin = piece_trajectory.sample(0.0)
        if timed:
            # Rounding each piece's end moves its heading a little (an arc that starts at
            # the cusp): the robot turns that much on the spot rather than meet a step.
            _turn_on_the_spot(timed, begin.theta_rad, robot, motor, max_accel_m_s2, margin)
        elif math.isfinite(start_heading_rad):
            turn = turn_to(begin.x_m, begin.y_m, start_heading_rad, begin.theta_rad, robot,
                           motor, max_accel_m_s2, margin)
            timed.extend([turn] if turn is not None else [])
        timed.append(piece_trajectory)
    goal_heading_rad = float(poses[-1][2])
    if math.isfinite(goal_heading_rad):
        # A goal pose's heading is the planner's to give (Nav2's planners give the goal's
        # in the last pose): held, as Nav2's controllers turn to it at the end.
        _turn_on_the_spot(timed, goal_heading_rad, robot, motor, max_accel_m_s2, margin)
    if len(timed) == 1 and not pieces[0].backing:
        return timed[0]
    return TimedPlan(timed)


def turn_to(x_m: float, y_m: float, from_rad: float, to_rad: float, robot: RobotParams,
            motor: MotorParams, max_accel_m_s2: float = MAX_ACCEL_M_S2,
            margin: float = 0.25) -> Optional[TurnInPlace]:
    """Give the turn on the spot at (x, y) from one heading to another the shorter way.

    Timed by turn_time_s; None where the headings are within TURN_TOLERANCE_RAD.
    """
    turn = math.remainder(to_rad - from_rad, 2.0 * math.pi)
    if abs(turn) <= TURN_TOLERANCE_RAD:
        return None
    return TurnInPlace(x_m, y_m, from_rad, from_rad + turn,
                       turn_time_s(robot, motor, abs(turn), max_accel_m_s2, margin))


def _turn_on_the_spot(timed: List[Trajectory], heading_rad: float, robot: RobotParams,
                      motor: MotorParams, max_accel_m_s2: float, margin: float) -> None:
    """Append to ``timed`` a turn at rest from where its last piece ends to ``heading_rad``."""
    before = timed[-1].sample(timed[-1].duration_s)
    turn = turn_to(before.x_m, before.y_m, before.theta_rad, heading_rad, robot, motor,
                   max_accel_m_s2, margin)
    timed.extend([turn] if turn is not None else [])


def turn_time_s(robot: RobotParams, motor: MotorParams, angle_rad: float,
                max_accel_m_s2: float, margin: float = 0.25) -> float:
    """Time for a raised-cosine turn on the spot that the motors and the grip allow.

    The turn's rate peaks at 2 angle / T and its angular acceleration at 2 pi angle / T^2:
    no wheel's ground contact accelerates by more than half the grip (at most 0.1 s for no
    grip limit), no wheel turns faster than the budget sustains, and the model's wheel
    torques for the turn stay within what the motors give at (1 - ``margin``) of the
    battery voltage (MotorEnvelope, as along a path), checked along the turn; the shortest
    time that holds all three, to within 2 %.
    """
    grip = 0.5 * (max_accel_m_s2 or MAX_ACCEL_M_S2)
    duration = max(0.1, math.sqrt(2.0 * math.pi * angle_rad * robot.half_track_m / grip))
    envelope = MotorEnvelope(robot, motor, margin)
    top_speed = envelope.max_wheel_speed_rad_s
    if top_speed > 0.0:
        duration = max(duration, 2.0 * angle_rad * robot.half_track_m
                       / (robot.wheel_radius_m * top_speed))
    model = ComputedTorqueController(robot, motor, DynamicGains())
    while not _turn_within(envelope, model, angle_rad, duration):
        duration *= 1.02
    return duration


def _turn_within(envelope: MotorEnvelope, model: ComputedTorqueController, angle_rad: float,
                 duration_s: float, count: int = 64) -> bool:
    """Tell whether the model's torques along the turn stay within the motors' budget."""
    turn = TurnInPlace(0.0, 0.0, 0.0, angle_rad, duration_s)
    for t in np.linspace(0.0, duration_s, count):
        sample = turn.sample(float(t))
        w, w_dot = sample.w_rad_s, sample.w_dot_rad_s2
        torques = model.torques(0.0, w, 0.0, w_dot, 0.0, w)
        for speed, torque in zip(body_to_wheels(envelope.robot, 0.0, w), torques):
            low, high = envelope.torque_range_N_m(speed)
            if not low <= torque <= high:
                return False
    return True


def timed_path(waypoints: Sequence[Tuple[float, float]], robot: RobotParams,
               motor: MotorParams, corner_m: float = 0.3, margin: float = 0.25,
               max_v_m_s: float = 0.0, v_start_m_s: float = 0.0,
               source: str = 'path', max_accel_m_s2: float = MAX_ACCEL_M_S2) -> TimedPath:
    """Give the fastest trajectory the model's motors follow along the waypoints."""
    sampled = SmoothPath.from_waypoints(waypoints, corner_m, source=source)
    model = TimingModel(robot, motor, margin, max_accel_m_s2)
    return TimedPath(sampled, time_optimal(sampled, model, v_start_m_s, max_v_m_s))
