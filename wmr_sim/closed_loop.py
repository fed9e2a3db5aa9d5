"""The study's closed loop, simulated with no ROS.

Reference -> Kanayama -> (dynamic controller) -> motors -> plant, sampled at ``rate_hz``
with the wheel command held over each period.

Configurations (the study's):
  a: Kanayama on an ideal velocity plant: the body velocities equal the command at once;
  b: Kanayama alone on the dynamic robot, (v_c, w_c) turned into duty by steady-state motor
     inversion, as an Arduino robot with no low-level controller runs it;
  c: Kanayama + computed torque on the dynamic robot (the paper's proposal);
  d: Kanayama + adaptive computed torque: the model's parameters learnt on line
     (core/adaptive.py), starting from the controllers' model.
"""

import collections
from dataclasses import asdict, dataclass, field
import math
from typing import Callable, Dict, Optional, Tuple

import numpy as np

from wmr_control.core.adaptive import (AdaptationGains, AdaptiveComputedTorque,
                                       SpeedResolution)
from wmr_control.core.computed_torque import (ComputedTorqueController, DynamicGains,
                                              SteadyStateInversion)
from wmr_control.core.kanayama import KanayamaController, KanayamaGains, tracking_error
from wmr_control.core.metrics import as_true, tracking_metrics
from wmr_control.core.motor import MotorParams
from wmr_control.core.odometry import EncoderOdometry
from wmr_control.core.pose_fusion import FusionParams, PoseCorrection
from wmr_control.core.robot import offset_pose, point_offset_m, Pose, RobotParams, wrap_angle
from wmr_control.core.supervisor import FeedbackSupervisor, WheelFault
from wmr_control.core.trajectories import Trajectory
from wmr_control.core.validation import check_non_negative, check_positive
from wmr_control.errors import InvalidParameterError
from wmr_sim.plant import EncoderParams, Plant, PlantParams, TrueGeometry, WiringFault

CONFIGS = ('a', 'b', 'c', 'd')
MEASUREMENTS = ('truth', 'encoders')
#: How ``simulate`` runs the loop: this module's Python (the reference), or the same
#: equations compiled with numba (wmr_sim/compiled.py; configurations b, c and d, the truth
#: fed back).
ENGINES = ('python', 'numba')

#: Columns of RunLog.samples, in order.
LOG_COLUMNS = ('t', 'x_ref', 'y_ref', 'theta_ref', 'v_ref', 'w_ref',
               'x', 'y', 'theta', 'v', 'w', 'v_cmd', 'w_cmd',
               'e_x', 'e_y', 'e_theta', 'tau_right', 'tau_left', 'duty_right', 'duty_left',
               'saturated', 'tau_right_delivered', 'tau_left_delivered',
               'measured_e_x', 'measured_e_y', 'measured_e_theta')
#: tau_right/left are what the controller commanded at t; *_delivered the mean torque the
#: motors gave over the period that followed (the plant's; NaN on the ideal plant). The pose
#: and e_* are the truth's; measured_e_* the error the controller saw (its odometry's: the
#: truth's with measurement truth).


@dataclass(frozen=True)
class ExternalPose:
    """An external pose (motion capture) of the true pose of P, fused with encoder odometry.

    ``every_steps`` control periods apart, with Gaussian noise (seeded by the run's seed),
    fused as kinematic_controller does (core/pose_fusion.py).
    """

    every_steps: int = 10
    position_noise_m: float = 0.001
    heading_noise_rad: float = 0.005
    fusion: FusionParams = field(default_factory=FusionParams)

    def __post_init__(self):
        if not isinstance(self.every_steps, int) or self.every_steps < 1:
            raise InvalidParameterError('ExternalPose.every_steps must be an integer >= 1, got '
                                        f'{self.every_steps!r}')
        check_non_negative('ExternalPose', 'position_noise_m', self.position_noise_m)
        check_non_negative('ExternalPose', 'heading_noise_rad', self.heading_noise_rad)


@dataclass(frozen=True)
class LoopConfig:
    """One closed-loop run.

    ``start_pose`` is that of the tracked point (None: the trajectory's default).
    """

    config: str = 'c'
    tracked_point: str = 'P'
    rate_hz: float = 100.0
    duration_s: Optional[float] = None
    robot: RobotParams = field(default_factory=RobotParams)
    motor: MotorParams = field(default_factory=MotorParams)
    kanayama: KanayamaGains = field(default_factory=KanayamaGains)
    dynamic: DynamicGains = field(default_factory=DynamicGains)
    torque_limit_N_m: Optional[float] = None
    start_pose: Optional[Pose] = None
    measurement: str = 'truth'
    encoder: EncoderParams = field(default_factory=EncoderParams)
    seed: int = 0
    max_substep_s: float = 1e-3
    settle_time_s: Optional[float] = None     # None: derived from convergence (metrics)
    # The plant's true wheels where they differ from ``robot`` (the nominal ones the encoder
    # odometry counts with): its odometry drifts as a robot's.
    truth: TrueGeometry = field(default_factory=TrueGeometry)
    # The model the controllers use, when it differs from the plant's (model mismatch).
    controller_robot: Optional[RobotParams] = None
    controller_motor: Optional[MotorParams] = None
    # Control periods between computing a wheel command and applying it (a slow link).
    command_delay_steps: int = 0
    # Timing jitter: each period lasts dt (1 + period_jitter u), u uniform in [-1, 1] (seeded
    # by seed); the reference is sampled at the true time, but the controllers (odometry
    # speeds, adaptation) take every period as dt, as a fixed-rate loop on a busy host does.
    period_jitter: float = 0.0
    # With measurement encoders: an external pose fused with the odometry (None: none).
    external_pose: Optional[ExternalPose] = None
    # The robot's wiring faults (none: wired right), and whether the feedback supervisor
    # (core/supervisor.py) watches the encoders and stops the motors on a fault, as the
    # robot's nodes do.
    faults: Tuple[WiringFault, ...] = ()
    supervisor: bool = True

    def __post_init__(self):
        if self.config not in CONFIGS:
            raise InvalidParameterError(f'config must be one of {CONFIGS}, got {self.config!r}')
        if self.measurement not in MEASUREMENTS:
            raise InvalidParameterError(
                f'measurement must be one of {MEASUREMENTS}, got {self.measurement!r}')
        point_offset_m(self.robot, self.tracked_point)  # validates the name
        check_positive('LoopConfig', 'rate_hz', self.rate_hz)
        if self.duration_s is not None:
            check_positive('LoopConfig', 'duration_s', self.duration_s)
        if self.settle_time_s is not None:
            check_positive('LoopConfig', 'settle_time_s', self.settle_time_s)
            duration = self.duration_s
            if duration is not None and self.settle_time_s >= duration:
                raise InvalidParameterError(
                    f'settle time {self.settle_time_s:g} s is not before the end of the run '
                    f'({duration:g} s): give a shorter settle time, or none to derive it')
        if not 0.0 <= self.period_jitter < 1.0:
            raise InvalidParameterError('LoopConfig.period_jitter must be in [0, 1) (a fraction '
                                        f'of the period), got {self.period_jitter!r}')
        if not isinstance(self.command_delay_steps, int) or self.command_delay_steps < 0:
            raise InvalidParameterError('LoopConfig.command_delay_steps must be an integer >= 0, '
                                        f'got {self.command_delay_steps!r}')

    def to_dict(self) -> Dict:
        """Plain JSON-able form (everything needed to rerun)."""
        return asdict(self)


@dataclass
class RunLog:
    """Samples of a run, shape (N, len(LOG_COLUMNS)), one row per control period."""

    samples: np.ndarray
    config: LoopConfig
    #: Configuration d: its estimates after each period, shape (N, 5) in
    #: core.adaptive.PARAMETERS order; None for the others.
    estimates: Optional[np.ndarray] = None
    #: With measurement encoders: the (right, left) counts the odometry read at each
    #: period, shape (N, 2); None otherwise.
    encoder_ticks: Optional[np.ndarray] = None
    #: The fault the supervisor found (the motors at zero from the next period on), if any.
    fault: Optional[WheelFault] = None

    def column(self, name: str) -> np.ndarray:
        """One signal by its LOG_COLUMNS name, shape (N,)."""
        return self.samples[:, LOG_COLUMNS.index(name)]

    def metrics(self) -> Dict[str, Optional[float]]:
        """Compute the study's metrics of this run."""
        column = self.column
        position_error = np.hypot(column('e_x'), column('e_y'))
        ideal = self.config.config == 'a'
        delivered = None if ideal else np.column_stack(
            [column('tau_right_delivered'), column('tau_left_delivered')])
        commanded = None if ideal else np.column_stack(
            [column('tau_right'), column('tau_left')])
        encoder = self.config.encoder
        resolution = None if ideal else (2.0 * math.pi * self.config.robot.wheel_radius_m
                                         / encoder.counts_per_rev)   # the ideal has none
        truth = tracking_metrics(column('t'), position_error, column('e_theta'), delivered,
                                 column('saturated'), self.config.settle_time_s,
                                 commanded_torques_N_m=commanded, resolution_m=resolution)
        if self.config.measurement != 'encoders' or ideal:
            return truth
        # On encoder odometry, as the tracker reports it: the position and heading figures of
        # what the controller saw (its odometry's error), and the true pose's as true_*, over
        # the same settle time.
        metrics = tracking_metrics(
            column('t'), np.hypot(column('measured_e_x'), column('measured_e_y')),
            column('measured_e_theta'), delivered, column('saturated'),
            truth['settle_time_s'], commanded_torques_N_m=commanded, resolution_m=resolution)
        metrics.update(as_true(truth))
        return metrics


class IdealVelocityPlant:
    """Configuration (a)'s plant: P moves as a unicycle at exactly the commanded (v, w)."""

    def __init__(self, start_pose_p: Pose):
        self.x, self.y, self.theta = start_pose_p
        self.v = self.w = 0.0

    def step(self, dt_s: float, v: float, w: float) -> None:
        """Exact arc integration over ``dt_s`` at constant (v, w)."""
        if abs(w) < 1e-12:
            self.x += v * dt_s * math.cos(self.theta)
            self.y += v * dt_s * math.sin(self.theta)
        else:
            theta_new = self.theta + w * dt_s
            self.x += v / w * (math.sin(theta_new) - math.sin(self.theta))
            self.y -= v / w * (math.cos(theta_new) - math.cos(self.theta))
            self.theta = theta_new
        self.theta = wrap_angle(self.theta)
        self.v, self.w = v, w

    @property
    def pose_p(self) -> Pose:
        """Pose of P."""
        return (self.x, self.y, self.theta)


def _adaptive(loop: LoopConfig, model_robot: RobotParams, model_motor: MotorParams,
              dt: float) -> AdaptiveComputedTorque:
    """Give configuration d's controller for ``loop`` (both engines start from it)."""
    encoders = loop.measurement == 'encoders'
    return AdaptiveComputedTorque(
        model_robot, model_motor, loop.dynamic, AdaptationGains(),
        torque_limit_N_m=loop.torque_limit_N_m, speeds_are_period_means=encoders,
        resolution=SpeedResolution(loop.encoder.counts_per_rev, dt,
                                   loop.encoder.angle_noise_std_rad) if encoders else None)


def simulate(trajectory: Trajectory, loop: LoopConfig,
             progress: Optional[Callable[[float], None]] = None,
             plant_factory: Optional[Callable[[PlantParams, Pose], Plant]] = None,
             engine: str = 'python') -> RunLog:
    """Run the closed loop over the trajectory; ``progress(fraction)`` is called now and then.

    ``plant_factory(params, start_pose_p)`` replaces the dynamic plant by another with the same
    interface (``step``, ``pose_p``, ``x``): the benchmark uses it to swap the integrator;
    such a plant has no encoders, so the feedback supervisor is off then.
    ``engine='numba'`` runs the same loop compiled (the same log to 1e-9), for the settings
    that ``compiled_support`` accepts; it refuses the others.
    """
    if engine not in ENGINES:
        raise InvalidParameterError(f'engine must be one of {ENGINES}, got {engine!r}')
    if engine == 'numba':
        if plant_factory is not None:
            raise InvalidParameterError('engine numba runs its own plant: give no plant_factory')
        return _simulate_compiled(trajectory, loop, progress)
    duration = trajectory.duration_s if loop.duration_s is None else loop.duration_s
    dt = 1.0 / loop.rate_hz
    steps = int(round(duration * loop.rate_hz)) + 1
    robot = loop.robot
    model_robot = loop.controller_robot or robot
    model_motor = loop.controller_motor or loop.motor
    # One convention (batch simulator and ROS nodes alike): the tracked point is where the
    # controllers' model puts it; its error is the one they steer and the one reported.
    offset = point_offset_m(model_robot, loop.tracked_point)
    start = trajectory.default_start_pose if loop.start_pose is None else loop.start_pose
    start_p = offset_pose(start, -offset)
    kanayama = KanayamaController(loop.kanayama)
    ideal = loop.config == 'a'
    if ideal:
        plant = IdealVelocityPlant(start_p)
    elif plant_factory is not None:
        plant = plant_factory(PlantParams(robot, loop.motor, truth=loop.truth), start_p)
    else:
        plant = Plant(PlantParams(robot, loop.motor, truth=loop.truth), start_p, loop.encoder,
                      loop.max_substep_s, seed=loop.seed, faults=loop.faults)
    computed_torque = ComputedTorqueController(model_robot, model_motor, loop.dynamic,
                                               loop.torque_limit_N_m)
    inversion = SteadyStateInversion(model_robot, model_motor)
    adaptive = _adaptive(loop, model_robot, model_motor, dt)
    estimates = []
    # It reads the encoders whatever the controllers feed back, as a robot's bridge does
    # (a plant_factory's plant, another integrator, has none: it runs without).
    supervisor = None if ideal or not loop.supervisor or plant_factory is not None else \
        FeedbackSupervisor(model_robot, model_motor, loop.encoder.counts_per_rev)
    per_count = 2.0 * math.pi / loop.encoder.counts_per_rev
    applied = (0.0, 0.0)
    odometry = None
    if loop.measurement == 'encoders' and not ideal:
        odometry = EncoderOdometry(robot, loop.encoder.counts_per_rev, start_p)
        ticks = plant.encoder_ticks()
        odometry.reset(start_p, ticks)
        read_ticks = [ticks]      # what the odometry read (odometry calibration replays it)
    correction = None
    if odometry is not None and loop.external_pose is not None:
        correction = PoseCorrection(loop.external_pose.fusion)
        external_noise = np.random.default_rng((loop.seed, 11))
    rows = []
    delayed = collections.deque([(0.0, 0.0)] * loop.command_delay_steps)
    report_every = max(1, steps // 20)
    nan = math.nan
    jitter = np.random.default_rng((loop.seed, 7)).uniform(-1.0, 1.0, steps) \
        * loop.period_jitter * dt
    # The true time of each step: k dt exactly without jitter (the ROS loop's stamps).
    late = np.concatenate(([0.0], np.cumsum(jitter[:-1])))
    for k in range(steps):
        t = k * dt + float(late[k])
        if odometry is not None:
            if k:
                ticks = plant.encoder_ticks()
                odometry.update(ticks, dt)
                read_ticks.append(ticks)
            pose_p = odometry.pose
            if correction is not None:
                if k % loop.external_pose.every_steps == 0:
                    true_p = plant.pose_p
                    noise = external_noise.normal(0.0, 1.0, 3) * (
                        loop.external_pose.position_noise_m, loop.external_pose.position_noise_m,
                        loop.external_pose.heading_noise_rad)
                    correction.update(t, (true_p[0] + noise[0], true_p[1] + noise[1],
                                          true_p[2] + noise[2]), pose_p)
                pose_p = correction.apply(pose_p)
            v, w = odometry.v, odometry.w
        elif ideal:
            pose_p = plant.pose_p
            v, w = plant.v, plant.w
        else:
            pose_p = plant.pose_p
            v, w = plant.x[3], plant.x[4]
        if supervisor is not None and supervisor.fault is None:
            counts = ticks if odometry is not None else plant.encoder_ticks()
            supervisor.update(plant.t_s, applied, (counts[0] * per_count,
                                                   counts[1] * per_count))
        pose = offset_pose(pose_p, offset) if offset else pose_p
        reference = trajectory.sample(t)
        error = tracking_error(pose, reference.pose)
        v_c, w_c = kanayama.command(error, reference)
        # What is logged is the truth at t, even when the controller sees encoder odometry.
        true_pose = pose if odometry is None else offset_pose(plant.pose_p, offset)
        true_error = error if odometry is None else tracking_error(true_pose, reference.pose)
        true_v, true_w = (v, w) if odometry is None else plant.body_velocity
        period = dt + jitter[k]
        if ideal:
            plant.step(period, v_c, w_c)
            command = (nan, nan, nan, nan, False)
            delivered = (nan, nan)
        else:
            if loop.config in ('c', 'd'):
                v_c_dot, w_c_dot = kanayama.command_rate(error, reference, v, w, offset)
                if loop.config == 'c':
                    command = computed_torque.command(v_c, w_c, v_c_dot, w_c_dot, v, w)
                else:
                    # No update on the first command: there is no previous one (as in ROS).
                    command = adaptive.command(v_c, w_c, v_c_dot, w_c_dot, v, w,
                                               dt if k else 0.0)
                    estimates.append(adaptive.parameters())
            else:
                command = inversion.command(v_c, w_c, v, w)
            delayed.append((command[2], command[3]))
            applied = delayed.popleft()
            if supervisor is not None and supervisor.fault is not None:
                applied = (0.0, 0.0)              # latched: the motors stay at zero
                command = (0.0, 0.0, 0.0, 0.0, False)
            plant.step(period, *applied)
            delivered = plant.last_drive_torques_N_m
        rows.append((t, reference.x_m, reference.y_m, reference.theta_rad, reference.v_m_s,
                     reference.w_rad_s, true_pose[0], true_pose[1], true_pose[2], true_v,
                     true_w, v_c, w_c, true_error[0], true_error[1], true_error[2])
                    + tuple(command) + tuple(delivered) + tuple(error))
        if progress is not None and k % report_every == 0:
            progress(k / steps)
    if progress is not None:
        progress(1.0)
    return RunLog(np.array(rows, dtype=float), loop,
                  np.array(estimates, dtype=float) if estimates else None,
                  np.array(read_ticks, dtype=np.int64) if odometry is not None else None,
                  supervisor.fault if supervisor is not None else None)


def compiled_support(loop: LoopConfig) -> Optional[str]:
    """Say why engine='numba' cannot run ``loop`` (None: it can)."""
    if loop.config not in ('b', 'c', 'd'):
        return f'configuration {loop.config!r} (it runs b, c and d)'
    if loop.measurement != 'truth':
        return f'measurement {loop.measurement!r} (it feeds the truth back)'
    if loop.period_jitter:
        return 'period jitter'
    if loop.external_pose is not None:
        return 'an external pose'
    if loop.faults:
        return 'wiring faults (it has no feedback supervisor)'
    return None


def fastest_engine(loop: LoopConfig) -> str:
    """Give 'numba' where it runs ``loop`` (the same log to 1e-9), else 'python'."""
    return 'numba' if compiled_support(loop) is None else 'python'


def _simulate_compiled(trajectory: Trajectory, loop: LoopConfig,
                       progress: Optional[Callable[[float], None]]) -> RunLog:
    from wmr_sim import compiled    # numba is imported (and the kernel compiled) only here

    unsupported = compiled_support(loop)
    if unsupported is not None:
        raise InvalidParameterError(f'engine numba cannot run {unsupported}: use engine python')
    check_positive('LoopConfig', 'max_substep_s', loop.max_substep_s)
    if progress is not None:
        progress(0.0)
    duration = trajectory.duration_s if loop.duration_s is None else loop.duration_s
    dt = 1.0 / loop.rate_hz
    steps = int(round(duration * loop.rate_hz)) + 1
    model_robot = loop.controller_robot or loop.robot
    model_motor = loop.controller_motor or loop.motor
    offset = point_offset_m(model_robot, loop.tracked_point)
    start = trajectory.default_start_pose if loop.start_pose is None else loop.start_pose
    reference = compiled.reference_table(trajectory, steps, dt)
    learning = compiled.learning_row(_adaptive(loop, model_robot, model_motor, dt)) \
        if loop.config == 'd' else None
    log, estimates = compiled.run_one(
        compiled.plant_row(loop.robot, loop.motor, loop.truth.of(loop.robot)),
        compiled.controller_row(model_robot, model_motor, loop.torque_limit_N_m, offset),
        reference, loop.config, loop.kanayama, loop.dynamic, offset_pose(start, -offset), dt,
        max(1, int(math.ceil(dt / loop.max_substep_s - 1e-9))), loop.command_delay_steps,
        learning)
    if progress is not None:
        progress(1.0)
    return RunLog(np.column_stack([reference[:, :6], log]), loop, estimates)
