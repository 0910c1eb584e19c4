"""The real-time scheduler: one cycle per period of a fixed grid on the monotonic clock."""

from __future__ import annotations

import time

from drivers.realtime import PeriodGrid
from hil.daemon.scheduling import DaemonLoop

#: The cycle computes as soon as its sample set (a new IMU sample and a new feedback set of
#: every node) is complete; at the latest this far into its period (the clock-grid fallback)
#: on what it has [fraction of the period] ...
SAMPLE_DEADLINE = 0.9
#: ... and at least this long before the period ends, for the cycle's own work [s].
SAMPLE_DEADLINE_SLACK_S = 0.0005


class RealtimeScheduler:
    """One cycle per period of a fixed grid (`drivers.realtime.PeriodGrid`).

    A cycle computes as soon as its sample set is complete (PX4-style: a new IMU sample and a
    new feedback set of every node since the previous cycle; from half a period before its
    grid point on, so that it follows the sensors' phase), and at the latest
    `SAMPLE_DEADLINE` into its period (`SAMPLE_DEADLINE_SLACK_S` before its end) on what it
    has. Periods that never ran are lost periods (``skipped_periods``, ``lost_periods``).
    """

    def __init__(self, loop: DaemonLoop) -> None:
        self.loop = loop

    def now_t(self) -> float:
        """Controller time [s]: the monotonic clock since the daemon started."""
        return time.monotonic() - self.loop.started

    def run(self) -> None:
        """Cycles until the controlled stop is over."""
        loop = self.loop
        period, hub, timing, started = loop.period, loop.hub, loop.timing, loop.started
        deadline = min(SAMPLE_DEADLINE * period, period - SAMPLE_DEADLINE_SLACK_S)
        # A set that completes up to half a period before the grid point starts its cycle
        # then: the loop follows the sensors' phase (the grid stays the fallback).
        grid = PeriodGrid(period, deadline=max(0.0, deadline), early=period / 2)
        while not loop.stop_done(time.monotonic() - started):
            # In the controlled stop the loop keeps its grid (the stop event is set by then).
            stop = None if loop.stop_event.is_set() else loop.stop_event
            now = grid.wait(stop, hub.wait_for_sample_set, hub.pump)
            timing.period_measured = grid.started(now)
            view = hub.view()
            hub.sample_set_used(view)
            loop.cycle(now, now - started, view)
            loop.service_commands()
            timing.compute_time = time.monotonic() - now
            if timing.compute_time > period:
                timing.overruns += 1
            c = grid.counters
            timing.cycles = c.cycles
            timing.deadline_misses = c.late_starts
            timing.skipped_periods = c.lost_periods
            timing.early_cycles = c.early_starts
