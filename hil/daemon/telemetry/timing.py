"""Loop period statistics over one reporting interval (the ``hil.timing`` payload's numbers)."""

from __future__ import annotations

import math
from typing import NamedTuple


class IntervalStats(NamedTuple):
    """The period statistics of one interval [s] (NaN where no cycle gave a value).

    Attributes
    ----------
    cycles
        Cycles seen.
    period_min, period_mean, period_max, period_std
        Of the measured period [s].
    compute_mean, compute_max
        Of read + update + write [s].
    """

    cycles: int
    period_min: float
    period_mean: float
    period_max: float
    period_std: float
    compute_mean: float
    compute_max: float


class PeriodStats:
    """Accumulates the measured period and compute time of the cycles of one interval.

    `add` is called by the publisher thread for every cycle it sees; `take` returns the
    statistics of the interval and starts the next one.
    """

    def __init__(self) -> None:
        self._reset()

    def _reset(self) -> None:
        self.cycles = 0
        self._n = 0
        self._sum = 0.0
        self._sumsq = 0.0
        self._min = math.inf
        self._max = -math.inf
        self._csum = 0.0
        self._cmax = -math.inf
        self._cn = 0

    def add(self, period: float, compute_time: float) -> None:
        """Count one cycle.

        Parameters
        ----------
        period
            Time since the previous cycle started [s]; ignored unless finite and positive
            (the first cycle has none).
        compute_time
            Time spent in read + update + write [s]; ignored unless finite.
        """
        self.cycles += 1
        if math.isfinite(period) and period > 0:
            self._n += 1
            self._sum += period
            self._sumsq += period * period
            self._min = min(self._min, period)
            self._max = max(self._max, period)
        if math.isfinite(compute_time):
            self._cn += 1
            self._csum += compute_time
            self._cmax = max(self._cmax, compute_time)

    def take(self) -> IntervalStats:
        """The interval's statistics [s] (NaN where no cycle gave a value); then reset."""
        nan = math.nan
        if self._n:
            mean = self._sum / self._n
            std = math.sqrt(max(0.0, self._sumsq / self._n - mean * mean))
            p_min, p_max = self._min, self._max
        else:
            mean = std = p_min = p_max = nan
        out = IntervalStats(
            cycles=self.cycles,
            period_min=p_min,
            period_mean=mean,
            period_max=p_max,
            period_std=std,
            compute_mean=self._csum / self._cn if self._cn else nan,
            compute_max=self._cmax if self._cn else nan,
        )
        self._reset()
        return out
