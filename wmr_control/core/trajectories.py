"""Reference trajectories: pose, v_r, w_r and their time derivatives at any time t.

Every trajectory answers ``sample(t_s)`` with a ReferenceSample, for t in [0, duration_s]
(outside that interval it holds its end pose at rest). The heading of a curve is the
direction of its velocity, atan2(y_dot, x_dot), and v_r, w_r follow from the derivatives
(paper-notes: eq. 55's atan2(y, x) is wrong):

    v = |p_dot|,  w = (x_dot y_ddot - y_dot x_ddot) / v^2,
    v_dot = (x_dot x_ddot + y_dot y_ddot) / v,
    w_dot = (x_dot y_dddot - y_dot x_dddot) / v^2 - 2 w v_dot / v.
"""

from abc import ABC, abstractmethod
from dataclasses import dataclass
import math
from pathlib import Path
from typing import List, NamedTuple, Optional, Sequence, Tuple

from wmr_control.core.robot import Pose, wrap_angle
from wmr_control.core.validation import check_positive, check_range
from wmr_control.errors import TrajectoryError

# Below this speed a curve's heading is undefined; the last defined heading is kept.
_MIN_SPEED_M_S = 1e-9


class ReferenceSample(NamedTuple):
    """The reference at one instant (SI units)."""

    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    w_rad_s: float
    v_dot_m_s2: float
    w_dot_rad_s2: float

    @property
    def pose(self) -> Pose:
        """(x, y, theta) of the reference."""
        return (self.x_m, self.y_m, self.theta_rad)


class Trajectory(ABC):
    """A time-parameterised reference for the tracked point."""

    #: Pose the robot's tracked point starts from unless told otherwise.
    default_start_pose: Pose = (0.0, 0.0, 0.0)

    @property
    @abstractmethod
    def duration_s(self) -> float:
        """Length of the trajectory in time."""

    @abstractmethod
    def sample(self, t_s: float) -> ReferenceSample:
        """Give the reference at time ``t_s`` (seconds from the trajectory's start)."""

    def path(self, spacing_s: float = 0.5) -> List[ReferenceSample]:
        """Sample every ``spacing_s`` seconds from 0 to the end, end included (for viewers)."""
        count = max(1, int(math.ceil(self.duration_s / spacing_s)))
        return [self.sample(self.duration_s * i / count) for i in range(count + 1)]


def curve_sample(t_s: float, derivatives: Sequence[float],
                 fallback_heading_rad: float) -> ReferenceSample:
    """Build the reference from a planar curve's derivatives (x, y and three orders)."""
    x, y, dx, dy, ddx, ddy, dddx, dddy = derivatives
    speed_sq = dx * dx + dy * dy
    speed = math.sqrt(speed_sq)
    if speed < _MIN_SPEED_M_S:
        return ReferenceSample(t_s, x, y, fallback_heading_rad, 0.0, 0.0, 0.0, 0.0)
    w = (dx * ddy - dy * ddx) / speed_sq
    v_dot = (dx * ddx + dy * ddy) / speed
    w_dot = (dx * dddy - dy * dddx) / speed_sq - 2.0 * w * v_dot / speed
    return ReferenceSample(t_s, x, y, math.atan2(dy, dx), speed, w, v_dot, w_dot)


@dataclass(frozen=True)
class SmoothProfile:
    """Move a distance in a given time: raised-cosine ramps around a constant cruise.

    The acceleration is continuous (it starts and ends at zero), so the computed-torque
    controller's feedforward never sees a step in velocity. ``ramp_s`` is each ramp's length;
    ``ramp_s = duration_s / 2`` gives a pure raised-cosine velocity bump.
    """

    distance: float
    duration_s: float
    ramp_s: float

    def __post_init__(self):
        check_positive('SmoothProfile', 'duration_s', self.duration_s)
        check_range('SmoothProfile', 'ramp_s', self.ramp_s, 0.0, self.duration_s / 2.0,
                    low_open=True)

    @property
    def cruise_speed(self) -> float:
        """Speed in the middle part: distance / (duration - ramp)."""
        return self.distance / (self.duration_s - self.ramp_s)

    def at(self, t_s: float) -> Tuple[float, float, float]:
        """(s, s_dot, s_ddot) at ``t_s``, clamped to the ends."""
        if t_s <= 0.0:
            return 0.0, 0.0, 0.0
        if t_s >= self.duration_s:
            return self.distance, 0.0, 0.0
        cruise = self.cruise_speed
        ramp = self.ramp_s
        if t_s < ramp:
            return self._ramp(t_s, cruise, ramp)
        remaining = self.duration_s - t_s
        if remaining < ramp:
            s, s_dot, s_ddot = self._ramp(remaining, cruise, ramp)
            return self.distance - s, s_dot, -s_ddot
        return cruise * (ramp / 2.0 + t_s - ramp), cruise, 0.0

    @staticmethod
    def _ramp(t_s: float, cruise: float, ramp: float) -> Tuple[float, float, float]:
        phase = math.pi * t_s / ramp
        return (cruise / 2.0 * (t_s - ramp / math.pi * math.sin(phase)),
                cruise / 2.0 * (1.0 - math.cos(phase)),
                cruise * math.pi / (2.0 * ramp) * math.sin(phase))


class Square(Trajectory):
    """The paper's square (section 4.1): drive a side, stop, turn 90 degrees in place, repeat.

    Corners (0,0) -> (side,0) -> (side,side) -> (0,side) -> (0,0), counter-clockwise. The
    paper's plots give about 40 s a side and 10 s a turn: 200 s in all.
    """

    default_start_pose: Pose = (0.0, 1.0, 0.0)

    def __init__(self, side_m: float = 1.8, side_time_s: float = 40.0,
                 turn_time_s: float = 10.0, side_ramp_s: float = 4.0):
        check_positive('Square', 'side_m', side_m)
        self._side = SmoothProfile(side_m, side_time_s, side_ramp_s)
        self._turn = SmoothProfile(math.pi / 2.0, turn_time_s, turn_time_s / 2.0)
        self._leg_s = side_time_s + turn_time_s
        self._side_time_s = side_time_s
        self._corners = [(0.0, 0.0), (side_m, 0.0), (side_m, side_m), (0.0, side_m)]

    @property
    def duration_s(self) -> float:
        """Four sides and four turns."""
        return 4.0 * self._leg_s

    def sample(self, t_s: float) -> ReferenceSample:
        """Give the reference at ``t_s``: on a side (w = 0) or turning on a corner (v = 0)."""
        t_clamped = min(max(t_s, 0.0), self.duration_s)
        leg = min(int(t_clamped // self._leg_s), 3)
        t_leg = t_clamped - leg * self._leg_s
        heading = leg * math.pi / 2.0
        x0, y0 = self._corners[leg]
        if t_leg < self._side_time_s:
            s, s_dot, s_ddot = self._side.at(t_leg)
            cos_h, sin_h = math.cos(heading), math.sin(heading)
            return ReferenceSample(t_s, x0 + s * cos_h, y0 + s * sin_h, wrap_angle(heading),
                                   s_dot, 0.0, s_ddot, 0.0)
        x1, y1 = self._corners[(leg + 1) % 4]
        angle, angle_dot, angle_ddot = self._turn.at(t_leg - self._side_time_s)
        return ReferenceSample(t_s, x1, y1, wrap_angle(heading + angle), 0.0, angle_dot, 0.0,
                               angle_ddot)


class FigureEight(Trajectory):
    """The paper's figure-eight (eqs. 53-54): x = sin(t/20), y = 0.8 + 2 sin(t/10).

    ``time_scale`` stretches time (2.0 runs it at half the speed); one period is
    40 pi time_scale seconds, the default duration.
    """

    default_start_pose: Pose = (0.0, 1.0, 0.0)

    def __init__(self, time_scale: float = 1.0, x_amplitude_m: float = 1.0,
                 y_amplitude_m: float = 2.0, y_centre_m: float = 0.8,
                 duration_s: Optional[float] = None):
        check_positive('FigureEight', 'time_scale', time_scale)
        check_positive('FigureEight', 'x_amplitude_m', x_amplitude_m)
        check_positive('FigureEight', 'y_amplitude_m', y_amplitude_m)
        self._wx = 1.0 / (20.0 * time_scale)
        self._wy = 1.0 / (10.0 * time_scale)
        self._ax = x_amplitude_m
        self._ay = y_amplitude_m
        self._y0 = y_centre_m
        self._duration = 40.0 * math.pi * time_scale if duration_s is None else duration_s
        check_positive('FigureEight', 'duration_s', self._duration)

    @property
    def duration_s(self) -> float:
        """One period unless given."""
        return self._duration

    def sample(self, t_s: float) -> ReferenceSample:
        """Analytic reference at ``t_s``."""
        ax, ay, wx, wy = self._ax, self._ay, self._wx, self._wy
        sx, cx = math.sin(wx * t_s), math.cos(wx * t_s)
        sy, cy = math.sin(wy * t_s), math.cos(wy * t_s)
        derivatives = (ax * sx, self._y0 + ay * sy,
                       ax * wx * cx, ay * wy * cy,
                       -ax * wx * wx * sx, -ay * wy * wy * sy,
                       -ax * wx ** 3 * cx, -ay * wy ** 3 * cy)
        return curve_sample(t_s, derivatives, 0.0)


class Circle(Trajectory):
    """A circle of ``radius_m`` at constant speed, counter-clockwise, from (0, 0) heading +x."""

    default_start_pose: Pose = (0.0, -0.25, 0.0)

    def __init__(self, radius_m: float = 1.0, speed_m_s: float = 0.2,
                 duration_s: Optional[float] = None):
        check_positive('Circle', 'radius_m', radius_m)
        check_positive('Circle', 'speed_m_s', speed_m_s)
        self._radius = radius_m
        self._speed = speed_m_s
        self._rate = speed_m_s / radius_m
        self._duration = 2.0 * math.pi / self._rate if duration_s is None else duration_s
        check_positive('Circle', 'duration_s', self._duration)

    @property
    def duration_s(self) -> float:
        """One lap unless given."""
        return self._duration

    def sample(self, t_s: float) -> ReferenceSample:
        """Analytic reference at ``t_s``."""
        angle = self._rate * t_s
        return ReferenceSample(t_s, self._radius * math.sin(angle),
                               self._radius * (1.0 - math.cos(angle)), wrap_angle(angle),
                               self._speed, self._rate, 0.0, 0.0)


class _CubicSpline:
    """Cubic spline y(t) through knots, clamped: end slopes from the data.

    Each end's slope is that of the parabola through its three nearest knots (two knots: the
    straight line), so a path that starts or ends on a bend keeps its curvature there; a
    natural spline would force zero curvature at both ends (w_r(0) = 0 on a bend).
    """

    def __init__(self, knots_t: Sequence[float], values: Sequence[float]):
        self._t = list(knots_t)
        self._y = list(values)
        self._m = self._second_derivatives(self._t, self._y)

    @staticmethod
    def _end_slope(t: Sequence[float], y: Sequence[float]) -> float:
        """Slope at t[0] of the parabola through the first three knots."""
        (t0, t1, t2), (y0, y1, y2) = t[:3], y[:3]
        return (y0 * (2.0 * t0 - t1 - t2) / ((t0 - t1) * (t0 - t2))
                + y1 * (t0 - t2) / ((t1 - t0) * (t1 - t2))
                + y2 * (t0 - t1) / ((t2 - t0) * (t2 - t1)))

    @classmethod
    def _second_derivatives(cls, t: List[float], y: List[float]) -> List[float]:
        """Solve the tridiagonal system for the knot curvatures (Thomas algorithm)."""
        n = len(t)
        if n < 3:
            return [0.0] * n
        h = [t[i + 1] - t[i] for i in range(n - 1)]
        start = cls._end_slope(t, y)
        end = -cls._end_slope([-value for value in t[::-1]], y[::-1])   # mirrored
        lower, diag, upper = [0.0], [2.0 * h[0]], [h[0]]
        rhs = [6.0 * ((y[1] - y[0]) / h[0] - start)]
        for i in range(1, n - 1):
            lower.append(h[i - 1])
            diag.append(2.0 * (h[i - 1] + h[i]))
            upper.append(h[i])
            rhs.append(6.0 * ((y[i + 1] - y[i]) / h[i] - (y[i] - y[i - 1]) / h[i - 1]))
        lower.append(h[-1])
        diag.append(2.0 * h[-1])
        upper.append(0.0)
        rhs.append(6.0 * (end - (y[-1] - y[-2]) / h[-1]))
        for i in range(1, n):
            factor = lower[i] / diag[i - 1]
            diag[i] -= factor * upper[i - 1]
            rhs[i] -= factor * rhs[i - 1]
        second = [0.0] * n
        second[-1] = rhs[-1] / diag[-1]
        for i in range(n - 2, -1, -1):
            second[i] = (rhs[i] - upper[i] * second[i + 1]) / diag[i]
        return second

    def interval(self, t_s: float) -> int:
        """Index i of the knot interval [t_i, t_i+1] holding ``t_s`` (binary search)."""
        low, high = 0, len(self._t) - 2
        while low < high:
            middle = (low + high + 1) // 2
            if self._t[middle] <= t_s:
                low = middle
            else:
                high = middle - 1
        return low

    def evaluate(self, t_s: float, i: int) -> Tuple[float, float, float, float]:
        """(y, y', y'', y''') at ``t_s`` in interval ``i``."""
        t0, t1 = self._t[i], self._t[i + 1]
        y0, y1 = self._y[i], self._y[i + 1]
        m0, m1 = self._m[i], self._m[i + 1]
        h = t1 - t0
        a = (t1 - t_s) / h
        b = (t_s - t0) / h
        value = a * y0 + b * y1 + ((a ** 3 - a) * m0 + (b ** 3 - b) * m1) * h * h / 6.0
        slope = (y1 - y0) / h - (3.0 * a * a - 1.0) / 6.0 * h * m0 \
            + (3.0 * b * b - 1.0) / 6.0 * h * m1
        return value, slope, a * m0 + b * m1, (m1 - m0) / h


def read_csv_rows(path: str, header: Sequence[str], what: str,
                  optional: Sequence[str] = ()) -> List[Tuple[float, ...]]:
    """Read rows of finite numbers under ``header`` from a CSV file; ``#`` starts a comment.

    The header may go on with the ``optional`` columns; a file without them gives those
    values as nan. Every problem names the file and the line (``what``: the file's kind).
    """
    try:
        text = Path(path).read_text(encoding='utf-8')
    except OSError as error:
        raise TrajectoryError(f'cannot read {what} {path}: {error.strerror}') from None
    names = ','.join(header)
    rows = []
    header_seen = False
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split('#', 1)[0].strip()
        if not line:
            continue
        fields = [field.strip() for field in line.split(',')]
        if not header_seen:
            given = [field.lower() for field in fields]
            if given not in (list(header), list(header) + list(optional)):
                expected = f'"{names}"' + (f' or "{",".join(list(header) + list(optional))}"'
                                           if optional else '')
                raise TrajectoryError(
                    f'{path}:{number}: expected the header {expected}, got {raw.strip()!r}')
            columns, missing = len(given), len(header) + len(optional) - len(given)
            names = ','.join(given)
            header_seen = True
            continue
        if len(fields) != columns:
            raise TrajectoryError(
                f'{path}:{number}: expected {columns} values {names}, got {len(fields)}: '
                f'{raw.strip()!r}')
        try:
            values = tuple(float(field) for field in fields)
        except ValueError:
            raise TrajectoryError(
                f'{path}:{number}: not a number in {raw.strip()!r}') from None
        if not all(math.isfinite(value) for value in values):
            raise TrajectoryError(f'{path}:{number}: values must be finite, got '
                                  f'{raw.strip()!r}')
        rows.append(values + (math.nan,) * missing)
    if not header_seen:
        raise TrajectoryError(f'{path}: the file is empty; expected the header "{names}" '
                              'and at least 2 waypoints')
    return rows


class CsvWaypoints(Trajectory):
    """Timed waypoints (t, x, y) joined by a clamped cubic spline in each coordinate.

    The file has the header ``t,x,y`` and at least two rows; ``#`` starts a comment. Times
    must increase strictly; the first time is the trajectory's start (shifted to 0). Where the
    spline stands still the heading of the nearest chord is held.
    """

    def __init__(self, waypoints: Sequence[Tuple[float, float, float]], source: str = 'waypoints'):
        if len(waypoints) < 2:
            raise TrajectoryError(
                f'{source}: needs at least 2 waypoints (t, x, y), got {len(waypoints)}')
        t0 = waypoints[0][0]
        times = [row[0] - t0 for row in waypoints]
        for index in range(1, len(times)):
            if not times[index] > times[index - 1]:
                raise TrajectoryError(
                    f'{source}: waypoint {index + 1} has t = {waypoints[index][0]!r}, '
                    f'not after the previous t = {waypoints[index - 1][0]!r}; '
                    'times must increase strictly')
        self._times = times
        self._x = _CubicSpline(times, [row[1] for row in waypoints])
        self._y = _CubicSpline(times, [row[2] for row in waypoints])
        self._chord_headings = self._chords([row[1] for row in waypoints],
                                            [row[2] for row in waypoints])
        self.default_start_pose = self.sample(0.0).pose

    @staticmethod
    def _chords(xs: List[float], ys: List[float]) -> List[float]:
        """Heading of the chord leaving each waypoint, for where the spline stands still.

        A zero-length chord takes the heading of the one before it (or, at the start, of the
        first chord that moves); the last waypoint takes the last chord's.
        """
        moving = [math.atan2(ys[i + 1] - ys[i], xs[i + 1] - xs[i])
                  if (xs[i + 1], ys[i + 1]) != (xs[i], ys[i]) else None
                  for i in range(len(xs) - 1)]
        last = next((heading for heading in moving if heading is not None), 0.0)
        headings = []
        for heading in moving:
            last = last if heading is None else heading
            headings.append(last)
        headings.append(last)
        return headings

    @classmethod
    def from_csv(cls, path: str) -> 'CsvWaypoints':
        """Read waypoints from a CSV file; every problem names the file and the line."""
        return cls(read_csv_rows(path, ('t', 'x', 'y'), 'waypoint file'), source=path)

    @property
    def duration_s(self) -> float:
        """Time from the first waypoint to the last."""
        return self._times[-1]

    def sample(self, t_s: float) -> ReferenceSample:
        """Spline reference at ``t_s``; at rest on the end points outside the time span."""
        t_clamped = min(max(t_s, 0.0), self._times[-1])
        i = self._x.interval(t_clamped)
        x, dx, ddx, dddx = self._x.evaluate(t_clamped, i)
        y, dy, ddy, dddy = self._y.evaluate(t_clamped, i)
        if t_clamped != t_s:
            dx = dy = ddx = ddy = dddx = dddy = 0.0
        return curve_sample(t_s, (x, y, dx, dy, ddx, ddy, dddx, dddy),
                            self._chord_headings[i])


class Excitation(Trajectory):
    """Chirps in v and w around a slow circle, for identifying the dynamics (``identify``).

    v(t) = v_mean + v_amplitude sin(phase_v(t)) stays positive (Kanayama's law needs
    v_r > 0); w(t) = w_mean + w_amplitude sin(phase_w(t)) swings through both signs, so that
    each wheel runs forwards and backwards. Each phase is a chirp whose frequency rises
    linearly from ``low_rad_s`` to ``high_rad_s`` (w's starting higher, so the two never move in
    step). The mean turn curls the path up: it stays within about a metre of the start. The
    pose is integrated once, at construction (RK4 at 1 ms), and interpolated; amplitudes that
    would take the robot farther than ``floor_radius_m`` from its start are refused.
    """

    default_start_pose: Pose = (0.0, 0.0, 0.0)

    def __init__(self, duration_s: float = 60.0, v_mean_m_s: float = 0.15,
                 v_amplitude_m_s: float = 0.1, w_mean_rad_s: float = 0.5,
                 w_amplitude_rad_s: float = 0.8, low_rad_s: float = 0.4,
                 high_rad_s: float = 3.0, floor_radius_m: float = 1.0):
        check_positive('Excitation', 'duration_s', duration_s)
        check_positive('Excitation', 'floor_radius_m', floor_radius_m)
        check_range('Excitation', 'v_amplitude_m_s', v_amplitude_m_s, 0.0, v_mean_m_s,
                    high_open=True)
        check_positive('Excitation', 'w_amplitude_rad_s', w_amplitude_rad_s)
        check_range('Excitation', 'low_rad_s', low_rad_s, 0.0, high_rad_s, low_open=True)
        self._duration = duration_s
        self._v0, self._v = v_mean_m_s, v_amplitude_m_s
        self._w0, self._w = w_mean_rad_s, w_amplitude_rad_s
        self._low, self._high = low_rad_s, high_rad_s
        grid = 1e-3
        count = int(math.ceil(duration_s / grid)) + 1
        self._grid = grid
        xs, ys, thetas = [0.0], [0.0], [0.0]
        x = y = theta = 0.0

        def rates(t, theta_now):
            v, w = self._speeds(t)[:2]
            return v * math.cos(theta_now), v * math.sin(theta_now), w
        for k in range(count - 1):
            t = k * grid
            a = rates(t, theta)
            b = rates(t + grid / 2, theta + grid / 2 * a[2])
            c = rates(t + grid / 2, theta + grid / 2 * b[2])
            d = rates(t + grid, theta + grid * c[2])
            x += grid / 6 * (a[0] + 2 * b[0] + 2 * c[0] + d[0])
            y += grid / 6 * (a[1] + 2 * b[1] + 2 * c[1] + d[1])
            theta += grid / 6 * (a[2] + 2 * b[2] + 2 * c[2] + d[2])
            xs.append(x)
            ys.append(y)
            thetas.append(theta)
        self._poses = (xs, ys, thetas)
        reach = max(math.hypot(x_i, y_i) for x_i, y_i in zip(xs, ys))
        if reach > floor_radius_m:
            raise TrajectoryError(
                f'Excitation: with these amplitudes the robot goes {reach:.2f} m from its start, '
                f'beyond floor_radius_m = {floor_radius_m:g}; raise w_mean_rad_s or lower '
                'v_mean_m_s')

    def _phase(self, t: float, start: float) -> Tuple[float, float, float]:
        rise = (self._high - start) / self._duration
        return start * t + 0.5 * rise * t * t, start + rise * t, rise

    def _speeds(self, t: float) -> Tuple[float, float, float, float]:
        phase_v, rate_v, _ = self._phase(t, self._low)
        phase_w, rate_w, _ = self._phase(t, 1.7 * self._low)
        return (self._v0 + self._v * math.sin(phase_v), self._w0 + self._w * math.sin(phase_w),
                self._v * rate_v * math.cos(phase_v), self._w * rate_w * math.cos(phase_w))

    @property
    def duration_s(self) -> float:
        """As given."""
        return self._duration

    def sample(self, t_s: float) -> ReferenceSample:
        """Give the reference at ``t_s`` (at rest on the end pose after the end)."""
        t = min(max(t_s, 0.0), self._duration)
        position = t / self._grid
        k = min(int(position), len(self._poses[0]) - 2)
        f = position - k
        x, y, theta = (p[k] + f * (p[k + 1] - p[k]) for p in self._poses)
        if t != t_s:
            return ReferenceSample(t_s, x, y, wrap_angle(theta), 0.0, 0.0, 0.0, 0.0)
        v, w, v_dot, w_dot = self._speeds(t)
        return ReferenceSample(t_s, x, y, wrap_angle(theta), v, w, v_dot, w_dot)


class UmbmarkSquare(Trajectory):
    """UMBmark's square (Borenstein and Feng, 1995), from its first corner and back to it.

    Each side is driven straight, with a stop and a 90 degree turn in place at each corner.
    Driven clockwise and counter-clockwise, it separates the two systematic odometry errors:
    unequal wheel diameters curve both directions alike, a wrong track over- or under-turns
    each the other way. The robot starts at (0, 0) heading +x, on the path.
    """

    default_start_pose: Pose = (0.0, 0.0, 0.0)

    def __init__(self, side_m: float = 2.0, clockwise: bool = False, speed_m_s: float = 0.25,
                 turn_time_s: float = 4.0, ramp_s: float = 1.0):
        check_positive('UmbmarkSquare', 'side_m', side_m)
        check_positive('UmbmarkSquare', 'speed_m_s', speed_m_s)
        self.side_m = side_m
        self.clockwise = clockwise
        self._square = Square(side_m, side_m / speed_m_s + ramp_s, turn_time_s, ramp_s)

    @property
    def duration_s(self) -> float:
        """Four sides and four turns."""
        return self._square.duration_s

    def sample(self, t_s: float) -> ReferenceSample:
        """Give the reference at ``t_s``; clockwise is the square mirrored in the x axis."""
        sample = self._square.sample(t_s)
        if not self.clockwise:
            return sample
        return ReferenceSample(sample.t_s, sample.x_m, -sample.y_m,
                               wrap_angle(-sample.theta_rad), sample.v_m_s, -sample.w_rad_s,
                               sample.v_dot_m_s2, -sample.w_dot_rad_s2)


class Cut(Trajectory):
    """Another trajectory run for ``duration_s`` instead of its own length.

    Shorter: it ends there. Longer: the reference rests at the end, as every trajectory
    here does past its end.
    """

    def __init__(self, trajectory: Trajectory, duration_s: float):
        check_positive('Cut', 'duration_s', duration_s)
        self.trajectory = trajectory
        self._duration_s = float(duration_s)
        self.default_start_pose = trajectory.default_start_pose

    @property
    def duration_s(self) -> float:
        """Length of the run [s]."""
        return self._duration_s

    def sample(self, t_s: float) -> ReferenceSample:
        """Give the wrapped trajectory's reference at ``t_s``."""
        return self.trajectory.sample(t_s)


class TurnInPlace(Trajectory):
    """Stand at (x, y) and turn from one heading to another: a raised-cosine turn rate."""

    def __init__(self, x_m: float, y_m: float, from_rad: float, to_rad: float,
                 duration_s: float):
        self._x, self._y, self._from = x_m, y_m, from_rad
        self._turn = SmoothProfile(to_rad - from_rad, duration_s, duration_s / 2.0)
        self.default_start_pose = (x_m, y_m, wrap_angle(from_rad))

    @property
    def duration_s(self) -> float:
        """Length of the turn [s]."""
        return self._turn.duration_s

    def sample(self, t_s: float) -> ReferenceSample:
        """Give the reference at ``t_s``: turning on the spot (v = 0)."""
        angle, rate, accel = self._turn.at(t_s)
        return ReferenceSample(t_s, self._x, self._y, wrap_angle(self._from + angle), 0.0,
                               rate, 0.0, accel)


class Backward(Trajectory):
    """Another trajectory's path driven with the robot turned around: it backs along it.

    The tracked point goes where it went, at the same times; the heading is the other's
    plus pi, the speed and its rate change sign, the turn rate and its rate do not (the
    heading turns as the path does). kanayama.py's law tracks it stably (its heading gain
    takes the speed's sign).
    """

    def __init__(self, trajectory: Trajectory):
        self.trajectory = trajectory
        x, y, theta = trajectory.default_start_pose
        self.default_start_pose = (x, y, wrap_angle(theta + math.pi))

    @property
    def duration_s(self) -> float:
        """The other trajectory's length [s]."""
        return self.trajectory.duration_s

    def sample(self, t_s: float) -> ReferenceSample:
        """Give the other trajectory's reference at ``t_s``, turned around."""
        ahead = self.trajectory.sample(t_s)
        return ahead._replace(theta_rad=wrap_angle(ahead.theta_rad + math.pi),
                              v_m_s=-ahead.v_m_s, v_dot_m_s2=-ahead.v_dot_m_s2)
