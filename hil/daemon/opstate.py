"""The state an operator decides on: a motion phase per target and "safe to manipulate".

Pure functions of one cycle's measurement, targets and the law's estimates, so that the rule
is one place and documented (docs/telemetry.md, "Motion phases and safe to manipulate"):

- a target (yaw; the arm, every joint) is **arrived** when the measured coordinate is within
  `ARRIVED_TOL` of it (yaw wrapped to [-pi, pi]), else **moving**;
- it is **settled** when arrived and the platform settled: the law's CoM swing is below its
  deadband (the coupling term is off) and the masses are not in the swing mode. A law that
  estimates no swing (the paper's laws) never reports settled;
- **safe to manipulate**: the loop is running, no fault is active and both targets are settled.

While moving, the progress and time left are the shaped reference's (the robust law's input
shaper); once arrived they are 1 and 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Vector = NDArray[np.float64]

#: A target is arrived within this of the measured coordinate [rad].
ARRIVED_TOL = 5e-3

MOVING = "moving"
ARRIVED = "arrived"
SETTLED = "settled"


@dataclass(frozen=True)
class TargetPhase:
    """One target's motion phase.

    Attributes
    ----------
    phase
        ``moving``, ``arrived`` or ``settled``; empty when the measurement is incomplete.
    progress
        Share of the shaped move done, 0..1 (NaN without a shaper, while moving).
    time_left
        Time until the shaped reference reaches the target [s] (NaN without a shaper).
    """

    phase: str
    progress: float
    time_left: float


def target_phase(
    error: float,
    move: tuple[float, float] | None,
    platform_settled: bool,
) -> TargetPhase:
    """The phase of one target.

    Parameters
    ----------
    error
        Largest absolute distance of the measured coordinates from the target [rad] (NaN
        when unmeasured).
    move
        The shaped move's (share done, time left [s]), or None when the law shapes none.
    platform_settled
        The CoM swing is below the deadband and the masses are not in the swing mode.
    """
    if math.isnan(error):
        return TargetPhase("", math.nan, math.nan)
    if error <= ARRIVED_TOL:
        return TargetPhase(SETTLED if platform_settled else ARRIVED, 1.0, 0.0)
    share, left = move if move is not None else (math.nan, math.nan)
    return TargetPhase(MOVING, share, left)


def yaw_error(gamma: float, gamma_des: float) -> float:
    """|gamma - gamma_des| wrapped to [0, pi] [rad]."""
    return abs(math.remainder(gamma - gamma_des, 2.0 * math.pi))


def arm_error(qr: Vector, qr_des: Vector) -> float:
    """The largest |q_r - q_r,des| over the joints [rad] (NaN when a joint is unmeasured)."""
    d = np.abs(np.asarray(qr, dtype=float) - np.asarray(qr_des, dtype=float))
    return math.nan if np.isnan(d).any() else float(d.max())


def safe_to_manipulate(state: str, faults: tuple[str, ...], *phases: TargetPhase) -> bool:
    """Running, no fault, and every target settled."""
    return state == "running" and not faults and all(p.phase == SETTLED for p in phases)
