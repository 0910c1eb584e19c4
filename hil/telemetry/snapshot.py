"""What the control loop hands to telemetry each cycle: a frozen snapshot, no references kept."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Vector = NDArray[np.float64]


@dataclass(frozen=True)
class CycleSnapshot:
    """One control cycle, as telemetry sees it (arrays are copies owned by the snapshot).

    Attributes
    ----------
    t
        Controller time [s]: seconds since the loop started (real time), or the plant's
        simulated time (lockstep).
    cycle
        Loop iteration counter.
    state
        Lifecycle state name: "starting", "waiting_for_sensors", "running", "fault", "stopping".
    law
        Active mass law name.
    q, qdot : (12,)
        Measured state [rad, m], [rad/s, m/s] in the order
        [alpha, beta, gamma, qm_x, qm_y, q1..q7].
    xc, xc_dot : (2,)
        World x-y CoM relative to the suspension point [m], [m/s].
    y_ddot_ref : (10,)
        Reference accelerations of [gamma, qm_x, qm_y, q1..q7].
    u : (10,)
        Command sent [tau_yaw N m, f_mx N, f_my N, tau_1..7 N m] (zeros when not actuating).
    gamma_des, qr_des (7,), qm_star (2,)
        Targets [rad], [rad], [m].
    period
        Measured time since the previous cycle started [s].
    compute_time
        Time spent in read + update + write of this cycle [s].
    overruns
        Cycles whose work took longer than the period (cumulative).
    deadline_misses
        Cycles that started later than one period after their deadline (cumulative).
    faults
        Active fault names (empty when healthy).
    counters
        Cumulative counters (bus statistics, saturations, rail guard steps, ...).
    """

    t: float
    cycle: int
    state: str
    law: str
    q: Vector
    qdot: Vector
    xc: Vector
    xc_dot: Vector
    y_ddot_ref: Vector
    u: Vector
    gamma_des: float
    qr_des: Vector
    qm_star: Vector
    period: float
    compute_time: float
    overruns: int
    deadline_misses: int
    faults: tuple[str, ...] = ()
    counters: Mapping[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class LifecycleEvent:
    """A change of lifecycle state or of the active faults.

    Attributes
    ----------
    t
        Controller time [s].
    state
        New lifecycle state name.
    previous
        Previous state name.
    faults
        Active faults after the change.
    reason
        One line saying why.
    """

    t: float
    state: str
    previous: str
    faults: tuple[str, ...]
    reason: str
