"""The loop scheduler: the period grid's counting (on a fake clock) and the process settings."""

from __future__ import annotations

import logging
import os
import sys

import pytest

from drivers.realtime import SWITCH_INTERVAL_S, PeriodGrid, RealtimeSettings, apply_realtime


class FakeClock:
    """A monotonic clock that only moves when told (sleeping moves it)."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


def test_cycles_start_on_the_grid_and_lost_periods_are_counted() -> None:
    clock = FakeClock()
    grid = PeriodGrid(0.005, clock=clock)
    starts = []
    for k in range(10):
        now = grid.wait(sleep=clock.sleep)
        grid.started(now)
        starts.append(now)
        clock.t += 0.001 if k != 4 else 0.0162  # cycle 4 overruns into period 8
    assert starts[:5] == pytest.approx([100.0 + 0.005 * k for k in range(5)])
    # cycle 4 ended at 100.0362: periods 5 and 6 never ran; the next cycle runs at once, in
    # period 7, and the grid is kept (no resynchronisation): then 8, 9, ...
    assert starts[5] == pytest.approx(100.0362)
    assert starts[6:] == pytest.approx([100.0 + 0.005 * k for k in range(8, 12)])
    c = grid.counters
    assert (c.cycles, c.lost_periods, c.late_starts) == (10, 2, 1)


def test_a_plant_catches_up_a_few_late_periods_and_loses_the_rest() -> None:
    clock = FakeClock()
    grid = PeriodGrid(0.005, clock=clock, catch_up=5)
    grid.started(grid.wait(sleep=clock.sleep))
    clock.t += 0.012  # the first period's work took 2.4 periods
    starts = []
    for _ in range(4):
        starts.append(grid.wait(sleep=clock.sleep))
        grid.started(starts[-1])
    # periods 1 and 2 run at once (a burst), then the grid: 100.015, 100.020
    assert starts == pytest.approx([100.012, 100.012, 100.015, 100.020])
    assert grid.counters.lost_periods == 0 and grid.counters.late_starts == 1
    clock.t += 0.05  # 10 periods behind: more than 5 are lost, not caught up
    grid.started(grid.wait(sleep=clock.sleep))
    assert grid.counters.lost_periods == 9 and grid.counters.late_starts == 2


def test_a_cycle_runs_as_soon_as_its_inputs_are_ready_else_at_its_deadline() -> None:
    clock = FakeClock()
    grid = PeriodGrid(0.005, deadline=0.0045, clock=clock)
    arrivals = {0: 0.0012, 1: None, 2: 0.0003}  # when the sample set completes, per period

    def ready_in(k: int):  # type: ignore[no-untyped-def]
        def ready(timeout: float) -> bool:
            at = arrivals[k]
            t_in = clock.t - (100.0 + 0.005 * k)
            if at is None or at > t_in + timeout:
                clock.t += timeout
                return False
            clock.t = max(clock.t, 100.0 + 0.005 * k + at)
            return True

        return ready

    starts = []
    for k in range(3):
        now = grid.wait(ready=ready_in(k), sleep=clock.sleep)
        grid.started(now)
        starts.append(now - (100.0 + 0.005 * k))
    assert starts == pytest.approx([0.0012, 0.0045, 0.0003])
    assert grid.counters.early_starts == 2 and grid.counters.lost_periods == 0


def test_a_cycle_may_start_before_its_grid_point_when_its_inputs_came_early() -> None:
    clock = FakeClock()
    grid = PeriodGrid(0.005, deadline=0.0045, clock=clock, early=0.0025)
    grid.started(grid.wait(sleep=clock.sleep))  # cycle 0 at 100.0
    clock.t = 100.002  # the sensors' next set completes at 100.0042, 0.8 ms before cycle 1's
    arrivals = [100.0042, 100.0092]

    def ready(timeout: float) -> bool:
        due = arrivals[0]
        if clock.t + timeout < due:
            clock.t += timeout
            return False
        clock.t = max(clock.t, due)
        arrivals.pop(0)
        return True

    starts = []
    for _ in range(2):
        starts.append(grid.wait(ready=ready, sleep=clock.sleep))
        grid.started(starts[-1])
    assert starts == pytest.approx([100.0042, 100.0092])  # on the sensors' phase
    assert grid.counters.lost_periods == 0 and grid.counters.late_starts == 0
    with pytest.raises(ValueError, match="early must be in"):
        PeriodGrid(0.005, early=0.003)


def test_bad_grids_are_refused() -> None:
    with pytest.raises(ValueError, match="period must be > 0"):
        PeriodGrid(0.0)
    with pytest.raises(ValueError, match="deadline must be in"):
        PeriodGrid(0.005, deadline=0.005)


def test_the_process_settings_apply_or_say_in_one_line_what_was_refused(
    caplog: pytest.LogCaptureFixture,
) -> None:
    log = logging.getLogger("test.realtime")
    before = sys.getswitchinterval()
    affinity = os.sched_getaffinity(0)
    try:
        with caplog.at_level(logging.INFO, logger="test.realtime"):
            # CPU 4095 exists nowhere: refused with the reason, the rest applies
            report = apply_realtime(RealtimeSettings(cpus=(4095,)), log, freeze=False)
        assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL_S)
        assert report.refused and report.refused[0].startswith("CPUs [4095] (")
        assert os.sched_getaffinity(0) == affinity
        assert len(caplog.records) == 1 and caplog.records[0].levelno == logging.WARNING
        assert "not allowed: CPUs [4095]" in caplog.records[0].getMessage()
        mine = sorted(affinity)[:1]
        report = apply_realtime(RealtimeSettings(cpus=tuple(mine)), None, freeze=False)
        assert report.refused == () and f"CPUs {mine}" in report.applied
        assert os.sched_getaffinity(0) == set(mine)
        # what is in effect already (systemd's CPUAffinity=) is not asked for again
        report = apply_realtime(RealtimeSettings(cpus=tuple(mine)), None, freeze=False)
        assert f"CPUs {mine} (already set)" in report.applied
    finally:
        os.sched_setaffinity(0, affinity)
        sys.setswitchinterval(before)


def test_sched_fifo_is_set_or_refused_cleanly() -> None:
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        report = apply_realtime(RealtimeSettings(policy="fifo", priority=10), None, freeze=False)
        if report.refused:  # no CAP_SYS_NICE here: refused, and the process runs on
            assert report.refused[0].startswith("SCHED_FIFO 10 (")
            assert os.sched_getscheduler(0) == before[0]
        else:
            assert "SCHED_FIFO 10" in report.applied
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
            assert os.sched_getparam(0).sched_priority == 10
    finally:
        os.sched_setscheduler(0, before[0], before[1])
