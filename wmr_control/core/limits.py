"""Limits on the commanded body velocities, like diff_drive_controller's SpeedLimiter.

A limit of 0 means no limit (the paper's runs use none). Pure: the time step comes in.
"""

from dataclasses import dataclass
import math
from typing import Tuple

from wmr_control.core.validation import check_non_negative


@dataclass(frozen=True)
class CommandLimits:
    """Bounds on |v| [m/s], |w| [rad/s], |v_dot| [m/s^2], |w_dot| [rad/s^2]; 0 = unlimited."""

    max_v_m_s: float = 0.0
    max_w_rad_s: float = 0.0
    max_accel_v_m_s2: float = 0.0
    max_accel_w_rad_s2: float = 0.0

    def __post_init__(self):
        for name in ('max_v_m_s', 'max_w_rad_s', 'max_accel_v_m_s2', 'max_accel_w_rad_s2'):
            check_non_negative('CommandLimits', name, getattr(self, name))


def _clamp(value: float, limit: float) -> float:
    return value if limit == 0.0 or abs(value) <= limit else math.copysign(limit, value)


class SpeedLimiter:
    """Clamp (v, w) to the speed limits and their change per step to the acceleration limits.

    ``limit`` returns the limited command and whether anything was cut, so callers can count.
    """

    def __init__(self, limits: CommandLimits = CommandLimits()):
        self.limits = limits
        self._last = (0.0, 0.0)

    def reset(self, v: float = 0.0, w: float = 0.0) -> None:
        """Forget the history (after a stop the ramp starts again from (v, w))."""
        self._last = (v, w)

    def limit(self, v: float, w: float, dt_s: float) -> Tuple[float, float, bool]:
        """Limited (v, w) after ``dt_s`` seconds since the previous command, and if it cut."""
        limits = self.limits
        new_v = _clamp(v, limits.max_v_m_s)
        new_w = _clamp(w, limits.max_w_rad_s)
        if dt_s > 0.0:
            last_v, last_w = self._last
            if limits.max_accel_v_m_s2:
                step = limits.max_accel_v_m_s2 * dt_s
                new_v = min(max(new_v, last_v - step), last_v + step)
            if limits.max_accel_w_rad_s2:
                step = limits.max_accel_w_rad_s2 * dt_s
                new_w = min(max(new_w, last_w - step), last_w + step)
        self._last = (new_v, new_w)
        return new_v, new_w, (new_v != v or new_w != w)
