"""The feedback supervisor: the model watches what each wheel does with the duty it is given.

Fed, sample by sample, the duties the motors applied over an interval and the wheel angles
the encoders gave at its end, it predicts from the robot's dynamic model (core/dynamics.py,
core/motor.py) how each wheel's speed should change, and names a wheel whose feedback cannot
be true:

- ``reversed``: the wheel is seen turning against its duty and speeding up that way while
  the model says its duty drives it hard the other way (a motor's leads or an encoder's
  A/B reversed);
- ``no_counts``: a duty the model says must turn the wheel, and not one count (an encoder
  dead or unplugged, or the wheel stalled or locked);
- ``overspeed``: the wheel seen faster than its motor can turn it at the battery's voltage,
  even lifted (encoder noise, or counts per turn set lower than the encoder gives).

Every test is a sign or a bound the model gets right with a wide margin: a model 25 % off
the robot, a dead band it lacks, a wheel in the air or a robot pushed by hand do not trip
it. A fault is latched: the caller stops the motors and keeps them stopped until ``clear``.
Time enters as ``t_s`` (the firmware's clock on a robot, the simulated one in a study).
"""

import collections
from dataclasses import dataclass
import math
from typing import Deque, Optional, Sequence, Tuple

from wmr_control.core.dynamics import body_acceleration, wheel_friction_N_m
from wmr_control.core.motor import DcMotor, MotorParams
from wmr_control.core.robot import RobotParams
from wmr_control.core.validation import check_positive
from wmr_control.errors import InvalidParameterError

WHEELS = ('right', 'left')
FAULT_KINDS = ('reversed', 'no_counts', 'overspeed')
#: What a user does about each fault, in one line.
FIXES = {
    'reversed': "its duty and its counts disagree in sign: swap that motor's two leads at "
                "the driver, or its encoder's A and B wires",
    'no_counts': "no encoder counts under a duty that must turn it: check that encoder's "
                 'plug and 5 V; if the wheel did not turn either, the motor, its driver or '
                 'a locked wheel',
    'overspeed': 'faster than its motor can turn it: encoder.counts_per_rev is lower than '
                 'the encoder gives (x2/x4 decoding, the gear ratio), or its signal is noisy',
}


@dataclass(frozen=True)
class SupervisorLimits:
    """How much evidence makes a fault.

    ``reversed``: over the last ``window_s`` the model's predicted change of the wheel's
    speed reaches ``min_predicted_rad_s`` one way while the measured one goes
    ``min_against_rad_s`` the other, the wheel seen turning against its duty, for
    ``confirm_s``. ``no_counts``: for ``min_silent_s`` and ``min_silent_samples``
    samples or more since the wheel's last count, the model run on from its speed then (a
    line fitted to the window's speeds) says it turned ``min_counts`` counts at least and
    still turns at ``min_speed_fraction`` of its no-load speed or more, driven by its duty.
    ``overspeed``: over the window, faster than ``overspeed_factor`` times the motor's
    no-load speed at the battery's voltage.
    """

    window_s: float = 0.05
    confirm_s: float = 0.01
    min_predicted_rad_s: float = 1.0
    min_against_rad_s: float = 1.5
    min_counts: float = 5.0
    min_silent_s: float = 0.02
    min_silent_samples: int = 2
    min_speed_fraction: float = 0.15
    overspeed_factor: float = 1.3

    def __post_init__(self):
        for name in ('window_s', 'min_predicted_rad_s', 'min_against_rad_s', 'min_counts',
                     'min_silent_s', 'min_speed_fraction'):
            check_positive('SupervisorLimits', name, getattr(self, name))
        if not (math.isfinite(self.confirm_s) and self.confirm_s >= 0.0):
            raise InvalidParameterError('SupervisorLimits.confirm_s must be >= 0 s, got '
                                        f'{self.confirm_s!r}')
        if not self.overspeed_factor > 1.0:
            raise InvalidParameterError('SupervisorLimits.overspeed_factor must be > 1 (a '
                                        'healthy wheel reaches its no-load speed), got '
                                        f'{self.overspeed_factor!r}')


@dataclass(frozen=True)
class WheelFault:
    """A wheel whose feedback cannot be true, and when it was found (``t_s``)."""

    wheel: str
    kind: str
    t_s: float
    detail: str = ''

    @property
    def message(self) -> str:
        """One line: the wheel, the fault, what was seen, what to do."""
        seen = f' ({self.detail})' if self.detail else ''
        return f'{self.wheel} wheel: {self.kind}{seen}: {FIXES[self.kind]}'


class FeedbackSupervisor:
    """Compare each wheel's encoder with what the model says its duty makes it do.

    ``update(t_s, duties, angles_rad)`` per sample: the duties (right, left) applied since
    the previous sample and the wheel angles [rad] at ``t_s``, counted by encoders of
    ``counts_per_rev``. Gives the fault when one is found (then ``fault`` holds it until
    ``clear``), else None.
    """

    def __init__(self, robot: RobotParams, motor: MotorParams, counts_per_rev: int,
                 limits: SupervisorLimits = SupervisorLimits()):
        check_positive('FeedbackSupervisor', 'counts_per_rev', counts_per_rev)
        self.robot = robot
        self.motor = DcMotor(motor)
        self.limits = limits
        self.count_rad = 2.0 * math.pi / counts_per_rev
        self.no_load_rad_s = motor.no_load_speed_rad_s
        self.fault: Optional[WheelFault] = None
        self.clear()

    def clear(self) -> None:
        """Forget the fault and the history: a deliberate act (the user fixed the robot)."""
        self.fault = None
        self.rebase()

    def rebase(self) -> None:
        """Forget the history, not the fault: the next sample is a first.

        After a new connection, a firmware reset, a clock that went back.
        """
        self._last: Optional[Tuple[float, Tuple[float, float]]] = None
        self._speeds: Optional[Tuple[float, float]] = None
        # (t_s, dt_s, predicted change, measured change, duties, speeds) per sample.
        self._window: Deque[tuple] = collections.deque()
        self._against_since = [math.inf, math.inf]
        # Since each wheel's last count: how many samples, and the model's speed and travel
        # from the wheel's speed over the window before.
        self._silent_s = [0.0, 0.0]
        self._silent_samples = [0, 0]
        self._silent_speed = [0.0, 0.0]
        self._silent_travel = [0.0, 0.0]

    def predicted_accelerations(self, duties: Sequence[float],
                                speeds_rad_s: Sequence[float]) -> Tuple[float, float]:
        """Give each wheel's angular acceleration [rad/s^2] the model expects (right, left)."""
        robot = self.robot
        torques = [self.motor.torque_N_m(duty, speed) - wheel_friction_N_m(robot, speed)
                   for duty, speed in zip(duties, speeds_rad_s)]
        r, half_track = robot.wheel_radius_m, robot.half_track_m
        v = r * (speeds_rad_s[0] + speeds_rad_s[1]) / 2.0
        w = r * (speeds_rad_s[0] - speeds_rad_s[1]) / (2.0 * half_track)
        v_dot, w_dot = body_acceleration(robot, v, w, torques[0], torques[1])
        return (v_dot + half_track * w_dot) / r, (v_dot - half_track * w_dot) / r

    def update(self, t_s: float, duties: Sequence[float], angles_rad: Sequence[float],
               battery_V: Optional[float] = None) -> Optional[WheelFault]:
        """Take one sample; give a newly found fault, else None."""
        if self.fault is not None:
            return None
        angles = (float(angles_rad[0]), float(angles_rad[1]))
        if self._last is None or t_s <= self._last[0]:
            self.rebase()
            self._last = (t_s, angles)
            return None
        t_last, angles_last = self._last
        dt = t_s - t_last
        self._last = (t_s, angles)
        speeds = ((angles[0] - angles_last[0]) / dt, (angles[1] - angles_last[1]) / dt)
        before, self._speeds = self._speeds, speeds
        if before is None:
            return None
        duties = (float(duties[0]), float(duties[1]))
        accelerations = self.predicted_accelerations(duties, before)
        self._window.append((t_s, dt, (accelerations[0] * dt, accelerations[1] * dt),
                             (speeds[0] - before[0], speeds[1] - before[1]), duties, speeds))
        while self._window and self._window[0][0] <= t_s - self.limits.window_s:
            self._window.popleft()
        self._follow_silence(dt, duties, speeds, before, (angles[0] != angles_last[0],
                                                          angles[1] != angles_last[1]))
        self.fault = self._judge(t_s, battery_V)
        return self.fault

    def _follow_silence(self, dt: float, duties: Tuple[float, float],
                        speeds: Tuple[float, float], before: Tuple[float, float],
                        moved: Tuple[bool, bool]) -> None:
        """Run the model on for a wheel that gave no count, from its speed before."""
        for i in (0, 1):
            if moved[i]:
                self._silent_s[i] = 0.0
                self._silent_samples[i] = 0
            elif self._silent_samples[i] == 0:
                self._silent_speed[i] = self._speed_before(i, before[i])
                self._silent_travel[i] = 0.0
        model_speeds = [speeds[i] if moved[i] else self._silent_speed[i] for i in (0, 1)]
        accelerations = self.predicted_accelerations(duties, model_speeds)
        for i in (0, 1):
            if not moved[i]:
                self._silent_s[i] += dt
                self._silent_samples[i] += 1
                self._silent_speed[i] += accelerations[i] * dt
                self._silent_travel[i] += self._silent_speed[i] * dt

    def _speed_before(self, wheel: int, last_period: float) -> float:
        """Give a wheel's speed at the end of the samples before the newest [rad/s].

        A line through the window's period-mean speeds (each at its period's middle): one
        period's speed is too noisy, their mean lags a wheel that slows down. With no
        earlier sample in the window (a slow loop), ``last_period``'s.
        """
        earlier = list(self._window)[:-1]
        if not earlier:
            return last_period
        times = [sample[0] - 0.5 * sample[1] for sample in earlier]
        speeds = [sample[5][wheel] for sample in earlier]
        mean_t, mean_speed = sum(times) / len(times), sum(speeds) / len(speeds)
        spread = sum((t - mean_t) ** 2 for t in times)
        if spread == 0.0:
            return mean_speed
        slope = sum((t - mean_t) * (v - mean_speed) for t, v in zip(times, speeds)) / spread
        return mean_speed + slope * (earlier[-1][0] - mean_t)

    def _judge(self, t_s: float, battery_V: Optional[float]) -> Optional[WheelFault]:
        limits = self.limits
        window = self._window
        span = sum(sample[1] for sample in window)
        battery = self.motor.battery_voltage_V if battery_V is None else battery_V
        no_load = self.no_load_rad_s * battery / self.motor.battery_voltage_V
        for index, wheel in enumerate(WHEELS):
            duty = window[-1][4][index]
            speed_now = window[-1][5][index]
            speed = sum(sample[5][index] * sample[1] for sample in window) / span
            if abs(speed) > limits.overspeed_factor * no_load:
                return WheelFault(wheel, 'overspeed', t_s,
                                  f'{abs(speed):.1f} rad/s, the motor gives {no_load:.1f} at most')
            silent_speed = self._silent_speed[index]
            if self._silent_s[index] >= limits.min_silent_s - 1e-9 and \
                    self._silent_samples[index] >= limits.min_silent_samples and \
                    abs(self._silent_travel[index]) >= limits.min_counts * self.count_rad and \
                    abs(silent_speed) >= limits.min_speed_fraction * no_load and \
                    duty * silent_speed > 0.0:
                return WheelFault(wheel, 'no_counts', t_s,
                                  f'duty {duty:+.2f}; the model says {silent_speed:+.1f} rad/s')
            predicted = sum(sample[2][index] for sample in window)
            measured = sum(sample[3][index] for sample in window)
            against = (predicted * measured < 0.0
                       and abs(predicted) >= limits.min_predicted_rad_s
                       and abs(measured) >= limits.min_against_rad_s
                       and speed_now * duty < 0.0)
            if not against:
                self._against_since[index] = math.inf
                continue
            self._against_since[index] = min(self._against_since[index], t_s)
            if t_s - self._against_since[index] >= limits.confirm_s - 1e-9 * (1.0 + t_s):
                return WheelFault(wheel, 'reversed', t_s,
                                  f'duty {duty:+.2f}, turning {speed_now:+.1f} rad/s')
        return None
