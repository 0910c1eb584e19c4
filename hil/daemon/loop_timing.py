"""The loop's timing: its cycles, late and lost periods, and the last cycle's period and work."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class LoopTiming:
    """Counters of the loop's timing, and the newest cycle's measured period and work.

    Attributes
    ----------
    cycles
        Iterations so far.
    overruns
        Cycles whose work took longer than the period.
    deadline_misses
        Cycles that started more than one period after their deadline.
    skipped_periods
        Periods of the fixed grid that never ran (the loop woke too late for them): lost
        periods, counted, never resynchronised away.
    early_cycles
        Real time: cycles that computed before their deadline because their sample set was
        complete.
    resends
        Lockstep: commands sent again because the plant did not answer.
    lockstep_imu_missing
        Lockstep: samples answered without an IMU message of their own.
    lockstep_refused_answered
        Lockstep: samples whose feedback set was refused, answered with the current reaction.
    period_measured
        Time from the previous cycle's start to the newest one's [s].
    compute_time
        The newest cycle's work, commands serviced included [s].
    """

    cycles: int = 0
    overruns: int = 0
    deadline_misses: int = 0
    skipped_periods: int = 0
    early_cycles: int = 0
    resends: int = 0
    lockstep_imu_missing: int = 0
    lockstep_refused_answered: int = 0
    period_measured: float = 0.0
    compute_time: float = 0.0

    def counters(self) -> dict[str, int]:
        """The timing's cumulative counters (``lost_periods``: the documented name of
        ``skipped_periods``, docs/operations.md)."""
        return {
            "lockstep_resends": self.resends,
            "skipped_periods": self.skipped_periods,
            "deadline_misses": self.deadline_misses,
            "lockstep_imu_missing": self.lockstep_imu_missing,
            "lockstep_refused_answered": self.lockstep_refused_answered,
            "lost_periods": self.skipped_periods,
            "early_cycles": self.early_cycles,
        }
