"""How a robot's wheels are wired to the firmware's channels, and finding it out.

The firmware drives two motor channels and counts two encoder channels, each named left and
right; a robot as users build it may have a motor's leads or an encoder's A/B reversed, or
the left and right motors (or encoders) on each other's channels. ``Wiring`` says which,
and maps between the wheels (what the controllers and the odometry speak of) and the
channels (what goes over the link), so that none of it needs rewiring or re-flashing.

``diagnose`` finds the Wiring from single-wheel pulses: each motor channel driven alone,
forwards then backwards, the counts on both encoder channels, and which wheel was seen to
turn which way (the user's eye with the wheels lifted, or a simulator's truth). From counts
alone a reversed motor and a reversed encoder look the same (the counts run against the
duty); what the wheel did tells them apart. The same pulses give each wheel's speed at a
known duty, which the motor's no-load speed checks the counts per turn against, and the
duty where each wheel starts (the dead band).
"""

from dataclasses import dataclass, field
import math
from typing import Dict, List, Optional, Sequence, Tuple

from wmr_control.core.motor import MotorParams
from wmr_control.errors import InvalidParameterError

WHEELS = ('left', 'right')
#: The measured speed over the motor's no-load speed at the pulse's duty (the duty where the
#: wheel started taken as its dead band), on a robot whose counts per turn are right: up to
#: 1 for a lifted wheel, about 0.83 for one on the ground pivoting the default robot, 0.63
#: with the friction a heavier robot has and the model lacks (bench/bench_bringup.py). The
#: middle of those, by ratio: a share within a factor of 1.41 of it is right, one a power
#: of two off is x2 or x4 decoding.
EXPECTED_SPEED_SHARE = 0.78
#: Fewer counts than this in a pulse, or than this share of what the configured counts per
#: turn give at no-load speed: the encoder gave none of its own (on the ground the wheel
#: not driven turns too, about a sixth as far, and its encoder counts that).
MIN_PULSE_COUNTS = 8
MIN_PULSE_SHARE = 0.3


@dataclass(frozen=True)
class Wiring:
    """Which firmware channel each wheel's motor and encoder is on, and which way round.

    ``motors_swapped``: the left motor channel drives the right wheel (and the right the
    left); ``encoders_swapped`` likewise for the encoder channels. ``left_motor_reversed``: a
    positive duty turns the left wheel backwards (its leads reversed); ``left_encoder_reversed``:
    the left wheel turning forwards counts down (its A and B reversed). Forwards is the way
    that drives the robot forwards.
    """

    motors_swapped: bool = False
    encoders_swapped: bool = False
    left_motor_reversed: bool = False
    right_motor_reversed: bool = False
    left_encoder_reversed: bool = False
    right_encoder_reversed: bool = False

    @property
    def identity(self) -> bool:
        """Tell whether this is the wiring as the firmware names it: nothing to undo."""
        return self == Wiring()

    def _motor_signs(self) -> Tuple[int, int]:
        return (-1 if self.left_motor_reversed else 1, -1 if self.right_motor_reversed else 1)

    def channel_duties(self, left: float, right: float) -> Tuple[float, float]:
        """Give the (left, right) channel duties that drive the wheels at ``left``, ``right``."""
        sign_left, sign_right = self._motor_signs()
        left, right = sign_left * left, sign_right * right
        return (right, left) if self.motors_swapped else (left, right)

    def wheel_duties(self, channel_left: float, channel_right: float) -> Tuple[float, float]:
        """Give the (left, right) wheel duties of the channel duties (the firmware's echo)."""
        if self.motors_swapped:
            channel_left, channel_right = channel_right, channel_left
        sign_left, sign_right = self._motor_signs()
        return sign_left * channel_left, sign_right * channel_right

    def wheel_counts(self, channel_left: int, channel_right: int) -> Tuple[int, int]:
        """Give the (left, right) wheel counts (forwards up) of the encoder channels' counts."""
        if self.encoders_swapped:
            channel_left, channel_right = channel_right, channel_left
        return (-channel_left if self.left_encoder_reversed else channel_left,
                -channel_right if self.right_encoder_reversed else channel_right)

    def parameters(self) -> Dict[str, bool]:
        """Give the ``wiring.*`` values of serial_bridge that undo this wiring."""
        return {f'wiring.{name}': getattr(self, name) for name in WIRING_FIELDS}


WIRING_FIELDS = ('motors_swapped', 'encoders_swapped', 'left_motor_reversed',
                 'right_motor_reversed', 'left_encoder_reversed', 'right_encoder_reversed')


@dataclass(frozen=True)
class Pulse:
    """One motor channel driven alone, and what it did.

    ``channel``: the motor channel driven ('left' or 'right'); ``duty``: its duty (its sign
    the direction), for ``seconds``; ``counts``: the (left, right) encoder channels' count
    changes over the pulse; ``speed_counts_s``: the (left, right) channels' mean rate over
    its second half [counts/s]; ``seen``: the wheel that turned and which way (+1 forwards,
    -1 backwards), None where no wheel turned; ``start_duty``: the |duty| at which the
    counts first moved on a slow ramp before the pulse (None: not ramped, or they never
    did).
    """

    channel: str
    duty: float
    seconds: float
    counts: Tuple[int, int]
    speed_counts_s: Tuple[float, float]
    seen: Optional[Tuple[str, int]]
    start_duty: Optional[float] = None

    def __post_init__(self):
        if self.channel not in WHEELS:
            raise InvalidParameterError(f"Pulse.channel must be 'left' or 'right', got "
                                        f'{self.channel!r}')
        if not (math.isfinite(self.duty) and self.duty != 0.0 and abs(self.duty) <= 1.0):
            raise InvalidParameterError(f'Pulse.duty must be a non-zero duty in [-1, 1], got '
                                        f'{self.duty!r}')
        if self.seen is not None and (self.seen[0] not in WHEELS or self.seen[1] not in (-1, 1)):
            raise InvalidParameterError('Pulse.seen must be (wheel, +1 or -1) or None, got '
                                        f'{self.seen!r}')


@dataclass(frozen=True)
class Finding:
    """One thing bring-up found: the wheel (or None: the robot), what, and the fix."""

    wheel: Optional[str]
    fault: str
    message: str
    fix: str
    corrected: bool      # the package undoes it (a parameter); else the user must act

    def line(self) -> str:
        """Give the finding in one line: what, then the fix."""
        where = f'{self.wheel} wheel: ' if self.wheel else ''
        return f'{where}{self.message}. Fix: {self.fix}'


@dataclass(frozen=True)
class Diagnosis:
    """What the pulses showed: the wiring, the counts per turn and what else was found."""

    wiring: Wiring
    counts_per_rev: int
    findings: List[Finding] = field(default_factory=list)
    start_duty: Dict[str, float] = field(default_factory=dict)
    speed_share: Dict[str, float] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """Tell whether the robot is wired as configured: nothing found."""
        return not self.findings

    @property
    def fixable(self) -> bool:
        """Tell whether every finding is one the package undoes (parameters, no rewiring)."""
        return all(finding.corrected for finding in self.findings)


def no_load_speed_rad_s(motor: MotorParams, duty: float, deadband_duty: float) -> float:
    """Give the wheel's speed with no load at ``duty`` [rad/s]: the back-EMF equals the drive."""
    magnitude = min(abs(duty), motor.max_duty)
    if magnitude <= deadband_duty:
        return 0.0
    volts = motor.battery_voltage_V * motor.max_duty * (magnitude - deadband_duty) / (
        motor.max_duty - deadband_duty)
    return volts / (motor.back_emf_constant_V_s_per_rad * motor.gear_ratio)


def diagnose(pulses: Sequence[Pulse], counts_per_rev: int, motor: MotorParams) -> Diagnosis:
    """Find the Wiring, and anything else wrong, from pulses of each channel both ways.

    Each motor channel needs a forward (positive) pulse; a backward one, where given, must
    mirror it. ``counts_per_rev`` and ``motor`` are what the robot is configured with.
    """
    findings: List[Finding] = []
    drives: Dict[str, Tuple[str, int]] = {}        # motor channel -> (wheel, direction)
    counted_by: Dict[str, Tuple[str, int]] = {}    # wheel -> (encoder channel, sign)
    speed_share: Dict[str, float] = {}
    start_duty: Dict[str, float] = {}
    for channel in WHEELS:
        forward = [pulse for pulse in pulses if pulse.channel == channel and pulse.duty > 0.0]
        if not forward:
            raise InvalidParameterError(f'diagnose: no forward pulse of the {channel} motor '
                                        'channel')
        pulse = forward[-1]
        magnitudes = [abs(count) for count in pulse.counts]
        counting = WHEELS[magnitudes.index(max(magnitudes))]
        counts = pulse.counts[WHEELS.index(counting)]
        no_load_counts = no_load_speed_rad_s(motor, pulse.duty, 0.0) * pulse.seconds * \
            counts_per_rev / (2.0 * math.pi)
        counted = abs(counts) >= max(MIN_PULSE_COUNTS, MIN_PULSE_SHARE * no_load_counts)
        if pulse.seen is None:
            if counted:
                findings.append(Finding(
                    None, 'unseen_counts', f'the {channel} motor channel made the {counting} '
                    f'encoder count ({counts:+d}) but no wheel was seen to turn',
                    'watch the wheels during the pulses (lifted, where you can see them) and '
                    'run bringup again', False))
            else:
                findings.append(Finding(
                    None, 'motor_dead', f'the {channel} motor channel turned no wheel and no '
                    'encoder counted',
                    f"check the {channel} motor's leads at the driver, the driver's power and "
                    'enable pins, and that the battery is on (a duty under the dead band '
                    'turns nothing either)', False))
            continue
        wheel, direction = pulse.seen
        if any(driven[0] == wheel for driven in drives.values()):
            findings.append(Finding(
                wheel, 'one_motor_twice', f'both motor channels turned the {wheel} wheel',
                "check the driver's wiring: each channel must go to a motor of its own", False))
            continue
        drives[channel] = (wheel, direction)
        if not counted:
            findings.append(Finding(
                wheel, 'encoder_dead', f'it turned (driven by the {channel} motor channel) '
                'but no encoder counted',
                f"check the {wheel} encoder's power, ground and A/B leads (on the pins "
                'firmware/README.md names): an encoder unplugged or unpowered gives no counts',
                False))
            continue
        if counting in [used[0] for used in counted_by.values()]:
            findings.append(Finding(
                wheel, 'one_encoder_twice', f'both wheels counted on the {counting} encoder '
                'channel', 'check the encoder leads: each encoder goes to a channel of its '
                'own', False))
            continue
        counted_by[wheel] = (counting, 1 if counts * direction > 0 else -1)
        # The wheel's speed at the pulse's duty against the motor's no-load speed there, with
        # this wheel's own dead band where the ramp found it.
        if pulse.start_duty is not None:
            start_duty[wheel] = pulse.start_duty
        no_load = no_load_speed_rad_s(motor, pulse.duty, min(start_duty.get(wheel, 0.0),
                                                             0.5 * abs(pulse.duty)))
        speed = abs(pulse.speed_counts_s[WHEELS.index(counting)]) * 2.0 * math.pi / \
            counts_per_rev
        if no_load > 0.0:
            speed_share[wheel] = speed / no_load
        backward = [other for other in pulses if other.channel == channel and other.duty < 0.0]
        if backward and backward[-1].seen is not None and backward[-1].seen != (
                wheel, -direction):
            findings.append(Finding(
                wheel, 'not_reversible', f'driven backwards by the {channel} motor channel it '
                f'did not turn backwards (seen: {backward[-1].seen})',
                "check the driver's direction pin for that channel", False))
    wiring = Wiring(
        motors_swapped=drives.get('left', ('left', 1))[0] == 'right' and
        drives.get('right', ('right', 1))[0] == 'left',
        encoders_swapped=counted_by.get('left', ('left', 1))[0] == 'right' and
        counted_by.get('right', ('right', 1))[0] == 'left',
        left_motor_reversed=_direction_of(drives, 'left') < 0,
        right_motor_reversed=_direction_of(drives, 'right') < 0,
        left_encoder_reversed=counted_by.get('left', ('', 1))[1] < 0,
        right_encoder_reversed=counted_by.get('right', ('', 1))[1] < 0)
    findings += _wiring_findings(wiring, drives, counted_by)
    counts, counts_findings = _counts_per_rev(counts_per_rev, speed_share)
    return Diagnosis(wiring, counts, findings + counts_findings, start_duty, speed_share)


def _direction_of(drives: Dict[str, Tuple[str, int]], wheel: str) -> int:
    """Give which way a positive duty turns ``wheel`` (+1 where no channel was seen to)."""
    for driven, direction in drives.values():
        if driven == wheel:
            return direction
    return 1


def _wiring_findings(wiring: Wiring, drives, counted_by) -> List[Finding]:
    findings = []
    if wiring.motors_swapped:
        findings.append(Finding(None, 'motors_swapped', 'the left motor channel drives the '
                                'right wheel and the right channel the left',
                                'corrected: wiring.motors_swapped (or swap the motor leads '
                                'at the driver)', True))
    if wiring.encoders_swapped:
        findings.append(Finding(None, 'encoders_swapped', 'the left encoder channel counts '
                                'the right wheel and the right channel the left',
                                'corrected: wiring.encoders_swapped (or swap the encoder '
                                'plugs)', True))
    for wheel in WHEELS:
        if getattr(wiring, f'{wheel}_motor_reversed'):
            findings.append(Finding(wheel, 'motor_reversed', 'a forward duty turns it '
                                    'backwards (its motor leads are reversed)',
                                    f'corrected: wiring.{wheel}_motor_reversed (or swap its '
                                    'two motor leads at the driver)', True))
        if getattr(wiring, f'{wheel}_encoder_reversed'):
            findings.append(Finding(wheel, 'encoder_reversed', 'turning forwards it counts '
                                    'down (its encoder A and B are reversed)',
                                    f'corrected: wiring.{wheel}_encoder_reversed (or swap '
                                    'its A and B leads)', True))
    return findings


def _counts_per_rev(configured: int, speed_share: Dict[str, float]
                    ) -> Tuple[int, List[Finding]]:
    """Judge the counts per turn from each wheel's speed: the corrected value, findings.

    A wheel's share of the no-load speed off EXPECTED_SPEED_SHARE by a power of two is
    x2 or x4 decoding (or an encoder of other counts); both wheels off alike is corrected,
    one wheel alone cannot be (one parameter counts both).
    """
    factors = {wheel: 2.0 ** round(math.log2(share / EXPECTED_SPEED_SHARE))
               for wheel, share in speed_share.items() if share > 0.0}
    if not factors or set(factors.values()) == {1.0}:
        return configured, []
    detail = ', '.join(f'{wheel} {speed_share[wheel]:.2f}' for wheel in sorted(factors))
    said = (f"the wheels turn at {detail} of the motor's no-load speed by the configured "
            f'{configured} counts per turn')
    if len(set(factors.values())) > 1:
        odd = [f'{wheel} x{factor:g}' for wheel, factor in sorted(factors.items())]
        return configured, [Finding(
            None, 'counts_per_rev', f'{said}: the encoders count differently ({", ".join(odd)})',
            'check that both encoders are the same model and wired alike (both channels on '
            'each): one counts_per_rev serves both wheels', False)]
    factor = next(iter(factors.values()))
    if factor < 1.0 / 4.0 or factor > 4.0:
        return configured, [Finding(
            None, 'counts_per_rev', f'{said}: far off any decoding',
            "check encoder.counts_per_rev and motor.gear_ratio against the motor's data "
            'sheet', False)]
    corrected = int(round(configured * factor))
    return corrected, [Finding(
        None, 'counts_per_rev', f'{said}: the encoders give about {corrected} (x{factor:g} '
        'decoding or encoder)', f'corrected: encoder.counts_per_rev {corrected} (if the '
        f'gearbox is not {_ratio(factor)} off the configured motor.gear_ratio)', True)]


def _ratio(factor: float) -> str:
    return f'{factor:g}x' if factor >= 1.0 else f'1/{1.0 / factor:g}'
