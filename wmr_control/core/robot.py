"""Robot parameters and the kinematics of a differential-drive robot.

Frames follow REP 103: x forward, y left, angles counter-clockwise. The robot's reference
point P is the midpoint of the wheel axle (base_link); the centre of mass C lies a distance
``com_offset_m`` (the paper's ``a``, Table 1's ``b``) ahead of P on the robot's x axis.

A pose is a tuple ``(x_m, y_m, theta_rad)``; body velocities are ``(v_m_s, w_rad_s)``; wheel
speeds are ``(right_rad_s, left_rad_s)`` in the paper's order (right first).
"""

from dataclasses import dataclass
import math
from typing import Tuple

from wmr_control.core.validation import check_finite, check_non_negative, check_positive
from wmr_control.errors import InvalidParameterError

Pose = Tuple[float, float, float]

TRACKED_POINTS = ('P', 'C')


@dataclass(frozen=True)
class RobotParams:
    """Rigid-body and wheel parameters in SI units. Defaults: the paper's Table 1.

    Friction acts at each wheel: ``viscous * phi_dot + coulomb * tanh(phi_dot / coulomb_speed)``
    (the tanh is a smooth sign that keeps the model integrable through zero speed).
    """

    mass_kg: float = 10.0
    inertia_kg_m2: float = 5.0            # about the centre of mass C (the paper's J = I_c)
    wheel_radius_m: float = 0.05          # the paper's R_a (also r)
    half_track_m: float = 0.5             # the paper's L: wheel to axle midpoint
    com_offset_m: float = 0.05            # the paper's a (Table 1's b): P to C, forward
    viscous_friction_N_m_s: float = 0.0   # per wheel, N m per rad/s
    coulomb_friction_N_m: float = 0.0     # per wheel
    coulomb_speed_rad_s: float = 0.05     # width of the smooth sign
    # The right wheel's diameter over the left's (UMBmark's E_d, as calibrate measures it);
    # wheel_radius_m is their mean. Only the odometry counts each wheel by its own radius:
    # the dynamic model takes the mean (a fraction of a percent is within its feedback).
    wheel_diameter_ratio: float = 1.0

    def __post_init__(self):
        owner = 'RobotParams'
        check_positive(owner, 'mass_kg', self.mass_kg)
        check_positive(owner, 'inertia_kg_m2', self.inertia_kg_m2)
        check_positive(owner, 'wheel_radius_m', self.wheel_radius_m)
        check_positive(owner, 'half_track_m', self.half_track_m)
        check_finite(owner, 'com_offset_m', self.com_offset_m)
        check_non_negative(owner, 'viscous_friction_N_m_s', self.viscous_friction_N_m_s)
        check_non_negative(owner, 'coulomb_friction_N_m', self.coulomb_friction_N_m)
        check_positive(owner, 'coulomb_speed_rad_s', self.coulomb_speed_rad_s)
        check_positive(owner, 'wheel_diameter_ratio', self.wheel_diameter_ratio)

    @property
    def right_wheel_radius_m(self) -> float:
        """The right wheel's radius: the mean radius scaled by the diameter ratio."""
        ratio = self.wheel_diameter_ratio
        return self.wheel_radius_m * (2.0 * ratio / (ratio + 1.0))

    @property
    def left_wheel_radius_m(self) -> float:
        """The left wheel's radius (right and left average to wheel_radius_m)."""
        return self.wheel_radius_m * (2.0 / (self.wheel_diameter_ratio + 1.0))

    @property
    def inertia_about_p_kg_m2(self) -> float:
        """Rotational inertia of the reduced model, I_c + m a^2 (eq. 38's M-bar[1, 1])."""
        return self.inertia_kg_m2 + self.mass_kg * self.com_offset_m ** 2


def wheels_to_body(params: RobotParams, right_rad_s: float,
                   left_rad_s: float) -> Tuple[float, float]:
    """Wheel speeds -> (v [m/s], w [rad/s]) (paper eqs. 5-6)."""
    r = params.wheel_radius_m
    return (r * (right_rad_s + left_rad_s) / 2.0,
            r * (right_rad_s - left_rad_s) / (2.0 * params.half_track_m))


def body_to_wheels(params: RobotParams, v_m_s: float,
                   w_rad_s: float) -> Tuple[float, float]:
    """(v [m/s], w [rad/s]) -> wheel speeds (right, left) [rad/s]; inverse of wheels_to_body."""
    r = params.wheel_radius_m
    half_track = params.half_track_m
    return ((v_m_s + half_track * w_rad_s) / r, (v_m_s - half_track * w_rad_s) / r)


def point_offset_m(params: RobotParams, tracked_point: str) -> float:
    """Distance ahead of P of the tracked point: 0 for P, ``com_offset_m`` for C."""
    if tracked_point == 'P':
        return 0.0
    if tracked_point == 'C':
        return params.com_offset_m
    raise InvalidParameterError(
        f'tracked_point must be one of {TRACKED_POINTS}, got {tracked_point!r}')


def offset_pose(pose: Pose, offset_m: float) -> Pose:
    """Pose of the point ``offset_m`` ahead on the robot's x axis, same heading.

    With ``offset_m = a`` this maps the pose of P to that of C (and ``-a`` maps back).
    """
    x, y, theta = pose
    return (x + offset_m * math.cos(theta), y + offset_m * math.sin(theta), theta)


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    wrapped = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped
