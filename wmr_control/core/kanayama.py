"""Kanayama's kinematic tracking law (paper eq. 47; Kanayama et al., 1990).

    e = R(theta) (q_r - q)                                    (eq. 39, e_theta wrapped)
    v_c = v_r cos e_theta + k_x e_x
    w_c = w_r + v_r (k_y e_y + k_theta sin e_theta)

Driving backward (v_r < 0) the heading term turns the robot the wrong way: with Kanayama's
Lyapunov function V = (e_x^2 + e_y^2) / 2 + (1 - cos e_theta) / k_y the law gives dV/dt =
-k_x e_x^2 - v_r (k_theta / k_y) sin^2 e_theta, which grows with a heading error when v_r is
negative. So the heading gain takes the sign of v_r: w_c = w_r + v_r (k_y e_y + sign(v_r)
k_theta sin e_theta), and dV/dt = -k_x e_x^2 - |v_r| (k_theta / k_y) sin^2 e_theta for
either direction. Forward (v_r >= 0) this is the paper's law, to the bit.

The law assumes the tracked point moves like a unicycle. That is true of the axle midpoint
P; the centre of mass C, a distance a ahead, also moves sideways at a*w when turning, which
leaves an error no gain removes (paper-notes, "The tracked point"). ``command_rate`` gives
the analytic time derivative of (v_c, w_c) that the computed-torque law needs as
feedforward, for a tracked point at any offset d ahead of P: in the robot frame that point
moves at (v, d w), so

    e_x_dot = w e_y - v + v_r cos e_theta
    e_y_dot = -w e_x - d w + v_r sin e_theta
    e_theta_dot = w_r - w
"""

from dataclasses import dataclass
import math
from typing import NamedTuple, Tuple

from wmr_control.core.robot import Pose, wrap_angle
from wmr_control.core.trajectories import ReferenceSample
from wmr_control.core.validation import check_positive


@dataclass(frozen=True)
class KanayamaGains:
    """Gains in SI units; defaults from the paper's Table 1 (converted: see paper-notes).

    k_y = k_theta^2 / 4 damps the lateral error critically.
    """

    k_x_1_s: float = 10.0
    k_y_1_m2: float = 64.0
    k_theta_1_m: float = 16.0

    def __post_init__(self):
        check_positive('KanayamaGains', 'k_x_1_s', self.k_x_1_s)
        check_positive('KanayamaGains', 'k_y_1_m2', self.k_y_1_m2)
        check_positive('KanayamaGains', 'k_theta_1_m', self.k_theta_1_m)


class TrackingError(NamedTuple):
    """Error of the tracked point in the robot frame: along, across [m], heading [rad]."""

    e_x_m: float
    e_y_m: float
    e_theta_rad: float


def tracking_error(pose: Pose, reference: Pose) -> TrackingError:
    """Compute e = R(theta) (q_r - q), e_theta wrapped to (-pi, pi] (eq. 39)."""
    x, y, theta = pose
    dx = reference[0] - x
    dy = reference[1] - y
    cos_t, sin_t = math.cos(theta), math.sin(theta)
    return TrackingError(cos_t * dx + sin_t * dy, -sin_t * dx + cos_t * dy,
                         wrap_angle(reference[2] - theta))


class KanayamaController:
    """Pose error -> commanded body velocities (v_c, w_c)."""

    def __init__(self, gains: KanayamaGains = KanayamaGains()):
        self.gains = gains

    def command(self, error: TrackingError, reference: ReferenceSample) -> Tuple[float, float]:
        """(v_c [m/s], w_c [rad/s]) for the tracking error and the reference's feedforward."""
        gains = self.gains
        v_r = reference.v_m_s
        e_x, e_y, e_theta = error
        return (v_r * math.cos(e_theta) + gains.k_x_1_s * e_x,
                reference.w_rad_s + v_r * (gains.k_y_1_m2 * e_y
                                           + heading_gain(gains, v_r) * math.sin(e_theta)))

    def command_rate(self, error: TrackingError, reference: ReferenceSample, v_m_s: float,
                     w_rad_s: float, point_offset_m: float) -> Tuple[float, float]:
        """d/dt (v_c, w_c) given the robot's body velocities and the tracked point's offset."""
        gains = self.gains
        e_x, e_y, e_theta = error
        v_r = reference.v_m_s
        v_r_dot = reference.v_dot_m_s2
        sin_e, cos_e = math.sin(e_theta), math.cos(e_theta)
        e_x_dot = w_rad_s * e_y - v_m_s + v_r * cos_e
        e_y_dot = -w_rad_s * e_x - point_offset_m * w_rad_s + v_r * sin_e
        e_theta_dot = reference.w_rad_s - w_rad_s
        k_theta = heading_gain(gains, v_r)
        v_c_dot = v_r_dot * cos_e - v_r * sin_e * e_theta_dot + gains.k_x_1_s * e_x_dot
        w_c_dot = (reference.w_dot_rad_s2
                   + v_r_dot * (gains.k_y_1_m2 * e_y + k_theta * sin_e)
                   + v_r * (gains.k_y_1_m2 * e_y_dot + k_theta * cos_e * e_theta_dot))
        return v_c_dot, w_c_dot


def heading_gain(gains: KanayamaGains, v_r_m_s: float) -> float:
    """k_theta with the sign of the reference speed (+ at rest): stable in either direction."""
    return gains.k_theta_1_m if v_r_m_s >= 0.0 else -gains.k_theta_1_m
