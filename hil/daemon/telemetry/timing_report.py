"""The ``hil.timing`` report: the loop's period statistics and counts over one interval."""

from __future__ import annotations

import math
import time

from hil.daemon.telemetry.snapshot import CycleSnapshot
from hil.daemon.telemetry.timing import PeriodStats
from hil.telemetry.messages import SCHEMA_VERSION, Timing


class TimingReport:
    """Accumulates the cycles of one reporting interval (`add`) and reports them (`message`).

    Parameters
    ----------
    nominal_period
        The loop's nominal period [s] (NaN when unknown).
    """

    def __init__(self, nominal_period: float) -> None:
        self.nominal_period = nominal_period
        self._stats = PeriodStats()
        self._mark = (0, 0, 0)  # overruns, deadline misses, drops at the last report
        self._since = 0.0

    def start(self, now: float) -> None:
        """The first interval begins at monotonic `now` [s]."""
        self._since = now

    def add(self, snap: CycleSnapshot) -> None:
        """One cycle of the interval."""
        self._stats.add(snap.period, snap.compute_time)

    def message(
        self,
        now: float,
        snap: CycleSnapshot | None,
        platform: str,
        seq: int,
        drops: int,
        event_drops: int,
    ) -> Timing:
        """The interval that ends at monotonic `now` [s] (the next one begins); `snap` is the
        newest cycle (None before the first), `drops` and `event_drops` the queue's counts."""
        overruns = snap.overruns if snap else 0
        misses = snap.deadline_misses if snap else 0
        o0, m0, d0 = self._mark
        self._mark = (overruns, misses, drops)
        stats = self._stats.take()
        msg = Timing(
            version=SCHEMA_VERSION,
            platform=platform,
            seq=seq,
            wall_time=time.time(),
            t=float(snap.t) if snap else math.nan,
            cycle=int(snap.cycle) if snap else -1,
            interval=now - self._since,
            period_nominal=self.nominal_period,
            cycles=stats.cycles,
            period_min=stats.period_min,
            period_mean=stats.period_mean,
            period_max=stats.period_max,
            period_std=stats.period_std,
            compute_mean=stats.compute_mean,
            compute_max=stats.compute_max,
            overruns=int(overruns),
            overruns_new=int(overruns - o0),
            deadline_misses=int(misses),
            deadline_misses_new=int(misses - m0),
            drops=drops,
            drops_new=drops - d0,
            event_drops=event_drops,
        )
        self._since = now
        return msg
