"""Reference samples received ahead of time, looked up at a measurement's stamp (pure).

Samples are keyed by integer nanoseconds so that a stamp shared by the reference and the
odometry (as in a lockstep simulation) matches exactly; between two samples the reference is
interpolated linearly (heading along the shorter arc).
"""

import bisect
from typing import List, Optional, Sequence, Tuple

from wmr_control.core.robot import wrap_angle
from wmr_control.core.trajectories import ReferenceSample


class ReferenceBuffer:
    """Keeps samples for ``horizon_ns`` behind the newest lookup."""

    def __init__(self, horizon_ns: int = 2_000_000_000):
        self.horizon_ns = horizon_ns
        self._stamps: List[int] = []
        self._samples: List[ReferenceSample] = []

    def __len__(self) -> int:
        return len(self._stamps)

    def add(self, stamp_ns: int, sample: ReferenceSample) -> None:
        """Insert or replace the sample stamped ``stamp_ns``."""
        index = bisect.bisect_left(self._stamps, stamp_ns)
        if index < len(self._stamps) and self._stamps[index] == stamp_ns:
            self._samples[index] = sample
            return
        self._stamps.insert(index, stamp_ns)
        self._samples.insert(index, sample)

    def replace_from(self, points: Sequence[Tuple[int, ReferenceSample]]) -> None:
        """Take a new stretch of trajectory: it replaces what was held from its first point on.

        ``points`` are (stamp, sample) in time order; samples before the first are kept.
        """
        if not points:
            return
        cut = bisect.bisect_left(self._stamps, points[0][0])
        del self._stamps[cut:]
        del self._samples[cut:]
        self._stamps.extend(stamp for stamp, _ in points)
        self._samples.extend(sample for _, sample in points)

    def exact(self, stamp_ns: int) -> Optional[ReferenceSample]:
        """Give the sample stamped exactly ``stamp_ns``, or None."""
        index = bisect.bisect_left(self._stamps, stamp_ns)
        if index < len(self._stamps) and self._stamps[index] == stamp_ns:
            return self._samples[index]
        return None

    def stamps_used(self, stamp_ns: int) -> List[int]:
        """Stamps of the samples ``at(stamp_ns)`` uses: the exact one, or the two around it."""
        index = bisect.bisect_left(self._stamps, stamp_ns)
        if index < len(self._stamps) and self._stamps[index] == stamp_ns:
            return [stamp_ns]
        if index == 0 or index == len(self._stamps):
            return []
        return [self._stamps[index - 1], self._stamps[index]]

    def newest_ns(self) -> Optional[int]:
        """Stamp of the newest sample, or None."""
        return self._stamps[-1] if self._stamps else None

    def at(self, stamp_ns: int) -> Optional[ReferenceSample]:
        """Give the reference at ``stamp_ns``: exact, interpolated, or None if not covered yet."""
        self._forget_before(stamp_ns - self.horizon_ns)
        index = bisect.bisect_left(self._stamps, stamp_ns)
        if index < len(self._stamps) and self._stamps[index] == stamp_ns:
            return self._samples[index]
        if index == 0 or index == len(self._stamps):
            return None
        before_ns, after_ns = self._stamps[index - 1], self._stamps[index]
        fraction = (stamp_ns - before_ns) / (after_ns - before_ns)
        before, after = self._samples[index - 1], self._samples[index]
        mixed = [b + fraction * (a - b) for b, a in zip(before, after)]
        mixed[3] = wrap_angle(before.theta_rad
                              + fraction * wrap_angle(after.theta_rad - before.theta_rad))
        return ReferenceSample(*mixed)

    def latest_before(self, stamp_ns: int) -> Optional[ReferenceSample]:
        """Give the newest sample stamped at or before ``stamp_ns`` (None if there is none)."""
        index = bisect.bisect_right(self._stamps, stamp_ns)
        return self._samples[index - 1] if index else None

    def latest_stamp_before(self, stamp_ns: int) -> Optional[int]:
        """Stamp of ``latest_before``."""
        index = bisect.bisect_right(self._stamps, stamp_ns)
        return self._stamps[index - 1] if index else None

    def _forget_before(self, stamp_ns: int) -> None:
        cut = bisect.bisect_left(self._stamps, stamp_ns)
        if cut:
            del self._stamps[:cut]
            del self._samples[:cut]
