"""dynamic_controller: cmd_vel -> wheel torques and PWM duty.

Modes: ``computed_torque`` (configuration c: the computed-torque law with the command's rate
from ``cmd_accel`` as feedforward) and ``inversion`` (configuration b: steady-state motor
inversion, no dynamic loop). The measured (v, w) come from ``odom``, taken at the command's
stamp when there is one. ``cmd_vel`` is read as Twist or TwistStamped, whichever its
publishers send (teleop_twist_keyboard's Twist as the kinematic controller's TwistStamped);
an unstamped command (Twist, or a zero stamp) is taken at its arrival and waits for no
``cmd_accel``; one stamped more than ``cmd_timeout`` from the node's clock (another clock)
is said once and taken as unstamped. A command that comes without its cmd_accel (teleop's,
Nav2's: any but the kinematic controller's, which sends each with a cmd_accel of its stamp,
an odometry's; a stamp that merely equals an odometry's tells nothing) is a driver's: it is
held and answers
every odometry message until a newer one or ``cmd_timeout`` (the loop runs at the odometry's
rate), and its steps are shaped (core/shaping.py): speeds held to what the motors sustain,
acceleration within what they give at (1 - ``cmd_vel.margin``) of the battery voltage, jerk
bounded by ``cmd_vel.jerk_time``; the profile's rate is the feedforward, and an integral on
the velocity error (``cmd_vel.k_i_*``) removes what the model does not know (friction, a dead
band), with gains of its own (``cmd_vel.k_p_*``). The kinematic controller's commands are
applied as they come, with their cmd_accel (the study's loop, unchanged).

Publishes ``wheel_torque`` (sensor_msgs/JointState: name = [left_wheel_joint,
right_wheel_joint], effort = wheel torques [N m]) and then ``wheel_duty``
(std_msgs/Float64MultiArray: data = [left, right] PWM duty in [-1, 1], the forward-command
convention of ros2_control), plus counters on ``/diagnostics``.

Safety: no fresh cmd_vel for ``cmd_timeout`` seconds or no fresh odometry -> zero torque and
duty, and a warning once. Non-finite commands are refused and counted (the last good one
stands until the timeout). Speed and acceleration limits clamp commands (and count them);
``max_torque`` clips torques; duty saturates at the driver's limit. 0 means no limit. A
wheel command that leaves more than ``late_command`` after the odometry it answers is counted
late (a loaded host: past about 0.1 s the default loop rocks the robot where it should stand),
and a second of mostly late ones is a warning. More than half of any 0.5 s of commands leaving
more than ``late_stop`` after their odometry stops the motors (core/lateness.py): an ERROR on
/diagnostics that names the delay, zero duty answering every odometry until
``~/clear_fault`` (std_srvs/Trigger), the deliberate act once the host keeps up.
"""

import math
import sys
from typing import Any, Dict, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import BatteryState, JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from wmr_control.core.adaptive import (AdaptiveComputedTorque, PARAMETERS as ADAPTED,
                                       SpeedResolution)
from wmr_control.core.computed_torque import (ComputedTorqueController, DynamicGains,
                                              SteadyStateInversion, WheelCommand, ZERO_COMMAND)
from wmr_control.core.lateness import LatenessGuard, LatenessLimits
from wmr_control.core.limits import CommandLimits, SpeedLimiter
from wmr_control.core.shaping import (BASE_GAINS, BASE_K_I, CmdVelReference, CmdVelShaper,
                                      counted_speed_lag_s, ShapedCommand, ShapingParams,
                                      VelocityIntegral)
from wmr_control.errors import InvalidCommandError
from wmr_control.ros import params as ros_params
from wmr_control.ros.convert import ns_to_stamp, odometry_velocity, stamp_to_ns, WHEEL_JOINTS
from wmr_control.ros.runtime import lean_publisher, lean_subscription, run_node, TwistSubscription
from wmr_control.ros.scheduling import REALTIME_PRIORITY
from wmr_control.ros.supervision import FaultLatch

MODES = ('computed_torque', 'inversion', 'adaptive')
#: The longest step the shaped profile takes between two odometry messages [s].
MAX_SHAPING_STEP_S = 0.1

SPECS = [
    REALTIME_PRIORITY,
    ros_params.Spec('mode', 'computed_torque', 'computed_torque (config c), inversion '
                    '(config b: velocity to duty by steady-state motor inversion) or adaptive '
                    '(config d: computed torque learning its model)', choices=MODES),
    ros_params.Spec('k_p_v', 10.0, 'velocity-error gain for v [1/s]', 1e-6, 1e4),
    ros_params.Spec('k_p_w', 10.0, 'velocity-error gain for w [1/s]', 1e-6, 1e4),
    ros_params.Spec('cmd_timeout', 0.5, 'cmd_vel older than this stops the motors [s]', 1e-3,
                    60.0),
    ros_params.Spec('odom_timeout', 0.5, 'odometry older than this stops the motors [s]', 1e-3,
                    60.0),
    ros_params.Spec('max_v', 0.0, 'limit on |v| [m/s]; 0: none', 0.0, 100.0),
    ros_params.Spec('max_w', 0.0, 'limit on |w| [rad/s]; 0: none', 0.0, 1000.0),
    ros_params.Spec('max_accel_v', 0.0, 'limit on |dv/dt| of the command [m/s^2]; 0: none',
                    0.0, 1000.0),
    ros_params.Spec('max_accel_w', 0.0, 'limit on |dw/dt| of the command [rad/s^2]; 0: none',
                    0.0, 1e4),
    ros_params.Spec('max_torque', 0.0, 'limit on each wheel torque [N m]; 0: none', 0.0,
                    1000.0),
    ros_params.Spec('odom_speeds', 'instant', 'what the odometry twist is: the speed at its '
                    'stamp (instant: the truth of a simulator) or the mean over the last period '
                    '(period_mean: encoder counts, as serial_bridge gives); adaptive learns '
                    'from it accordingly', choices=('instant', 'period_mean')),
    ros_params.Spec('cmd_vel.k_p_v', BASE_GAINS.k_p_v_1_s, 'velocity-error gain for v under a '
                    "driver's command (teleop, Nav2) [1/s]", 1e-6, 1e4),
    ros_params.Spec('cmd_vel.k_p_w', BASE_GAINS.k_p_w_1_s, 'velocity-error gain for w under a '
                    "driver's command [1/s]", 1e-6, 1e4),
    ros_params.Spec('cmd_vel.k_i_v', BASE_K_I[0], 'integral gain on the v error under a '
                    "driver's command [1/s^2]; 0: none", 0.0, 1e6),
    ros_params.Spec('cmd_vel.k_i_w', BASE_K_I[1], 'integral gain on the w error under a '
                    "driver's command [1/s^2]; 0: none", 0.0, 1e6),
    ros_params.Spec('cmd_vel.margin', ShapingParams.margin, 'share of the battery voltage a '
                    "driver's steps leave to the feedback: the shaped profile asks the model "
                    'for at most the rest', 0.0, 0.95),
    ros_params.Spec('cmd_vel.jerk_time', ShapingParams.jerk_time_s, "a driver's step reaches "
                    'its acceleration limit in this long (bounded jerk) [s]; 0: no jerk limit',
                    0.0, 10.0),
    ros_params.Spec('cmd_vel.link_delay', 0.0, "under a driver's command: how long after its "
                    'odometry a wheel command acts (the serial link: about one telemetry '
                    'period) [s]; the velocity error compares the odometry with the profile '
                    'that long ago (and half a period more with odom_speeds period_mean)',
                    0.0, 1.0),
    ros_params.Spec('encoder.counts_per_rev', 0, 'encoder counts per wheel turn behind the '
                    'odometry (0: its speeds are not counted: no dead zone); mode adaptive '
                    'ignores a prediction error the counts cannot resolve', 0, 10_000_000),
    ros_params.Spec('encoder.noise', 0.0, 'wheel angle noise behind the odometry, std [rad] '
                    '(widens that dead zone)', 0.0, 10.0),
    ros_params.Spec('odom_rate', 100.0, 'odometry messages per second: the period encoder '
                    'speeds are counted over (for that dead zone) [Hz]', 0.1, 10000.0),
    ros_params.Spec('late_command', 0.05, 'a wheel command published more than this long '
                    'after the odometry it answers is counted late, and more than half of a '
                    "second's commands late is a warning on /diagnostics: with the default "
                    'gains the loop holds still only while a command acts within about 0.1 s '
                    'of its sample [s]', 1e-3, 10.0),
    ros_params.Spec('feedforward_wait', 0.1,
                    'how long a command waits for its cmd_accel (one stamped at an odometry, '
                    'or any while they come in pairs) before going without [s]', 0.0, 1.0),
] + ros_params.ROBOT_SPECS + ros_params.MOTOR_SPECS

STARTUP_SPECS = [ros_params.Spec('use_stamped', True, 'read cmd_vel as TwistStamped (false: '
                                 'Twist) until a publisher of it is seen: then its type',
                                 read_only=True),
                 ros_params.Spec('battery_compensation', True, 'map torque to duty with the '
                                 'measured battery voltage (the battery topic) when there is '
                                 'one, instead of motor.battery_voltage', read_only=True),
                 ros_params.Spec('late_stop', LatenessLimits.stop_after_s, 'more than half of '
                                 'any 0.5 s of wheel commands leaving more than this long '
                                 'after their odometry stop the motors until ~/clear_fault '
                                 '(the default loop rocks the robot from about 0.12 s) [s]; '
                                 '0: never', 0.0, 10.0, read_only=True)]


class Settings:
    """The node's validated configuration: the controllers and limits it builds."""

    def __init__(self, values: Dict[str, Any]):
        ros_params.check_choices(SPECS, values)
        robot = ros_params.robot_params(values)
        motor = ros_params.motor_params(values)
        self.mode = values['mode']
        torque_limit = float(values['max_torque']) or None
        self.computed_torque = ComputedTorqueController(
            robot, motor, DynamicGains(float(values['k_p_v']), float(values['k_p_w'])),
            torque_limit)
        self.inversion = SteadyStateInversion(robot, motor)
        # Built fresh: a parameter change restarts the adaptation from the new model.
        counts = int(values['encoder.counts_per_rev'])
        self.adaptive = AdaptiveComputedTorque(
            robot, motor, DynamicGains(float(values['k_p_v']), float(values['k_p_w'])),
            torque_limit_N_m=torque_limit,
            speeds_are_period_means=values['odom_speeds'] == 'period_mean',
            resolution=SpeedResolution(counts, 1.0 / float(values['odom_rate']),
                                       float(values['encoder.noise'])) if counts else None)
        self.limits = CommandLimits(float(values['max_v']), float(values['max_w']),
                                    float(values['max_accel_v']), float(values['max_accel_w']))
        # Under a driver's command: its own gains, the shaped reference and the integral.
        self.driver_law = ComputedTorqueController(
            robot, motor, DynamicGains(float(values['cmd_vel.k_p_v']),
                                       float(values['cmd_vel.k_p_w'])), torque_limit)
        shaper = CmdVelShaper(robot, motor, ShapingParams(float(values['cmd_vel.margin']),
                                                          float(values['cmd_vel.jerk_time'])),
                              self.limits)
        # The odometry's speed lags the profile: half its period when counted over it, and
        # the link's latency before a wheel command acts.
        lag = float(values['cmd_vel.link_delay']) + (
            counted_speed_lag_s(float(values['odom_rate']))
            if values['odom_speeds'] == 'period_mean' else 0.0)
        self.reference = CmdVelReference(shaper, VelocityIntegral(
            float(values['cmd_vel.k_i_v']), float(values['cmd_vel.k_i_w']),
            shaper.standstill_accelerations()), measurement_lag_s=lag)
        self.cmd_timeout_ns = int(float(values['cmd_timeout']) * 1e9)
        self.odom_timeout_ns = int(float(values['odom_timeout']) * 1e9)
        self.feedforward_wait_ns = int(float(values['feedforward_wait']) * 1e9)
        self.late_command_ns = int(float(values['late_command']) * 1e9)


class DynamicController(Node):
    """Wheel torques and duty from commanded and measured velocities."""

    def __init__(self, **kwargs):
        super().__init__('dynamic_controller', **kwargs)
        ros_params.declare(self, SPECS + STARTUP_SPECS)
        self.settings = Settings(ros_params.values(self, SPECS))
        self.limiter = SpeedLimiter(self.settings.limits)
        use_stamped = bool(self.get_parameter('use_stamped').value)
        self.counters = {'commands': 0, 'saturated': 0, 'rejected_non_finite': 0, 'limited': 0,
                         'timeouts': 0, 'missing_feedforward': 0, 'late': 0}
        self._reported_counters = dict(self.counters)   # at the last /diagnostics
        # The most a wheel command has left after its odometry since the last report [ns].
        self._worst_lateness_ns: Optional[int] = None
        self._odom: Dict[int, Tuple[float, float]] = {}
        self._newest_odom_ns = -1
        self._latest_odom: Optional[Tuple[int, float, float]] = None  # (received_ns, v, w)
        self._accels: Dict[int, Tuple[float, float]] = {}
        # stamp, v, w, and whether the publisher stamped it (else the stamp is its arrival)
        self._pending: Optional[Tuple[int, float, float, bool]] = None
        self._last_cmd_ns: Optional[int] = None
        self._accel_stream: Optional[bool] = None  # None: not known yet
        self._answered_stamp: Optional[int] = None   # the last cmd_vel answered
        self._last_applied_stamp: Optional[int] = None
        self._held: Optional[Tuple[float, float]] = None   # (v, w) answering each odometry
        self._matched_ns: Optional[int] = None  # when a command last matched an odometry
        self._foreign_clock_told = False        # a cmd_vel stamped on another clock, said
        self._stopped = True
        self._saturated = False           # the last wheel command's (the integral's guard)
        self.shutting_down = False
        self.battery_V: Optional[float] = None     # measured, when the battery topic has one
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        late_stop = float(self.get_parameter('late_stop').value)
        self.lateness = LatenessGuard(LatenessLimits(late_stop)) if late_stop > 0 else None
        self.latch = FaultLatch(self, self.lateness, self._fault_changed,
                                ok='wheel commands on time')
        self.add_on_set_parameters_callback(ros_params.validating_callback(
            self, SPECS, Settings, self._apply))

        self.torque_publisher = lean_publisher(self, JointState, 'wheel_torque', 10)
        self.duty_publisher = lean_publisher(self, Float64MultiArray, 'wheel_duty', 10)
        self.diagnostics_publisher = lean_publisher(self, DiagnosticArray, '/diagnostics', 10)
        lean_subscription(self, Odometry, 'odom', self.odom_callback, 10)
        if bool(self.get_parameter('battery_compensation').value):
            lean_subscription(self, BatteryState, 'battery', self.battery_callback, 10)
        lean_subscription(self, AccelStamped, 'cmd_accel', self.cmd_accel_callback, 10)
        self.cmd_vel_subscription = TwistSubscription(self, 'cmd_vel', self.cmd_vel_callback,
                                                      10, stamped=use_stamped)
        self.watchdog = self.create_timer(0.05, self.watchdog_callback)
        # One-shot: armed only while a command waits for its feedforward.
        self.feedforward_timer = self.create_timer(
            max(self.settings.feedforward_wait_ns, 1) * 1e-9, self.feedforward_timer_callback,
            clock=self._steady)
        self.feedforward_timer.cancel()
        self.diagnostics_timer = self.create_timer(1.0, self.diagnostics_callback)
        # Said now, also because rclpy's first log call in a process takes some 100 ms
        # (it inspects the caller's frame and source): paid here, not by the first command.
        self.get_logger().info(f'{self.settings.mode}: waiting for odom and cmd_vel')

    def _apply(self, settings: Settings) -> None:
        self.settings = settings
        self.limiter.limits = settings.limits
        if self.battery_V is not None:
            self._use_battery(self.battery_V)

    def _use_battery(self, volts: float) -> None:
        for controller in (self.settings.computed_torque, self.settings.inversion,
                           self.settings.adaptive, self.settings.driver_law,
                           self.settings.reference.shaper):
            controller.set_battery_voltage(volts)

    def battery_callback(self, msg: BatteryState) -> None:
        """Use the measured battery voltage in the duty map (a sagging battery: more duty)."""
        volts = float(msg.voltage)
        if not (math.isfinite(volts) and volts > 0.5):
            return                                  # not measured, or nonsense: keep the last
        if self.battery_V is None or abs(volts - self.battery_V) >= 0.01:
            self.battery_V = volts
            self._use_battery(volts)

    # Inputs ------------------------------------------------------------------------------

    def odom_callback(self, msg: Odometry) -> None:
        """Keep the measured (v, w) by stamp."""
        v, w = odometry_velocity(msg)
        stamp = stamp_to_ns(msg.header.stamp)
        self._odom[stamp] = (v, w)
        self._newest_odom_ns = max(self._newest_odom_ns, stamp)
        if len(self._odom) > 200:
            for old in sorted(self._odom)[:100]:
                del self._odom[old]
        self._latest_odom = (self.get_clock().now().nanoseconds, v, w)
        if self._try_pending() or self._pending is not None or self._held is None:
            return
        if not self.shutting_down:
            # The held command answers this odometry: at its stamp, with its measurement (a
            # stop clears it: one held is a command since, maybe not answered yet).
            self._command(stamp, self._held[0], self._held[1], (0.0, 0.0), (v, w), driver=True)

    def cmd_accel_callback(self, msg: AccelStamped) -> None:
        """Keep the feedforward by stamp."""
        stamp = stamp_to_ns(msg.header.stamp)
        self._accels[stamp] = (msg.accel.linear.x, msg.accel.angular.z)
        if stamp in (self._answered_stamp, self._pending and self._pending[0]):
            # Only a cmd_accel that belongs to a command shows that they come in pairs (one
            # from a publisher of its own, stamped otherwise, must not make each command wait);
            # one that comes after its command was answered shows it as well.
            self._accel_stream = True
        if len(self._accels) > 200:
            for old in sorted(self._accels)[:100]:
                del self._accels[old]
        self._try_pending()

    def cmd_vel_callback(self, msg) -> None:
        """Validate the command and answer it as soon as its measurement is here."""
        if self.shutting_down:
            return  # after stop(): nothing may follow the zero command
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        # A zero stamp is no stamp (a TwistStamped filled without a header): now, like Twist;
        # unless it answers an odometry of stamp 0 (simulated time starts there).
        stamped = isinstance(msg, TwistStamped) and (stamp_to_ns(msg.header.stamp) > 0
                                                     or 0 in self._odom)
        if stamped and self._on_another_clock(stamp_to_ns(msg.header.stamp)):
            stamped = False
        stamp = (stamp_to_ns(msg.header.stamp) if stamped
                 else self.get_clock().now().nanoseconds)
        v_c, w_c = twist.linear.x, twist.angular.z
        if not (math.isfinite(v_c) and math.isfinite(w_c)):
            self.counters['rejected_non_finite'] += 1
            self.get_logger().warning(
                f'refused a non-finite cmd_vel (v={v_c!r}, w={w_c!r}); '
                f'{self.counters["rejected_non_finite"]} refused so far',
                throttle_duration_sec=5.0)
            return
        self._last_cmd_ns = self.get_clock().now().nanoseconds
        if self._pending is not None:
            if self._pending[0] not in self._accels and self._accel_stream is not False:
                # A newer command came before this one's cmd_accel: they do not come in
                # pairs (any more, or not yet: a 20 Hz driver's, stamped at odometries, had
                # each wait for the next). Until a pair shows, none waits.
                self._accel_stream = False
            self._answer(force=True)
        self._pending = (stamp, v_c, w_c, stamped)
        self._try_pending()
        if self._pending is not None and self._feedforward_expected(stamp):
            self.feedforward_timer.reset()

    def _on_another_clock(self, stamp: int) -> bool:
        """Whether a command's stamp is more than cmd_timeout from this node's clock.

        Then its publisher stamps on another clock (the wall clock on a simulated-time graph,
        say): said once, and its commands are taken as unstamped, at their arrival. Under
        simulated time before the first /clock, nothing can be told.
        """
        now = self.get_clock().now().nanoseconds
        if now == 0 or abs(stamp - now) <= self.settings.cmd_timeout_ns:
            return False
        if not self._foreign_clock_told:
            self._foreign_clock_told = True
            clock = 'simulated' if self.get_parameter('use_sim_time').value else 'system'
            self.get_logger().warning(
                f"cmd_vel is stamped {(stamp - now) * 1e-9:+.3g} s from this node's "
                f'({clock}) clock, more than cmd_timeout: its publisher is on another clock '
                '(use_sim_time differs?); its commands are taken as unstamped, at arrival')
        return True

    def feedforward_timer_callback(self) -> None:
        """Answer a command whose cmd_accel is late (one shot)."""
        self.feedforward_timer.cancel()
        if self._pending is not None:
            # No cmd_accel came: whoever sends cmd_vel sends none (a teleop, say). Stop
            # waiting for them until one arrives again.
            self._accel_stream = False
            self._answer(force=True)

    def _feedforward_expected(self, stamp: int) -> bool:
        """Whether the command stamped ``stamp`` waits for its cmd_accel.

        Once a cmd_accel has come with its command, every command waits (kinematic_controller's
        pairs, a planner's) until one's does not come in time. Before either is known, a
        command stamped at an odometry (a controller answering it) waits; a driver's, on its
        own clock (teleop, Nav2), does not: it is held and answers each odometry at once.
        (Waiting, a 20 Hz driver's command was answered only when the next one came: the
        loop ran at the driver's rate, each command 50 ms late.)
        """
        if self._accel_stream is False:
            return False
        return self._accel_stream is True or stamp in self._odom

    # Control ----------------------------------------------------------------------------

    def _try_pending(self) -> bool:
        """Answer the waiting command if its measurement (and feedforward) are in."""
        if self._pending is None:
            return False
        stamp = self._pending[0]
        if stamp not in self._odom and not self._odom_newer_than(stamp):
            return False  # its measurement is still on the way
        if (stamp not in self._accels and self._pending[3]
                and self._feedforward_expected(stamp)):
            return False  # its feedforward is still on the way (the timer gives up on it)
        self._answer()
        return True

    def _odom_newer_than(self, stamp: int) -> bool:
        return self._newest_odom_ns > stamp

    def _answer(self, force: bool = False) -> None:
        stamp, v_c, w_c, stamped = self._pending
        self._pending = None
        self._answered_stamp = stamp
        self.feedforward_timer.cancel()
        if self.shutting_down:
            return
        measured = self._odom.get(stamp)
        if measured is None and self._latest_odom is not None:
            age = self.get_clock().now().nanoseconds - self._latest_odom[0]
            if age <= self.settings.odom_timeout_ns:
                measured = self._latest_odom[1:]
        if measured is None:
            self._stop('no fresh odometry')
            return
        now = self.get_clock().now().nanoseconds
        accel = self._accels.get(stamp)
        if stamped and stamp in self._odom and accel is not None:
            # A controller answering each odometry (ours): told by its cmd_accel of the same
            # stamp, never by the stamp alone (a driver stamping with its clock's now() under
            # simulated time hits an odometry's stamp too).
            self._matched_ns = now
        # A command that answers no odometry of its own (teleop, Nav2: a rate of their own)
        # is a driver's: held, it answers every odometry from here until a newer one or
        # cmd_timeout (the loop runs at the odometry's rate, not the driver's), shaped into a
        # profile whose rate is the feedforward. Not while a controller answers each
        # odometry itself: its odd unmatched command (a stop) is answered once, as it is.
        matching = (self._matched_ns is not None
                    and now - self._matched_ns <= self.settings.cmd_timeout_ns)
        self._held = None if matching else (v_c, w_c)
        if self._held is not None and stamped and stamp in self._odom and (
                stamp < self._newest_odom_ns or (self._last_applied_stamp is not None
                                                 and stamp <= self._last_applied_stamp)):
            # A driver's stamped at an odometry that is past or answered (its clock's now()
            # under simulated time; one that waited for a cmd_accel): held, it answers the
            # next odometry. At its own stamp it would come late, or step that one twice.
            return
        if accel is not None:
            self._accel_stream = True      # commands and their cmd_accel come in pairs
        if accel is None:
            accel = (0.0, 0.0)
            # An unstamped command cannot have one (nothing could say which it belongs to),
            # and a driver's gets the shaped profile's.
            if self.settings.mode != 'inversion' and stamped and self._held is None:
                self.counters['missing_feedforward'] += 1
        self._command(stamp, v_c, w_c, accel, measured, driver=self._held is not None)

    def _command(self, stamp: int, v_c: float, w_c: float, accel: Tuple[float, float],
                 measured: Tuple[float, float], driver: bool = False) -> None:
        """Limit, control and publish one wheel command stamped ``stamp``.

        ``driver``: the command is a driver's (held): the shaped reference and its gains.
        """
        if self.latch.hold():
            self._last_applied_stamp = stamp
            self._publish(stamp, ZERO_COMMAND)   # the motors stay at zero, the loop steps on
            return
        dt = 0.0 if self._last_applied_stamp is None else (stamp - self._last_applied_stamp) * 1e-9
        v, w = measured
        reference = self.settings.reference
        if driver:
            shaped = self._shape(v_c, w_c, v, w, dt)
            v_lim, w_lim, limited = shaped.v_m_s, shaped.w_rad_s, shaped.limited
            accel = (shaped.v_dot_m_s2, shaped.w_dot_rad_s2)
            law = self.settings.driver_law
        else:
            if reference.active:
                reference.reset()       # the kinematic controller has taken over
            v_lim, w_lim, limited = self.limiter.limit(v_c, w_c, dt)
            law = self.settings.computed_torque
        self.counters['limited'] += int(limited)
        try:
            if self.settings.mode == 'computed_torque':
                command = law.command(v_lim, w_lim, accel[0], accel[1], v, w)
            elif self.settings.mode == 'adaptive':
                command = self.settings.adaptive.command(v_lim, w_lim, accel[0], accel[1], v, w,
                                                         dt)
            else:
                command = self.settings.inversion.command(v_lim, w_lim, v, w)
        except InvalidCommandError as error:
            self.counters['rejected_non_finite'] += 1
            self._stop(f'refused: {error}')
            return
        self._last_applied_stamp = stamp
        self._saturated = command.saturated
        self.counters['commands'] += 1
        self.counters['saturated'] += int(command.saturated)
        self._publish(stamp, command)
        if stamp in self._odom:
            # It answers that odometry: the host's share of the loop's delay, which past about
            # 0.1 s rocks the robot where it should stand (a loaded host, docs/INTERFACES.md).
            lateness = self.get_clock().now().nanoseconds - stamp
            if self._worst_lateness_ns is None or lateness > self._worst_lateness_ns:
                self._worst_lateness_ns = lateness
            self.counters['late'] += int(lateness > self.settings.late_command_ns)
            if self.lateness is not None:
                self.latch.report(self.lateness.update(stamp * 1e-9, lateness * 1e-9))
            if self.latch.fault is not None:
                return
        if self._stopped:         # after the command is out: a log call takes a while
            self.get_logger().info('commands and odometry present: driving')
            self._stopped = False

    def _shape(self, v_c: float, w_c: float, v: float, w: float,
               dt_s: float) -> ShapedCommand:
        reference = self.settings.reference
        if not reference.active:
            dt_s = 0.0       # the profile starts at the measured velocity, this instant
        # A gap in the odometry (below odom_timeout) must not let the profile leap.
        dt_s = min(max(dt_s, 0.0), MAX_SHAPING_STEP_S)
        return reference.step(v_c, w_c, v, w, dt_s, self._saturated)

    def _publish(self, stamp_ns: int, command: WheelCommand) -> None:
        torque = JointState()
        torque.header.stamp = ns_to_stamp(stamp_ns)
        torque.name = list(WHEEL_JOINTS)
        torque.effort = [float(command.tau_left_N_m), float(command.tau_right_N_m)]
        self.torque_publisher.publish(torque)
        duty = Float64MultiArray()
        duty.layout.dim = [MultiArrayDimension(label='left_wheel_joint,right_wheel_joint',
                                               size=2, stride=2)]
        duty.data = [float(command.duty_left), float(command.duty_right)]
        self.duty_publisher.publish(duty)

    def _stop(self, why: str) -> None:
        self._held = None
        self.settings.reference.reset()
        if not self._stopped:
            self.get_logger().warning(f'{why}: zero torque')
            self._stopped = True
        self.limiter.reset()
        self._publish(self.get_clock().now().nanoseconds, ZERO_COMMAND)

    def _fault_changed(self) -> None:
        """At a fault the motors at zero at once; at a fault and a clear, /diagnostics."""
        if self.latch.fault is not None:
            self._stop('the host is too late for the loop')
        self.diagnostics_callback()

    def watchdog_callback(self) -> None:
        """Zero torque, once, when cmd_vel has gone stale."""
        if self._stopped or self._last_cmd_ns is None:
            return
        age = self.get_clock().now().nanoseconds - self._last_cmd_ns
        if age > self.settings.cmd_timeout_ns:
            self.counters['timeouts'] += 1
            self._stop(f'no cmd_vel for {age * 1e-9:.2f} s')

    def diagnostics_callback(self) -> None:
        """Publish the counters, at the level what they did since the last report says."""
        status = DiagnosticStatus(name='dynamic_controller: wheel commands',
                                  hardware_id='wmr_control')
        level, problems = self.health(self._reported_counters)
        self._reported_counters = dict(self.counters)
        if self._stopped:
            level = max(level, DiagnosticStatus.WARN)
        status.level = level
        status.message = ('stopped' if self._stopped else f'driving ({self.settings.mode})')
        if problems:
            status.message += ': ' + ', '.join(problems)
        status.values = [KeyValue(key=key, value=str(value))
                         for key, value in self.counters.items()]
        status.values.append(KeyValue(
            key='worst_lateness_ms', value='no command answered an odometry' if
            self._worst_lateness_ns is None else f'{self._worst_lateness_ns * 1e-6:.1f}'))
        self._worst_lateness_ns = None
        status.values.append(KeyValue(key='battery_V', value='not measured (motor.'
                                      'battery_voltage)' if self.battery_V is None
                                      else f'{self.battery_V:.3f}'))
        if self.settings.mode == 'adaptive':
            status.values += [KeyValue(key=f'estimate.{name}', value=f'{value:.6g}')
                              for name, value in zip(ADAPTED, self.settings.adaptive.parameters())]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status, self.latch.status('dynamic_controller: loop timing',
                                                  'wmr_control')]
        self.diagnostics_publisher.publish(array)

    def health(self, before: Dict[str, int]) -> Tuple[bytes, List[str]]:
        """Give the diagnostic level and what is wrong, from the counters' growth since before.

        ERROR: commands refused (non-finite) or timeouts (the motors were stopped by them);
        WARN: more than half of the commands saturated or late (``late_command``), or
        commands without feedforward.
        """
        grown = {key: value - before.get(key, 0) for key, value in self.counters.items()}
        level, problems = DiagnosticStatus.OK, []
        for key, what in (('rejected_non_finite', 'non-finite commands refused'),
                          ('timeouts', 'command or odometry timeouts')):
            if grown[key] > 0:
                level = DiagnosticStatus.ERROR
                problems.append(f'{grown[key]} {what}')
        if grown['commands'] and grown['saturated'] > grown['commands'] / 2:
            level = max(level, DiagnosticStatus.WARN)
            problems.append(f"{grown['saturated']} of {grown['commands']} commands saturated")
        if grown['commands'] and grown['late'] > grown['commands'] / 2:
            level = max(level, DiagnosticStatus.WARN)
            problems.append(f"{grown['late']} of {grown['commands']} commands left more than "
                            f'{self.settings.late_command_ns * 1e-6:g} ms after their odometry '
                            '(the host is late: the robot may rock where it should stand)')
        if grown['missing_feedforward'] > 0 and self.settings.mode != 'inversion':
            level = max(level, DiagnosticStatus.WARN)
            problems.append(f"{grown['missing_feedforward']} commands without cmd_accel")
        return level, problems

    def stop(self) -> None:
        """On shutdown: zero torque and duty, and the final counters."""
        self.shutting_down = True
        self._stopped = False
        self._stop('shutting down')
        self.diagnostics_callback()


def main(args=None) -> int:
    """Run the dynamic_controller node."""
    return run_node(DynamicController, args)


if __name__ == '__main__':
    sys.exit(main())
