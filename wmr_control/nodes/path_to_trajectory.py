"""path_to_trajectory: a planner's path (nav_msgs/Path on ``plan``) timed into a trajectory.

Subscribes ``plan`` (nav_msgs/Path: poses only, any spacing, e.g. Nav2's planner server's)
and publishes ``trajectory`` (trajectory_msgs/MultiDOFJointTrajectory, what
kinematic_controller reads) timed to be the fastest the robot follows (core/path_timing.py:
corners rounded within ``corner``, the model's wheel speeds and torques at (1 - ``margin``)
of the battery voltage, no wheel's ground contact accelerating by more than ``max_accel``),
and the timed path as ``reference_path`` (nav_msgs/Path, latched).

A plan that reverses (cusps: Nav2 Smac's with reverse allowed) is driven forward and backing
as its poses' headings say, stopping at each cusp (core/path_timing.py, plan_pieces); a
plan without cusps is driven forward whatever its headings. A plan whose orientations are
all the identity (or zero), or all but the last (NavFn's: the goal's heading only), has no
headings along the way: it is driven in one piece, corners rounded, a turn back on itself
refused. Where the last pose has a heading (the goal's), the robot turns on the spot at
the end to face it; a plan of identities only ends facing where its path leads.

A new plan replaces the trajectory from where the reference is when the plan is out, at its
speed (timing takes a while, and the reference moves on meanwhile: the plan joins it ahead,
by twice what the last timing cost, and a little more; the first plan, or one after the last
is done, starts a little after it is out; the timing runs on a thread of its own, a plan
that comes meanwhile is timed next, the newest only): the new one starts at that reference
point with a straight along its direction of travel (1.4 ``corner`` long, behind the robot
if it is backing), so the robot's reference does not jump; the plan's poses up to the one
nearest the present point, and those after it within the straight (or ``rejoin``) of it, are
dropped (a planner's plan starts where the robot is). Where the reference is at rest
(turning on the spot, or at the end of the last plan where the new one starts) the plan
starts there, the robot turned to it first. A plan in a frame other than ``frame_id`` is
refused (this node does no TF lookup: give the plan in the odometry's frame), as is an empty
one.

A replan on arrival (a planner replans on the way, Nav2's navigator once a second: near the
goal its plan leads from the robot to the goal the trajectory already ends at, every pose of
it within the lead-in's reach of that goal, the robot too) is not timed anew, whose lead-in
straight would overshoot the goal: the trajectory held is kept to, and said.
"""

from concurrent.futures import Future, ThreadPoolExecutor
import math
import sys
from typing import List, Optional, Tuple

from nav_msgs.msg import Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_control.core.path_timing import MAX_ACCEL_M_S2, timed_plan, TimedPlan, turn_to
from wmr_control.core.trajectories import ReferenceSample, Trajectory
from wmr_control.errors import TrajectoryError
from wmr_control.ros import params as ros_params
from wmr_control.ros.convert import path_message, quaternion_to_yaw, trajectory_message
from wmr_control.ros.runtime import LATCHED_QOS, lean_publisher, lean_subscription, run_node

#: How long the trajectory holds the goal at rest after its end [s].
REST_TAIL_S = 1.0
#: A replan's goal heading within this of the trajectory's end is the same goal [rad].
SAME_HEADING_RAD = 0.01
#: A replan joins the reference twice the last timing's cost ahead and this much more, and
#: a plan from rest starts this long after it is out: the way of the trajectory to the
#: kinematic controller [ns].
JOIN_MARGIN_NS = 50_000_000

SPECS = [
    ros_params.Spec('corner', 0.3, 'corners are rounded within this distance [m]', 1e-3, 10.0),
    ros_params.Spec('margin', 0.25, 'share of the battery voltage left to the feedback', 0.0,
                    0.95),
    ros_params.Spec('max_v', 0.0, 'speed limit [m/s]; 0: what the motors sustain', 0.0, 100.0),
    ros_params.Spec('max_accel', MAX_ACCEL_M_S2, "grip: no wheel's ground contact accelerates "
                    'more than this along or across the path [m/s^2]; 0: the motors alone',
                    0.0, 100.0),
    ros_params.Spec('rate', 100.0, 'trajectory points per second [Hz]', 1.0, 1000.0),
    ros_params.Spec('rejoin', 0.1, "a new plan's poses this close to the present reference "
                    'point are dropped [m]', 0.0, 10.0),
    ros_params.Spec('frame_id', 'odom', 'the frame plans must be in (that of the odometry)'),
    ros_params.FRAME_PREFIX,
] + ros_params.ROBOT_SPECS + ros_params.MOTOR_SPECS


class PathToTrajectory(Node):
    """Times each plan and publishes it as the trajectory."""

    def __init__(self, **kwargs):
        super().__init__('path_to_trajectory', **kwargs)
        ros_params.declare(self, SPECS)
        self.values = ros_params.values(self, SPECS)
        self.robot = ros_params.robot_params(self.values)
        self.motor = ros_params.motor_params(self.values)
        self.frame_id = self.values['frame_prefix'] + self.values['frame_id']
        self.current: Optional[Tuple[int, Trajectory]] = None  # (start stamp, trajectory)
        # The one before, still what the robot follows until the current one's start.
        self._before: Optional[Tuple[int, Trajectory]] = None
        self._timing_ns = 0           # what timing the last plan cost, on the node's clock
        self.late = 0                 # replans out after the point they join at
        self.plans = 0
        self.refused = 0
        self.kept = 0                   # replans on arrival: the trajectory held kept to
        self.add_on_set_parameters_callback(ros_params.validating_callback(
            self, SPECS, self._check_change, lambda _: None))

        self.trajectory_publisher = lean_publisher(self, MultiDOFJointTrajectory, 'trajectory',
                                                   LATCHED_QOS)
        self.path_publisher = lean_publisher(self, Path, 'reference_path', LATCHED_QOS)
        lean_subscription(self, Path, 'plan', self.plan_callback, 10)
        # Plans are timed on a thread of their own: meanwhile the executor goes on, and with
        # it the node's clock (simulated time comes in on /clock, through the executor).
        self._timing = ThreadPoolExecutor(max_workers=1, thread_name_prefix='plan-timing')
        self._job: Optional[Tuple[Future, Path]] = None
        self._next: Optional[Path] = None   # the newest plan that came during a timing
        self.timed_timer = self.create_timer(0.005, self.timed_callback,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))

    @staticmethod
    def _check_change(values) -> None:
        raise ValueError('path_to_trajectory parameters are read at start; restart the node '
                         'to change them')

    def plan_callback(self, msg: Path) -> None:
        """Take a plan: timed at once on the timing thread, or after the one being timed."""
        if self._job is not None:
            self._next = msg                  # the newest wins: a planner replans anyway
            return
        now = self.get_clock().now().nanoseconds
        try:
            if self._arriving(self._plan_poses(msg), now):
                self._keep(msg)
                return
        except TrajectoryError as error:
            self._refuse(error)
            return
        self._job = (self._timing.submit(self._timed_on_time, msg, now), msg)

    def _refuse(self, error: TrajectoryError) -> None:
        self.refused += 1
        self.get_logger().error(f'plan refused: {error}')

    def _keep(self, msg: Path) -> None:
        self.kept += 1
        self.get_logger().info(
            f'plan of {len(msg.poses)} poses kept to: it ends where the trajectory does, '
            'and the robot is nearly there')

    def timed_callback(self) -> None:
        """Publish a plan once timed (at its join, or from now if none moved), or keep to one."""
        if self._job is None or not self._job[0].done():
            return
        (job, msg), self._job = self._job, None
        try:
            timed = job.result()
        except TrajectoryError as error:
            self._refuse(error)
        else:
            if timed is None:
                self._keep(msg)
            else:
                self._publish(msg, *timed)
        if self._next is not None:
            waiting, self._next = self._next, None
            self.plan_callback(waiting)

    def _publish(self, msg: Path, start: Optional[int], trajectory: Trajectory) -> None:
        """Publish a timed plan: from ``start``, or (None) once it has reached the controller."""
        if start is None:        # from rest
            start = self.get_clock().now().nanoseconds + JOIN_MARGIN_NS
        self.plans += 1
        self._before, self.current = self.current, (start, trajectory)
        self.trajectory_publisher.publish(trajectory_message(
            self._samples(trajectory), start, self.frame_id))
        self.path_publisher.publish(path_message(trajectory.path(0.1), start,
                                                 self.frame_id))
        self.get_logger().info(
            f'plan of {len(msg.poses)} poses: {trajectory.length_m:.2f} m in '
            f'{trajectory.duration_s:.2f} s, up to {trajectory.peak_speed_m_s:.2f} m/s')

    def stop(self) -> None:
        """On shutdown: drop what waits to be timed (the thread ends with the timing)."""
        self._timing.shutdown(wait=False, cancel_futures=True)

    def _timed_on_time(self, msg: Path, received_ns: int
                       ) -> Optional[Tuple[Optional[int], Trajectory]]:
        """Time the plan so that the reference never jumps: give (start stamp, trajectory).

        On the timing thread. Timing takes a while (a long path, a busy host), and the
        reference moves on meanwhile. Where none moves (the first plan, or the last one
        done), t = 0 is JOIN_MARGIN_NS after the plan is out (start None). Else the plan joins the
        reference where it will be twice the last timing's cost ahead, and starts there; if
        the timing took longer, it is done again from further ahead, once: twice what it
        cost, on the node's clock or the host's, the longer (a simulated clock may have run
        slow or stood still during it, then run at real time). None: where it joins, the
        plan is a replan on arrival (the robot is nearly at its goal), kept to.
        """
        clock = self.get_clock()
        if not self._moving(received_ns):
            trajectory = self._timed(msg, received_ns)
            self._timing_ns = clock.now().nanoseconds - received_ns
            return None, trajectory
        plan = self._plan_poses(msg)
        ahead_ns = 2 * self._timing_ns + JOIN_MARGIN_NS
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        for _ in range(2):
            begun, steady_begun = clock.now().nanoseconds, steady.now().nanoseconds
            join = begun + ahead_ns
            # Joined later than it came, the lead-in may reach the goal: kept to, then.
            if self._arriving(plan, join):
                return None
            trajectory = self._timed(msg, join)
            done = clock.now().nanoseconds
            self._timing_ns = done - begun
            if done + JOIN_MARGIN_NS <= join:
                return join, trajectory
            ahead_ns = 2 * max(self._timing_ns, steady.now().nanoseconds - steady_begun) \
                + JOIN_MARGIN_NS
        self.late += 1
        self.get_logger().warning(
            f'timing the plan took {self._timing_ns * 1e-9:.2f} s, longer than foreseen '
            'twice: it joins the reference late, which jumps')
        return join, trajectory

    def _moving(self, now_ns: int) -> bool:
        """Tell whether a trajectory is under way at ``now_ns`` (not done, or not yet begun)."""
        if self.current is None:
            return False
        start, trajectory = self.current
        return (now_ns - start) * 1e-9 < trajectory.duration_s

    def _timed(self, msg: Path, now_ns: int) -> Trajectory:
        """Time the plan from the present reference: led in if moving, turned if at rest."""
        poses, v_start, start_heading = self._poses(msg, now_ns)
        if len(poses) == 1:
            # At rest on the plan's goal: only its heading is left to turn to.
            x, y, heading = poses[0]
            turn = turn_to(x, y, start_heading, heading, self.robot, self.motor,
                           float(self.values['max_accel']), float(self.values['margin'])
                           ) if math.isfinite(heading) else None
            if turn is None:
                raise TrajectoryError('the plan ends where the robot stands (within rejoin), '
                                      'facing its way or with no heading: nothing to drive')
            return TimedPlan([turn])
        return timed_plan(poses, self.robot, self.motor, float(self.values['corner']),
                          float(self.values['margin']), float(self.values['max_v']),
                          abs(v_start), source='plan',
                          max_accel_m_s2=float(self.values['max_accel']),
                          backing=v_start < 0.0, start_heading_rad=start_heading)

    def _plan_poses(self, msg: Path) -> List[Tuple[float, float, float]]:
        """Give the plan's (x, y, heading) as it is, headings nan where it gives none."""
        frame = msg.header.frame_id or self.frame_id
        if frame != self.frame_id:
            raise TrajectoryError(f"the plan is in frame '{frame}', not '{self.frame_id}': "
                                  'give it in the odometry frame (this node does no TF '
                                  'lookup), or set frame_id')
        if not msg.poses:
            raise TrajectoryError('the plan has no poses')
        # A planner that gives no headings along the way (NavFn) leaves those orientations
        # at the identity (or all zero) and gives the goal's in the last pose: then the
        # way has none (no cusp is guessed from them), and the goal keeps its own.
        headings = [quaternion_to_yaw(pose.pose.orientation) for pose in msg.poses]
        if not any(_turned(pose.pose.orientation) for pose in msg.poses[:-1]):
            headings[:-1] = [math.nan] * (len(headings) - 1)
            if not _turned(msg.poses[-1].pose.orientation):
                headings[-1] = math.nan
        return [(pose.pose.position.x, pose.pose.position.y, heading)
                for pose, heading in zip(msg.poses, headings)]

    def _reach_m(self) -> float:
        """Give how near the present point a new plan's poses are passed [m]: the lead-in."""
        return max(1.4 * float(self.values['corner']), float(self.values['rejoin']))

    def _arriving(self, plan: List[Tuple[float, float, float]], now_ns: int) -> bool:
        """Tell whether ``plan`` is a replan on arrival at the goal the trajectory ends at.

        A planner replans on the way (Nav2's navigator once a second), and arriving its plan
        leads from the robot to the goal the trajectory held already ends at (within
        ``rejoin``, the same heading if it gives one): the present reference within the
        lead-in's reach of that end, and so every pose of the plan from the one nearest the
        present reference on (those before it the robot has passed since it was planned).
        Timed anew from the present reference, its lead-in straight would pass the goal; the
        trajectory held is kept instead. (A plan that goes elsewhere first, a loop back to
        where the robot stands, is no such replan.)
        """
        if self.current is None:
            return False
        start, trajectory = self.current
        end = trajectory.sample(trajectory.duration_s)
        x, y, heading = plan[-1]
        if math.hypot(x - end.x_m, y - end.y_m) > float(self.values['rejoin']):
            return False
        if math.isfinite(heading) and abs(math.remainder(
                heading - end.theta_rad, 2.0 * math.pi)) > SAME_HEADING_RAD:
            return False
        reach = self._reach_m()
        present = trajectory.sample(min(max((now_ns - start) * 1e-9, 0.0),
                                        trajectory.duration_s))
        if math.hypot(present.x_m - end.x_m, present.y_m - end.y_m) > reach:
            return False
        distances = [math.hypot(x - present.x_m, y - present.y_m) for x, y, _ in plan]
        ahead = plan[distances.index(min(distances)):]
        return all(math.hypot(x - end.x_m, y - end.y_m) <= reach for x, y, _ in ahead)

    def _poses(self, msg: Path, now_ns: int
               ) -> Tuple[List[Tuple[float, float, float]], float, float]:
        """Give the plan's (x, y, heading) from the present reference, its speed and heading.

        The heading is nan unless the reference is at rest (turning on the spot at a cusp or
        the goal, or at the end of the last plan where the new one starts): then the plan
        starts there, turned to first.
        """
        poses = self._plan_poses(msg)
        present = self._present(now_ns, poses[0])
        if present is None:
            return poses, 0.0, math.nan
        rejoin = float(self.values['rejoin'])
        # The plan's poses up to the one nearest the present point are behind the robot, and
        # those within the lead-in (or `rejoin`) of it are passed by it.
        distances = [math.hypot(x - present.x_m, y - present.y_m) for x, y, _ in poses]
        nearest = distances.index(min(distances))
        if abs(present.v_m_s) < 1e-9:
            # At rest (turning on the spot): no lead-in, which would leave the goal; on from
            # the present point, turned to the plan first. Its heading there is the robot's
            # where the plan gives headings on the way (for plan_pieces), else none.
            ahead = _beyond(poses[nearest + 1:], distances[nearest + 1:], rejoin)
            given = all(math.isfinite(heading) for _, _, heading in poses[:-1])
            here = (present.x_m, present.y_m, present.theta_rad if given else math.nan)
            if not ahead:
                return [(present.x_m, present.y_m, poses[-1][2])], 0.0, present.theta_rad
            return [here] + ahead, 0.0, present.theta_rad
        # On from the present reference point, along its direction of travel (no jump in
        # position or heading), at its speed; the plan's poses it has already reached are
        # dropped. The lead-in straight is long enough that the smoothing keeps its heading
        # at the start (4/3 corner, see core/path_timing.py), and the turn towards the plan
        # is rounded like any corner. Backing, the lead-in goes behind the robot: its poses
        # carry the robot's heading, so plan_pieces backs along it.
        step = 1.4 * float(self.values['corner'])
        travel = present.theta_rad + (math.pi if present.v_m_s < 0.0 else 0.0)
        lead = [(present.x_m, present.y_m, present.theta_rad),
                (present.x_m + step * math.cos(travel), present.y_m + step * math.sin(travel),
                 present.theta_rad)]
        reach = self._reach_m()
        ahead = _beyond(poses[nearest + 1:], distances[nearest + 1:], reach)
        if not ahead and distances[-1] > rejoin:
            ahead = [poses[-1]]                  # the goal itself, nearer than the lead-in
        return lead + ahead, present.v_m_s, math.nan

    def _present(self, now_ns: int,
                 first: Tuple[float, float, float]) -> Optional[ReferenceSample]:
        """Give the reference now, None if there is none to go on from.

        Once the last plan is done its end, at rest, where the new plan starts (``first``
        within ``rejoin`` of it); else None: the robot may have been driven away since (a
        teleop), and the plan, a planner's from where the robot is, starts from rest.
        """
        if self.current is None:
            return None
        start, trajectory = self.current
        if now_ns < start and self._before is not None:
            start, trajectory = self._before     # a replan joins later: the robot is on this
        t = max((now_ns - start) * 1e-9, 0.0)
        if t < trajectory.duration_s:
            return trajectory.sample(t)
        end = trajectory.sample(trajectory.duration_s)
        if math.hypot(first[0] - end.x_m, first[1] - end.y_m) > float(self.values['rejoin']):
            return None
        return end._replace(v_m_s=0.0, w_rad_s=0.0)

    def _samples(self, trajectory: Trajectory) -> List[ReferenceSample]:
        period = 1.0 / float(self.values['rate'])
        count = int(math.floor((trajectory.duration_s + REST_TAIL_S) / period)) + 1
        samples = []
        for k in range(count):
            sample = trajectory.sample(k * period)
            if k * period >= trajectory.duration_s:
                sample = sample._replace(v_m_s=0.0, w_rad_s=0.0, v_dot_m_s2=0.0,
                                         w_dot_rad_s2=0.0)
            samples.append(sample)
        return samples


def _beyond(poses: List[Tuple[float, float, float]], distances: List[float],
            reach_m: float) -> List[Tuple[float, float, float]]:
    """Give the poses from the first beyond ``reach_m`` of the present point on.

    Those before it are passed; a later one as near (a plan that loops back to where the
    robot is) is kept.
    """
    for index, distance in enumerate(distances):
        if distance > reach_m:
            return poses[index:]
    return []


def _turned(orientation) -> bool:
    """Tell whether a quaternion gives a heading: not the identity, nor all zero."""
    return bool(orientation.z or orientation.x or orientation.y)


def main(args=None) -> int:
    """Run the path_to_trajectory node."""
    return run_node(PathToTrajectory, args)


if __name__ == '__main__':
    sys.exit(main())
