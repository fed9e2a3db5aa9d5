"""The loop's timing watched: a host too late for the loop stops the robot.

Each wheel command answers a sample (an odometry message); its lateness is how long after
that sample it left. With the default gains the loop holds the robot still while a command
acts within about 0.1 s of its sample and rocks it from 0.12 s on (the study's delay sweep,
test_robustness.py), so a host that makes most commands later than that cannot be left to
drive: the guard names it, the caller stops the motors and keeps them stopped until
``clear`` (a deliberate act, once the host keeps up). One late burst (a collection, a page
fault) is not a fault: more than ``share`` of a ``window_s`` of commands must be late.
Time enters as ``t_s``, the sample's stamp.
"""

import collections
from dataclasses import dataclass
import math
from typing import Deque, Optional, Tuple

from wmr_control.core.validation import check_positive
from wmr_control.errors import InvalidParameterError


@dataclass(frozen=True)
class LatenessLimits:
    """What makes the host too late for the loop.

    More than ``share`` of the last ``window_s`` of commands leaving more than
    ``stop_after_s`` after their sample.
    """

    stop_after_s: float = 0.1
    window_s: float = 0.5
    share: float = 0.5

    def __post_init__(self):
        check_positive('LatenessLimits', 'stop_after_s', self.stop_after_s)
        check_positive('LatenessLimits', 'window_s', self.window_s)
        if not (math.isfinite(self.share) and 0.0 < self.share < 1.0):
            raise InvalidParameterError('LatenessLimits.share must be in (0, 1), got '
                                        f'{self.share!r}')


@dataclass(frozen=True)
class LatenessFault:
    """The host was too late for the loop: what was seen, at ``t_s``."""

    late: int
    commands: int
    window_s: float
    stop_after_s: float
    worst_s: float
    t_s: float

    @property
    def message(self) -> str:
        """One line: what was late, by how much, and what to do."""
        return (f'the host is too late for the loop: {self.late} of {self.commands} wheel '
                f'commands in {self.window_s:g} s left more than {self.stop_after_s * 1e3:g} '
                f'ms after their odometry (worst {self.worst_s * 1e3:.0f} ms), where the '
                'robot rocks; give the loop CPU priority (realtime_priority) or less load '
                'beside it')


class LatenessGuard:
    """Judge each command's lateness; a fault holds until ``clear``.

    ``update(t_s, lateness_s)`` per command: its sample's stamp and how long after it the
    command left. Judged once ``window_s`` has passed since the start or the last ``clear``,
    over commands that span half the window at least. Gives the fault when one is found
    (then ``fault`` holds it), else None.
    """

    def __init__(self, limits: LatenessLimits = LatenessLimits()):
        self.limits = limits
        self.fault: Optional[LatenessFault] = None
        self._recent: Deque[Tuple[float, float]] = collections.deque()
        self._first_s: Optional[float] = None

    def clear(self) -> None:
        """Forget the fault and the history (the next window is judged afresh)."""
        self.fault = None
        self._recent.clear()
        self._first_s = None

    def update(self, t_s: float, lateness_s: float) -> Optional[LatenessFault]:
        """Take one command's lateness [s] at its sample's stamp ``t_s`` [s]."""
        if self.fault is not None or not (math.isfinite(t_s) and math.isfinite(lateness_s)):
            return None
        if self._first_s is None or (self._recent and t_s < self._recent[-1][0]):
            self._first_s = t_s          # a first, or a clock that went back: start again
            self._recent.clear()
        self._recent.append((t_s, lateness_s))
        while self._recent[0][0] <= t_s - self.limits.window_s:
            self._recent.popleft()
        # A whole window since the start, and commands over half of it (not one after a gap).
        if t_s - self._first_s < self.limits.window_s or \
                t_s - self._recent[0][0] < self.limits.window_s / 2:
            return None
        late = [lateness for _, lateness in self._recent if lateness > self.limits.stop_after_s]
        if len(late) <= self.limits.share * len(self._recent):
            return None
        self.fault = LatenessFault(len(late), len(self._recent), self.limits.window_s,
                                   self.limits.stop_after_s, max(late), t_s)
        return self.fault
