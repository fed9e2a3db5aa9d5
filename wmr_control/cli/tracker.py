"""tracker: the whole pipeline in one process, from the reference to the (simulated) wheels.

    tracker --ros-args -p trajectory:=figure8 -p config:=c -p duration:=30.0 -p json:=out.json

Runs trajectory_publisher, kinematic_controller, dynamic_controller (configurations b, c) and
the back end (``backend: sim``: sim_plant, on simulated time) on one executor (make_executor),
shows progress, stops by itself at the end of the trajectory, prints the metrics of
``study run`` (computed from the topics: tracking_error, wheel_torque, and the dynamic
controller's counters) and optionally writes the same JSON. SIGINT or SIGTERM stop it early:
zero torque is commanded first, and it exits 0. A wheel fault that the back end's feedback
supervisor finds ends the run too (the motors already at zero), and it exits 1 naming it.

Parameters of the pipeline's nodes come from ``params_file`` (or ``--ros-args --params-file``)
in the usual ``/**`` or ``node_name: ros__parameters:`` form; the tracker's own parameters win.
A key that no node of the run declares is refused on every path (exit 2, closest name given).
The pipeline's assembly and those checks are cli/pipeline.py's; this module runs it and
reports on it.
"""

import json
import math
from pathlib import Path
import sys
import time
from typing import Any, Dict, List, Optional, Tuple

from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from wmr_control.cli.pipeline import check_overrides, load_params_file, Pipeline
from wmr_control.cli.progress import Progress
from wmr_control.cli.report import plot_summary
from wmr_control.cli.study import check_writable, print_metrics
from wmr_control.core.kanayama import tracking_error
from wmr_control.core.metrics import tracking_metrics, true_pose_metrics
from wmr_control.core.pose_fusion import compose, poses_at, transform_between
from wmr_control.core.robot import offset_pose, TRACKED_POINTS
from wmr_control.core.trajectories import Trajectory
from wmr_control.errors import WmrError
from wmr_control.nodes.recorder import recording_spinner
from wmr_control.ros import params as ros_params, scheduling
from wmr_control.ros.convert import external_pose, odometry_pose, POSE_TYPES, stamp_to_ns
from wmr_control.ros.runtime import (FollowingSubscription, init_context, lean_subscription,
                                     signals_stop, spin_nodes, start_error_message,
                                     StopRequest)
from wmr_sim.closed_loop import MEASUREMENTS

BACKENDS = ('sim', 'serial')
#: An external true pose may have gaps up to this long [s]; beyond it no true_* metrics.
TRUE_POSE_GAP_S = 0.25
#: On a robot, t = 0 this long after every node hears the others and the link is up [s]
#: (the first samples go out `lookahead` before it), when that is sooner than start_delay.
START_MARGIN_S = 0.5

SPECS = [
    scheduling.REALTIME_PRIORITY,
    ros_params.Spec('trajectory', 'figure8', 'square, figure8, circle, excitation (for '
                    'identify), csv:FILE (timed waypoints t,x,y) or path:FILE (waypoints x,y, '
                    'timed to be the fastest the motors follow)'),
    ros_params.Spec('config', 'c', 'a: ideal velocity plant; b: kinematic only (motor '
                    'inversion); c: kinematic + computed torque; d: c learning its model',
                    choices=('a', 'b', 'c', 'd')),
    ros_params.Spec('duration', 0.0, 'seconds to run; 0: the whole trajectory', 0.0, 1e6),
    ros_params.Spec('rate', 100.0, 'control rate [Hz]', 1.0, 1000.0),
    ros_params.Spec('real_time_factor', 1.0, 'simulated seconds per wall second; 0: as fast '
                    'as possible', 0.0, 1000.0),
    ros_params.Spec('backend', 'sim', 'sim: sim_plant; serial: the Arduino robot through '
                    'serial_bridge', choices=BACKENDS),
    ros_params.Spec('port', '/dev/ttyACM0', "backend serial: the Arduino's serial port"),
    ros_params.Spec('start_delay', 3.0, "backend serial: seconds from the trajectory's build "
                    'to its t = 0 at most (time to connect); 0.5 s after every node hears the '
                    'others and the serial link is up, if that is sooner', 0.0, 600.0),
    ros_params.Spec('json', '', 'write {config, metrics} to this file; empty: do not'),
    ros_params.Spec('viewer', 0, 'serve a live view for Foxglove on this port '
                    '(ws://localhost:PORT, with config/foxglove_layout.json); 0: none', 0, 65535),
    ros_params.Spec('plot', '', 'write a summary figure (PNG) of the run to this file: path '
                    'against reference, the error over time on a log scale, wheel duties; '
                    'empty: do not'),
    ros_params.Spec('record', '', 'record every pipeline topic into this new bag folder '
                    '(rosbag2 layout, MCAP); empty: do not'),
    ros_params.Spec('params_file', '', 'YAML parameters for the pipeline nodes'),
    ros_params.Spec('tracked_point', 'P', 'P (axle midpoint) or C (centre of mass)',
                    choices=TRACKED_POINTS),
    ros_params.Spec('time_scale', 1.0, 'figure8: stretch time by this factor', 1e-3, 1e3),
    ros_params.Spec('settle_time', 20.0, 'RMS and max errors are taken after this [s]', 0.0,
                    1e6),
    ros_params.Spec('start_pose', [0.0], 'x, y, theta of the tracked point at t = 0; '
                    "[] or [0.0]: the trajectory's default"),
    ros_params.Spec('measurement', 'truth', 'what odom reports: truth or encoder odometry',
                    choices=MEASUREMENTS),
    ros_params.Spec('seed', 0, 'seed of the sensor noise', 0, 2**31 - 1),
    ros_params.Spec('true_pose', '', "topic of the robot's true pose for the true_* metrics "
                    '(motion capture: PoseStamped, PoseWithCovarianceStamped or Odometry of '
                    'base_link), in any frame: it is aligned to the odometry at the start; '
                    "empty: sim_plant's ground_truth (backend sim), none (serial)"),
    ros_params.Spec('discovery_timeout', 10.0, 'wall seconds to wait for the nodes to see each '
                    'other before starting anyway', 0.1, 600.0),
]


class Tracker(Node):
    """Owns the run: builds the pipeline, listens to it, and judges it."""

    def __init__(self, **kwargs):
        super().__init__('tracker', **kwargs)
        ros_params.declare(self, SPECS)
        self.values = ros_params.values(self, SPECS)
        ros_params.check_choices(SPECS, self.values)
        self.file_params = (load_params_file(self.values['params_file'])
                            if self.values['params_file'] else {})
        # The trajectory_publisher's, once it is built (build_pipeline): one build, from
        # the parameters it has (timing a long path:FILE takes a while).
        self.trajectory: Optional[Trajectory] = None
        self.dt_ns = int(round(1e9 / float(self.values['rate'])))
        self.end_ns = 0
        self.done = False
        self.timed_out = False
        self._latest_ns = -1
        self.errors: Dict[int, tuple] = {}
        self.torques: Dict[int, tuple] = {}
        self.progress = Progress(f'tracker: {self.values["trajectory"]} '
                                 f'({self.values["config"]}, {self.values["tracked_point"]})')
        lean_subscription(self, Vector3Stamped, 'tracking_error', self.tracking_error_callback,
                          1000)
        lean_subscription(self, JointState, 'wheel_torque', self.wheel_torque_callback, 1000)
        # The torques the motors delivered: sim_plant's joint_states effort (a robot has no
        # torque sensor: with backend serial there are none, and none are reported).
        self.delivered: Dict[int, tuple] = {}
        lean_subscription(self, JointState, 'joint_states', self.joint_states_callback, 1000)
        # The simulated robot's true pose (sim_plant's ground_truth): the error on the floor,
        # reported beside the odometry's (which is all a real robot knows).
        self.true_poses: Dict[int, tuple] = {}
        # Or an external one (true_pose: motion capture), timed by its own stamps and
        # interpolated at the odometry's.
        self.true_samples: List[Tuple[int, tuple]] = []
        self._true_latest_ns = -1
        self._true_waited_from_ns: Optional[int] = None
        self.true_complete = False      # no more of them are taken
        if self.values['true_pose']:
            # Odometry first: it may be sim_plant's ground_truth, published in this process,
            # and one participant cannot hold a topic with two types.
            self.true_subscription = FollowingSubscription(
                self, self.values['true_pose'], POSE_TYPES, self.true_pose_callback, 1000,
                first=Odometry)
        elif self.values['backend'] != 'serial':
            lean_subscription(self, Odometry, 'ground_truth', self.ground_truth_callback, 1000)
        # For the summary figure (-p plot:=FILE) and the external true pose's alignment:
        # what the robot (its odometry) and the reference did.
        self.poses: Dict[int, tuple] = {}
        self.reference_poses: Dict[int, tuple] = {}
        self.duties: List[tuple] = []
        if self.values['plot'] or self.values['true_pose']:
            lean_subscription(self, Odometry, 'odom', self.odom_callback, 1000)
        if self.values['plot']:
            check_writable(self.values['plot'], 'plot')
            lean_subscription(self, Odometry, 'reference', self.reference_callback, QoSProfile(
                depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                reliability=ReliabilityPolicy.RELIABLE))
        # Which control steps drove a wheel at the duty limit (the worst second's share).
        self.saturated_at: Dict[int, bool] = {}
        self._torque_latest_ns: Optional[int] = None
        self._max_duty: Optional[float] = None
        lean_subscription(self, Float64MultiArray, 'wheel_duty', self.wheel_duty_callback, 1000)
        self.pipeline = Pipeline(self.context, self.values, self.file_params,
                                 given=getattr(self, '_parameter_overrides', {}))
        self.serial = self.pipeline.serial
        # Clock time of the trajectory's t = 0: sim time 0, or start_delay after the
        # trajectory_publisher is built (build_pipeline).
        self.t0_ns = 0
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._started_ns = self._steady.now().nanoseconds
        self.start_timer = self.create_timer(0.02, self.start_callback, clock=self._steady)

    # Building ---------------------------------------------------------------------------

    def build_pipeline(self) -> List[Node]:
        """Create the pipeline's nodes in this node's context (cli/pipeline.py)."""
        if self.serial and self.values['true_pose']:
            self.wait_for_true_pose()
        nodes = self.pipeline.build()
        self.trajectory = self.pipeline.trajectory
        self.t0_ns = self.pipeline.t0_ns
        self.end_ns = int(round(self.trajectory.duration_s * 1e9 / self.dt_ns)) * self.dt_ns
        check_overrides([self] + nodes)
        return nodes

    def wait_for_true_pose(self) -> None:
        """On a robot: hear the true-pose source before the run is timed (bounded wait).

        The run starts start_delay after the build whatever happens, and the first samples
        must cover its first step (the alignment is there). Finding a publisher and
        following its type takes a few graph checks, more than start_delay on a busy host.
        """
        deadline = time.monotonic() + float(self.values['discovery_timeout'])
        while not self.true_subscription.matched() and time.monotonic() < deadline:
            self.true_subscription.graph_callback()
            time.sleep(0.05)
        if not self.true_subscription.matched():
            self.get_logger().warning(
                f'true_pose {self.true_subscription.topic}: no publisher heard in '
                f'{self.values["discovery_timeout"]:g} s; starting anyway')

    # Running ----------------------------------------------------------------------------

    def start_callback(self) -> None:
        """Start the run once every node hears the others (bounded wait).

        On a robot (real time) the trajectory starts start_delay after its build whatever
        happens, or START_MARGIN_S after every node hears the others and the serial link is
        up with telemetry coming in, if that is sooner.
        """
        if self.serial:
            pipeline = self.pipeline
            now = self.get_clock().now().nanoseconds
            heard = not self.values['true_pose'] or self.true_subscription.matched()
            if now >= self.t0_ns - int(START_MARGIN_S * 1e9):
                self.start_timer.cancel()      # too late to start any sooner
            elif (heard and pipeline.bridge.link.connected
                  and pipeline.bridge.stats['telemetry'] > 0 and pipeline.connected()):
                self.start_timer.cancel()
                if pipeline.trajectory_publisher.start_at(now + int(START_MARGIN_S * 1e9)):
                    self.t0_ns = pipeline.t0_ns = pipeline.trajectory_publisher.start_ns
            return
        if self.pipeline.sim is None or self.pipeline.sim.started:
            self.start_timer.cancel()
            return
        waited = (self._steady.now().nanoseconds - self._started_ns) * 1e-9
        # An external true pose must be heard from the first step (a source of another type
        # than the first one read takes a graph check or two to follow).
        heard = not self.values['true_pose'] or self.true_subscription.matched()
        if (self.pipeline.connected() and heard) or \
                waited > float(self.values['discovery_timeout']):
            if waited > float(self.values['discovery_timeout']):
                self.get_logger().warning(f'nodes still not all connected after {waited:.1f} s; '
                                          'starting anyway')
            self.start_timer.cancel()
            self.pipeline.sim.start()

    def tracking_error_callback(self, msg: Vector3Stamped) -> None:
        """Keep one error sample per control step."""
        stamp = stamp_to_ns(msg.header.stamp) - self.t0_ns
        self._latest_ns = max(self._latest_ns, stamp)
        if 0 <= stamp <= self.end_ns and not self.done:
            self.errors[stamp] = (msg.vector.x, msg.vector.y, msg.vector.z)
            distance = math.hypot(msg.vector.x, msg.vector.y)
            self.progress(stamp / max(self.end_ns, 1),
                          f't = {stamp * 1e-9:7.2f} s  |e| = {distance:.4f} m')

    def wheel_torque_callback(self, msg: JointState) -> None:
        """Keep the commanded torques (right, left) by stamp."""
        if len(msg.effort) == 2 and not self.done:
            stamp = stamp_to_ns(msg.header.stamp) - self.t0_ns
            self.torques[stamp] = (msg.effort[1], msg.effort[0])
            self._torque_latest_ns = stamp

    def ground_truth_callback(self, msg: Odometry) -> None:
        """Keep the plant's true pose of P by stamp."""
        if not self.done:
            self.true_poses[stamp_to_ns(msg.header.stamp) - self.t0_ns] = odometry_pose(msg)

    def true_pose_callback(self, msg) -> None:
        """Keep the external true pose by its stamp (the source's time, as the odometry's).

        (A zero stamp is sim time 0 here, sim_plant's first ground truth, not "no stamp".)
        """
        if self.true_complete:
            return
        pose = external_pose(msg)
        if all(math.isfinite(value) for value in pose):
            stamp = stamp_to_ns(msg.header.stamp) - self.t0_ns
            self.true_samples.append((stamp, pose))
            self._true_latest_ns = max(self._true_latest_ns, stamp)

    def odom_callback(self, msg: Odometry) -> None:
        """Keep the robot's pose of P by stamp (for the summary figure)."""
        if not self.done:
            self.poses[stamp_to_ns(msg.header.stamp) - self.t0_ns] = odometry_pose(msg)

    def reference_callback(self, msg: Odometry) -> None:
        """Keep the reference pose by stamp (for the summary figure)."""
        self.reference_poses[stamp_to_ns(msg.header.stamp) - self.t0_ns] = odometry_pose(msg)

    def wheel_duty_callback(self, msg: Float64MultiArray) -> None:
        """Keep whether the step drove a wheel at the duty limit; the duties for the figure."""
        if len(msg.data) != 2 or self.done:
            return
        if self.values['plot'] and self._latest_ns >= 0:
            self.duties.append((self._latest_ns, msg.data[0], msg.data[1]))
        dynamic = self.pipeline.dynamic
        if dynamic is None or self._torque_latest_ns is None:
            return
        if self._max_duty is None:
            self._max_duty = float(dynamic.get_parameter('motor.max_duty').value)
        # dynamic_controller publishes a step's duty just after its stamped wheel_torque.
        stamp = self._torque_latest_ns
        self.saturated_at[stamp] = self.saturated_at.get(stamp, False) or \
            max(abs(msg.data[0]), abs(msg.data[1])) >= self._max_duty

    def plot(self, path: str) -> None:
        """Write the summary figure of what was heard: path, |e| (log scale), duties."""
        stamps = sorted(self.errors)
        errors = np.array([self.errors[stamp] for stamp in stamps]).reshape(-1, 3)
        offset = self.pipeline.com_offset_m() if self.values['tracked_point'] == 'C' else 0.0
        robot = np.array([offset_pose(self.poses[stamp], offset)[:2]
                          for stamp in sorted(self.poses) if 0 <= stamp <= self.end_ns])
        reference = np.array([self.reference_poses[stamp][:2]
                              for stamp in sorted(self.reference_poses)
                              if 0 <= stamp <= self.end_ns])
        duties = np.array(self.duties, dtype=float).reshape(-1, 3)
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        plot_summary(Path(path), f"tracker: {self.values['trajectory']}, config "
                     f"{self.values['config']}, tracked point {self.values['tracked_point']}",
                     np.array(stamps) * 1e-9, np.hypot(errors[:, 0], errors[:, 1]),
                     robot.reshape(-1, 2), reference.reshape(-1, 2), duties[:, 0] * 1e-9,
                     duties[:, 1:])

    def joint_states_callback(self, msg: JointState) -> None:
        """Keep sim_plant's delivered torques (right, left) by the stamp their step began."""
        if self.serial or len(msg.effort) != 2 or self.done:
            return
        # Its effort at stamp k is the mean over the step that ended at k: the torque the
        # command of stamp k - 1 delivered (the study logs it beside that command).
        self.delivered[stamp_to_ns(msg.header.stamp) - self.t0_ns - self.dt_ns] = (
            msg.effort[1], msg.effort[0])

    def finished(self) -> bool:
        """Tell whether the last step's error (and torque) is in; what comes after is ignored."""
        if self.serial and not self.done and self.get_clock().now().nanoseconds > \
                self.t0_ns + self.end_ns + 2_000_000_000:
            self.timed_out = True  # real time ran out without the robot's last step
            return True
        if not self.serial and not self.done and self._latest_ns > self.end_ns + 2_000_000_000:
            # Simulated time went on 2 s past the end without the last step's error, torque
            # or delivered torque (one lost on the way): end, and say so, not run for ever.
            self.timed_out = True
            return True
        if not self.done:
            # Simulation: the step at the end stamp. Real time: the first one past the end.
            if self.serial:
                last = max(self.errors) if self.errors else None
            else:
                last = self.end_ns
            reached = self.end_ns in self.errors or (self.serial and
                                                     self._latest_ns >= self.end_ns)
            delivering = self.pipeline.sim is not None and not self.pipeline.sim.kinematic
            self.done = reached and last is not None and (
                self.pipeline.dynamic is None or last in self.torques) and (
                not delivering or last in self.delivered)
        return self.done and self._true_pose_in()

    def _true_pose_in(self) -> bool:
        """Tell whether the external true pose (if any) has a sample at or past the last step.

        A pose source's samples come later than the odometry (a motion capture's latency, a
        localizer's filter): the run waits for one past its last step, TRUE_POSE_GAP_S at
        most, and then the true_* metrics are computed or it is said why not.
        """
        if not self.values['true_pose'] or self.true_complete:
            self.true_complete = True
            return True
        now = self._steady.now().nanoseconds
        if self._true_waited_from_ns is None:
            self._true_waited_from_ns = now
        self.true_complete = bool(
            self.timed_out or (self.errors and self._true_latest_ns >= max(self.errors))
            or now - self._true_waited_from_ns > TRUE_POSE_GAP_S * 1e9)
        return self.true_complete

    def metrics(self) -> Optional[Dict[str, Optional[float]]]:
        """Compute the study's metrics from what was heard (None if fewer than 2 samples)."""
        stamps = sorted(self.errors)
        if len(stamps) < 2:
            return None
        t = np.array(stamps) * 1e-9
        errors = np.array([self.errors[stamp] for stamp in stamps])
        commanded = delivered = None
        # Configuration a has no duty: never saturated.
        saturated = np.array([self.saturated_at.get(stamp, False) for stamp in stamps])
        if self.pipeline.dynamic is not None:
            commanded = np.array([self.torques.get(stamp, (math.nan, math.nan))
                                  for stamp in stamps])
        if self.pipeline.sim is not None and not self.pipeline.sim.kinematic:
            delivered = np.array([self.delivered.get(stamp, (math.nan, math.nan))
                                  for stamp in stamps])
        settle = min(float(self.values['settle_time']), t[-1])
        metrics = tracking_metrics(t, np.hypot(errors[:, 0], errors[:, 1]), errors[:, 2],
                                   delivered, saturated, settle,
                                   commanded_torques_N_m=commanded,
                                   resolution_m=self.pipeline.resolution_m())
        true_errors = self.true_errors(stamps)
        if true_errors is not None:
            metrics.update(true_pose_metrics(t, true_errors, settle, self.pipeline.resolution_m()))
        counters = self.pipeline.dynamic.counters if self.pipeline.dynamic is not None else None
        metrics['saturation_fraction'] = (
            counters['saturated'] / counters['commands'] if counters and counters['commands']
            else 0.0)
        return metrics

    def true_errors(self, stamps: List[int]) -> Optional[np.ndarray]:
        """Give the true pose's tracking errors (N, 3) at ``stamps`` (None without truth)."""
        if self.values['true_pose']:
            poses = self.external_true_poses(stamps)
        elif stamps and all(stamp in self.true_poses for stamp in stamps):
            poses = [self.true_poses[stamp] for stamp in stamps]
        else:
            poses = None
        if poses is None:
            return None
        offset = self.pipeline.com_offset_m() if self.values['tracked_point'] == 'C' else 0.0
        rows = []
        for stamp, pose in zip(stamps, poses):
            tracked = offset_pose(pose, offset) if offset else pose
            rows.append(tracking_error(tracked, self.trajectory.sample(stamp * 1e-9).pose))
        return np.array(rows)

    def external_true_poses(self, stamps: List[int]) -> Optional[List[tuple]]:
        """Give the external true pose at ``stamps``, in the odometry's frame; None (said) if not.

        Interpolated between its samples (none further apart than TRUE_POSE_GAP_S) and moved
        into the odometry's frame by the transform that makes the two agree at the first
        stamp, where the robot stands at its start: the source's frame may be any.
        """
        def timed(samples):
            ordered = sorted(samples)
            return [t * 1e-9 for t, _ in ordered], [pose for _, pose in ordered]
        at = [stamp * 1e-9 for stamp in stamps]
        true = poses_at(*timed(self.true_samples), at, TRUE_POSE_GAP_S)
        start = poses_at(*timed(self.poses.items()), at[:1], TRUE_POSE_GAP_S)
        if true is None or start is None:
            self.get_logger().warning(
                f'true_pose {self.true_subscription.topic}: its {len(self.true_samples)} poses '
                f'do not cover the run (from t = {at[0]:.2f} to {at[-1]:.2f} s, none more than '
                f'{TRUE_POSE_GAP_S:g} s apart): no true_* metrics')
            return None
        to_odometry = transform_between(true[0], start[0])
        return [compose(to_odometry, pose) for pose in true]

    def stop(self) -> None:
        """At the end of the run: say in the bag what the run was."""
        if self.pipeline.recorder is not None:
            record = self.record()
            config = record['config']
            config['complete'] = self.done
            # Which steps saturated: no topic stamps it (wheel_duty has no header).
            config['saturation_intervals_s'] = record['metrics']['saturation_intervals_s']
            config['com_offset_m'] = self.pipeline.com_offset_m()
            config['resolution_m'] = self.pipeline.resolution_m()
            self.pipeline.recorder.add_run_metadata({key: json.dumps(value)
                                                     for key, value in config.items()})

    def record(self) -> Dict[str, Any]:
        """{config, metrics} in the form `study run --json` writes."""
        values = self.values
        config = {'config': values['config'], 'tracked_point': values['tracked_point'],
                  'rate_hz': float(values['rate']), 'trajectory': values['trajectory'],
                  'time_scale': float(values['time_scale']),
                  'duration_s': self.end_ns * 1e-9,
                  'settle_time_s': float(values['settle_time']),
                  'measurement': values['measurement'],
                  # The simulated robot's (a params file may set it), else the tracker's.
                  'seed': int(self.pipeline.sim.get_parameter('seed').value
                              if self.pipeline.sim is not None else values['seed']),
                  'backend': values['backend'],
                  'real_time_factor': float(values['real_time_factor']),
                  'params_file': values['params_file'], 'record': values['record'],
                  'true_pose': values['true_pose'] or (
                      'ground_truth' if values['backend'] == 'sim' else ''),
                  'samples': len(self.errors)}
        return {'config': config, 'metrics': self.metrics()}


def main(args=None) -> int:
    """Entry point of `tracker`."""
    # The simulated robot is the clock of this run alone: `clock` in the tracker's namespace
    # (/clock without one), so several trackers in namespaces share a domain. A remapping of
    # the user's own comes first and wins.
    argv = list(sys.argv if args is None else args) + ['--ros-args', '-r', '/clock:=clock']
    try:
        context = init_context(argv)
    except WmrError as error:
        sys.stderr.write(f'tracker: error: {error}\n')
        return 2
    nodes: List[Node] = []
    tracker = None
    # A stop request from here on, also while the pipeline is built (ros_runtime.run_node).
    with signals_stop(StopRequest()) as stop:
        try:
            tracker = Tracker(context=context)
            nodes = [tracker] + tracker.build_pipeline()
        except (WmrError, ParameterException) as error:
            sys.stderr.write(f'tracker: error: {start_error_message(error)}\n')
            if tracker is not None:   # whatever was built before the error
                nodes = [tracker] + tracker.pipeline.nodes
                if tracker.pipeline.recorder is not None:
                    nodes.append(tracker.pipeline.recorder)
            for node in nodes:
                node.destroy_node()
            context.try_shutdown()
            return 2
        # Stop the producers of commands before the consumers, so the last command is zero.
        order = [node for node in nodes if node is not tracker] + [tracker]
        recorder = tracker.pipeline.recorder
        if recorder is not None:
            # A recording that fails stops the robot: no driving on while data is lost.
            recorder.on_failure = lambda reason: stop.set('a recording failure')
        latches = _stop_on_a_fault(tracker.pipeline, stop)
        # On a robot the loop asks for the CPU (the recorder's thread, started next, too);
        # a simulated robot's clock waits for the loop.
        scheduling.claim(tracker, on_real_time=tracker.values['backend'] == 'serial')
        background = ([recording_spinner(context, recorder)]
                      if recorder is not None else [])
        spin_nodes(context, order, stop=stop, until=tracker.finished, background=background)
    record = tracker.record()
    if stop.reason != 'done':
        sys.stderr.write(f'\ntracker: stopped by {stop.reason} after '
                         f'{len(tracker.errors)} control steps; zero torque was commanded\n')
    if record['metrics'] is not None:
        print_metrics(record['metrics'])
    if tracker.values['json']:
        Path(tracker.values['json']).write_text(json.dumps(record, indent=2) + '\n',
                                                encoding='utf-8')
    if tracker.values['plot']:
        tracker.plot(tracker.values['plot'])
    if recorder is not None and recorder.failed:
        sys.stderr.write(f'tracker: error: {recorder.failed}\n')
        return 1
    for latch in latches:
        if latch.fault is not None:
            sys.stderr.write(f'tracker: error: the motors were stopped: {latch.fault.message}\n')
            return 1
    if tracker.timed_out and not tracker.serial:
        sys.stderr.write('tracker: error: the simulation went 2 s past the end of the run '
                         "without the last step's tracking error, torque and delivered torque "
                         f'all heard ({len(tracker.errors)} control steps heard): a message '
                         'lost on the way (a loaded machine?)\n')
        return 1
    if tracker.timed_out:
        link = tracker.pipeline.bridge.link
        sys.stderr.write(f'tracker: error: the robot on {link.port} did not follow the run to '
                         f'its end ({len(tracker.errors)} control steps heard); link: '
                         f'{"up" if link.connected else "down: " + (link.last_error or "?")}\n')
        return 1
    return 0


def _stop_on_a_fault(pipeline, stop: StopRequest) -> list:
    """End the run when a latch stops the motors; give the FaultLatches watched.

    The back end's supervisor (a wheel fault) and dynamic_controller's (a host too late).
    """
    watched = [(getattr(pipeline.bridge or pipeline.sim, 'latch', None), 'a wheel fault'),
               (getattr(pipeline.dynamic, 'latch', None), 'a host too late')]
    for latch, why in watched:
        if latch is not None:
            latch.on_change = _stopping(latch, latch.on_change, stop, why)
    return [latch for latch, _ in watched if latch is not None]


def _stopping(latch, said, stop: StopRequest, why: str):
    """Give an on_change that says what ``said`` did, then ends the run at a fault."""
    def on_change():
        said()
        if latch.fault is not None:
            stop.set(why)
    return on_change


if __name__ == '__main__':
    sys.exit(main())
