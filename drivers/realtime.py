"""The loop scheduler of the daemon and the plant: process real-time settings and the period grid.

Both control-rate processes (the daemon `hil run` and the plant `hil plant`) use this module,
which is why it lives in the I/O layer that both may import (the plant may import neither
``hil`` nor ``controller``). It has two parts:

- `apply_realtime`: the process settings for a Python loop at the control rate: the GIL switch
  interval (0.5 ms: a loop waking from its sleep must not wait a whole 5 ms interval for a reader
  thread that holds the GIL), `gc.freeze()` of the start-up heap (a full collection walks the whole
  heap and pauses the loop for many periods), and, when configured, SCHED_FIFO (or SCHED_RR) at a
  priority, CPU affinity and ``mlockall``. Each falls back cleanly when the process may not (no
  CAP_SYS_NICE, no CAP_IPC_LOCK or memlock limit, a CPU that is not there, a seccomp filter):
  one log line says what was set and what was refused. What is already in effect (set by
  systemd before the start: the shipped unit does so) is not asked for again.
- `PeriodGrid`: the fixed grid of period starts on the monotonic clock. One cycle per grid
  period; a cycle may run early inside its period (the daemon computes once its sample set is
  complete) and runs at the latest at its deadline. Periods that never ran (the loop woke too
  late) are counted as lost, never resynchronised away in silence.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

#: The GIL switch interval the loops run with [s].
SWITCH_INTERVAL_S = 0.0005

_MCL_CURRENT = 1
_MCL_FUTURE = 2

Policy = Literal["other", "fifo", "rr"]


@dataclass(frozen=True)
class RealtimeSettings:
    """How a control loop's process asks to be scheduled.

    Attributes
    ----------
    policy
        ``"other"`` (the default time-sharing scheduler), ``"fifo"`` (SCHED_FIFO) or ``"rr"``
        (SCHED_RR).
    priority
        Real-time priority 1..99 for ``fifo``/``rr`` (ignored for ``other``).
    cpus
        CPUs to pin the process to (empty: any).
    lock_memory
        ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page fault in the loop.
    """

    policy: Policy = "other"
    priority: int = 50
    cpus: tuple[int, ...] = ()
    lock_memory: bool = False

    @classmethod
    def of(cls, section: Any) -> RealtimeSettings:
        """From a configuration section with ``realtime_policy``, ``realtime_priority``,
        ``realtime_cpus`` and ``lock_memory`` (hil's ``[controller]`` and ``[plant]``)."""
        return cls(
            policy=section.realtime_policy,
            priority=int(section.realtime_priority),
            cpus=tuple(int(c) for c in section.realtime_cpus),
            lock_memory=bool(section.lock_memory),
        )


@dataclass(frozen=True)
class RealtimeReport:
    """What `apply_realtime` set and what it was refused.

    Attributes
    ----------
    applied
        Short descriptions of what took effect (``"SCHED_FIFO 50"``, ``"CPUs [1]"``).
    refused
        What was asked and not allowed, with the reason (``"SCHED_FIFO 50 (Operation not
        permitted)"``).
    frozen
        Objects moved to the permanent generation by `gc.freeze`.
    """

    applied: tuple[str, ...]
    refused: tuple[str, ...]
    frozen: int

    @property
    def line(self) -> str:
        """One log line: what is set, then what was refused (if anything)."""
        text = "real time: " + ", ".join(self.applied)
        if self.refused:
            text += "; not allowed: " + ", ".join(self.refused) + " (running without)"
        return text


def _mlockall() -> str | None:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``; None on success, else the reason."""
    name = ctypes.util.find_library("c")
    if name is None:
        return "no libc"
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        return os.strerror(ctypes.get_errno())
    return None


def apply_realtime(
    settings: RealtimeSettings, log: logging.Logger | None = None, freeze: bool = True
) -> RealtimeReport:
    """Set up the calling process for its control loop (call once, after start-up).

    The scheduling policy applies to the calling thread and to the threads it starts later
    (Linux threads inherit it): call it before starting reader threads when they should share
    the priority. Nothing raises: what is not allowed is reported, and the loop runs without.

    Parameters
    ----------
    settings
        The policy, priority, CPUs and memory locking asked for.
    log
        Where the one line goes (INFO when everything was set, WARNING when something was
        refused); None logs nothing.
    freeze
        Collect, then `gc.freeze()` the heap so far.

    Returns
    -------
    RealtimeReport
        What took effect and what did not.
    """
    applied = [f"switch interval {SWITCH_INTERVAL_S * 1e3:g} ms"]
    refused: list[str] = []
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    frozen = 0
    if freeze:
        gc.collect()
        gc.freeze()
        frozen = gc.get_freeze_count()
        applied.append(f"gc frozen ({frozen} objects)")
    if settings.policy != "other":
        label = f"SCHED_{settings.policy.upper()} {settings.priority}"
        policy = os.SCHED_FIFO if settings.policy == "fifo" else os.SCHED_RR
        if (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == (
            policy,
            settings.priority,
        ):
            applied.append(label + " (already set)")  # by systemd's CPUSchedulingPolicy=
        else:
            try:
                os.sched_setscheduler(0, policy, os.sched_param(settings.priority))
            except OSError as exc:
                refused.append(f"{label} ({exc.strerror or exc})")
            else:
                applied.append(label)
    if settings.cpus:
        label = f"CPUs {list(settings.cpus)}"
        if os.sched_getaffinity(0) == set(settings.cpus):
            applied.append(label + " (already set)")  # by systemd's CPUAffinity=
        else:
            try:
                os.sched_setaffinity(0, settings.cpus)
            except OSError as exc:
                refused.append(f"{label} ({exc.strerror or exc})")
            else:
                applied.append(label)
    if settings.lock_memory:
        why = _mlockall()
        if why is None:
            applied.append("memory locked")
        else:
            refused.append(f"mlockall ({why})")
    report = RealtimeReport(tuple(applied), tuple(refused), frozen)
    if log is not None:
        log.log(logging.WARNING if refused else logging.INFO, "%s", report.line)
    return report


@dataclass
class GridCounters:
    """What the grid counted.

    Attributes
    ----------
    cycles
        Cycles run.
    late_starts
        Cycles that started more than one period after their grid point (deadline misses).
    lost_periods
        Periods of the grid in which no cycle ran (the loop woke too late for them).
    early_starts
        Cycles that ran before their deadline because their inputs were complete.
    """

    cycles: int = 0
    late_starts: int = 0
    lost_periods: int = 0
    early_starts: int = 0


class PeriodGrid:
    """The fixed grid of period starts ``t0 + k * period`` on a monotonic clock.

    Cycle k belongs to ``[t0 + k period, t0 + (k + 1) period)``. `wait` returns when the cycle
    may run: as soon as `ready()` says its inputs are complete (from `early` before its grid
    point on: the loop follows the sensors' phase, whatever it is), at the latest at its
    deadline, ``t0 + k period + deadline`` (the clock-grid fallback). A cycle
    that starts after its whole period has passed skips the periods it slept through: each one
    is counted in `GridCounters.lost_periods`, and the grid is kept (no resynchronisation).

    Parameters
    ----------
    period
        The period [s].
    deadline
        When in its period a cycle runs at the latest [s], 0 <= deadline < period (0: at the
        grid point, the plain fixed-rate loop).
    early
        How long before its grid point a cycle may run when `ready()` says so [s],
        0 <= early <= period / 2 (so that a cycle never runs twice in a period).
    catch_up
        A cycle started up to this many periods late still runs as its own period: the
        next ones follow at once (a burst) until the loop is back on the grid. The plant
        does this (its simulated time keeps pace with the wall clock); a cycle later than
        that skips the periods it slept through (lost). 0: every late period is lost (the
        daemon: a command for a past period is of no use).
    clock
        The monotonic clock [s].
    start
        The first grid point [s] (default: now).
    """

    def __init__(
        self,
        period: float,
        deadline: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
        start: float | None = None,
        catch_up: int = 0,
        early: float = 0.0,
    ) -> None:
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period!r}")
        if not 0.0 <= deadline < period:
            raise ValueError(f"deadline must be in [0, period), got {deadline!r}")
        if not 0.0 <= early <= period / 2:
            raise ValueError(f"early must be in [0, period / 2], got {early!r}")
        self.early = early
        self.period = period
        self.deadline = deadline
        self.catch_up = catch_up
        self._clock = clock
        self.next_start = clock() if start is None else start
        self.counters = GridCounters()
        self._last_start = math.nan

    def wait(
        self,
        stop: threading.Event | None = None,
        ready: Callable[[float], bool] | None = None,
        sleep: Callable[[float], None] | None = None,
    ) -> float:
        """Block until the current cycle may start; returns its start time [s].

        Parameters
        ----------
        stop
            When set, `wait` returns at once (the caller checks it).
        ready
            ``ready(timeout)`` waits up to `timeout` [s] for new inputs and says whether the
            cycle's inputs are complete; None: run at the deadline.
        sleep
            Sleeps a given time [s] (default: `stop.wait`, or `time.sleep` without `stop`).
        """
        latest = self.next_start + self.deadline
        point = self.next_start - (self.early if ready is not None else 0.0)
        snooze = sleep or (stop.wait if stop is not None else time.sleep)
        while stop is None or not stop.is_set():
            now = self._clock()
            if now >= latest:
                break
            if now < point:
                snooze(point - now)
                continue
            if ready is None:
                snooze(latest - now)
                continue
            if ready(latest - now):
                self.counters.early_starts += 1
                break
        return self._clock()

    def started(self, now: float) -> float:
        """Account the cycle that starts at `now` [s]; returns the time since the previous one.

        Call it once per cycle, right after `wait`. A start in a later period than the cycle's
        own is late (counted); beyond `catch_up` periods, the periods between never ran: they
        are lost (counted), and this cycle takes the period it runs in.
        """
        c = self.counters
        late = now - self.next_start
        if late >= self.period:
            c.late_starts += 1
            if late >= (self.catch_up + 1) * self.period:
                skipped = int(late // self.period)
                c.lost_periods += skipped
                self.next_start += skipped * self.period
        c.cycles += 1
        self.next_start += self.period
        since, self._last_start = now - self._last_start, now
        return since
