"""The safety rules, in one place: when the daemon must stop actuating.

`evaluate` looks at the freshness of every input and at the platform's state and returns the
active faults; the loop actuates only when the list is empty. Each rule is one entry of
`SafetyMonitor.evaluate`, so a fuller fault catalogue grows here and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Vector = NDArray[np.float64]


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the rules [s, rad]."""

    imu_timeout_s: float
    feedback_timeout_s: float
    node_heartbeat_timeout_s: float
    max_tilt_rad: float


@dataclass(frozen=True)
class InputsView:
    """What the rules read, as ages [s] at the evaluation time (None: never received).

    Attributes
    ----------
    imu_age, feedback_age
        Age of the newest attitude sample and of the newest complete CAN feedback sample.
    node_ages
        Age of each drive node's last heartbeat, by node name.
    node_states
        Each drive node's last reported state name ("operational", "estop", ...).
    estop
        An emergency stop frame is latched on the bus.
    phi
        Roll and pitch (2,) [rad] when known.
    """

    imu_age: float | None
    feedback_age: float | None
    node_ages: dict[str, float | None]
    node_states: dict[str, str]
    estop: bool
    phi: Vector | None


class SafetyMonitor:
    """Evaluates the rules; the names it returns are the fault names everyone sees."""

    def __init__(self, limits: SafetyLimits) -> None:
        self.limits = limits

    def evaluate(self, view: InputsView) -> tuple[str, ...]:
        """Active faults, sorted; empty means it is safe to actuate."""
        lim = self.limits
        faults: list[str] = []
        if view.imu_age is None or view.imu_age > lim.imu_timeout_s:
            faults.append("imu_stale")
        if view.feedback_age is None or view.feedback_age > lim.feedback_timeout_s:
            faults.append("feedback_stale")
        for node, age in view.node_ages.items():
            if age is None or age > lim.node_heartbeat_timeout_s:
                faults.append(f"node_lost:{node}")
        if view.estop or any(s == "estop" for s in view.node_states.values()):
            faults.append("estop")
        if view.phi is not None and float(np.max(np.abs(view.phi))) > lim.max_tilt_rad:
            faults.append("tilt_limit")
        return tuple(sorted(faults))
