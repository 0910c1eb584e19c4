"""The safety rules, in one place: when the daemon must stop actuating.

`evaluate` looks at the freshness of every input and at the platform's state and returns the
active faults; the loop actuates only when the list is empty. Each rule is one entry of
`SafetyMonitor.evaluate`, so a fuller fault catalogue grows here and nowhere else.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Vector = NDArray[np.float64]


#: Faults that only say an input is late; their episodes are not rate-limited (the reaction
#: policy bridges them).
_LATE = ("imu_stale", "feedback_stale", "node_lost:")


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the rules [s, rad].

    Attributes
    ----------
    imu_timeout_s, feedback_timeout_s, node_heartbeat_timeout_s
        Largest age of the newest attitude, of the newest feedback set of every node, of each
        node's heartbeat [s].
    max_tilt_rad
        Largest |roll| and |pitch| [rad].
    imu_frozen_samples
        This many consecutive accepted attitude samples with identical values (the time
        advancing) are a frozen IMU (PX4's rule: 100).
    fault_hold_s
        How long one implausible input (an implausible or conflicting feedback set, a foreign
        command, an IMU clock jump) keeps its fault active [s].
    max_recoveries, recovery_window_s
        At most this many recoveries from a fault (other than late inputs alone) within the
        window [s]; beyond that the faults are held (``fault_flapping``) until the oldest
        recovery leaves the window.
    """

    imu_timeout_s: float
    feedback_timeout_s: float
    node_heartbeat_timeout_s: float
    max_tilt_rad: float
    imu_frozen_samples: int = 100
    fault_hold_s: float = 0.5
    max_recoveries: int = 3
    recovery_window_s: float = 10.0


@dataclass(frozen=True)
class InputChecks:
    """What the plausibility checks of the inputs found, as of one snapshot.

    Attributes
    ----------
    now
        The snapshot's time on the monotonic clock [s]; the times below are on it too.
    imu_repeats
        Accepted attitude samples before the newest with exactly its values.
    imu_clock_jump
        When the newest attitude sample was rejected for a clock jump [s], or None.
    feedback_implausible, feedback_conflict, foreign_command
        By node name: when its newest implausible feedback set arrived, when a frame of it
        repeated a counter with another payload (a second sender), when its reported effort
        did not match any recent command (another commander) [s].
    """

    now: float = 0.0
    imu_repeats: int = 0
    imu_clock_jump: float | None = None
    feedback_implausible: dict[str, float] = field(default_factory=dict)
    feedback_conflict: dict[str, float] = field(default_factory=dict)
    foreign_command: dict[str, float] = field(default_factory=dict)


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
    checks
        The plausibility findings (none by default).
    feedback_node_ages
        Age of each feedback node's newest complete set, by node name (empty: unknown); a
        stale feedback is named after the nodes it comes from.
    """

    imu_age: float | None
    feedback_age: float | None
    node_ages: dict[str, float | None]
    node_states: dict[str, str]
    estop: bool
    phi: Vector | None
    checks: InputChecks = field(default_factory=InputChecks)
    feedback_node_ages: dict[str, float] = field(default_factory=dict)


def _stale_feedback(node_ages: dict[str, float], timeout: float) -> list[str]:
    """The names of a stale feedback: ``feedback_stale:<node>`` for each node older than
    `timeout` [s], else for the oldest node (its set's first frame is what made the feedback
    old); plain ``feedback_stale`` when no node is known (no complete set yet)."""
    if not node_ages:
        return ["feedback_stale"]
    stale = [n for n, age in node_ages.items() if age > timeout]
    if not stale:
        stale = [max(node_ages, key=lambda n: node_ages[n])]
    return [f"feedback_stale:{n}" for n in stale]


class SafetyMonitor:
    """Evaluates the rules; the names it returns are the fault names everyone sees."""

    def __init__(self, limits: SafetyLimits) -> None:
        self.limits = limits
        self._recoveries: deque[float] = deque()
        self._held: tuple[str, ...] = ()  # faults of the current episode (not late-only)
        #: Recoveries refused because of the rate limit (cycles held as ``fault_flapping``).
        self.flapping_cycles = 0

    def evaluate(self, view: InputsView) -> tuple[str, ...]:
        """Active faults, sorted; empty means it is safe to actuate."""
        faults = self._rules(view)
        return self._rate_limited(faults, view.checks.now)

    def _rate_limited(self, faults: tuple[str, ...], now: float) -> tuple[str, ...]:
        lim = self.limits
        if faults:
            if not all(f.startswith(_LATE) for f in faults):
                self._held = tuple(sorted({*self._held, *faults} - {"fault_flapping"}))
            return faults
        if not self._held:
            return faults
        while self._recoveries and now - self._recoveries[0] > lim.recovery_window_s:
            self._recoveries.popleft()
        if len(self._recoveries) >= lim.max_recoveries:
            self.flapping_cycles += 1
            return tuple(sorted({*self._held, "fault_flapping"}))
        self._recoveries.append(now)
        self._held = ()
        return faults

    def _rules(self, view: InputsView) -> tuple[str, ...]:
        lim = self.limits
        faults: list[str] = []
        chk = view.checks
        if chk.imu_repeats + 1 >= lim.imu_frozen_samples:
            faults.append("imu_frozen")
        if chk.imu_clock_jump is not None and chk.now - chk.imu_clock_jump <= lim.fault_hold_s:
            faults.append("imu_clock_jump")
        for name, events in (
            ("feedback_implausible", chk.feedback_implausible),
            ("feedback_conflict", chk.feedback_conflict),
            ("foreign_command", chk.foreign_command),
        ):
            for node, t in events.items():
                if chk.now - t <= lim.fault_hold_s:
                    faults.append(f"{name}:{node}")
        if view.imu_age is None or view.imu_age > lim.imu_timeout_s:
            faults.append("imu_stale")
        if view.feedback_age is None or view.feedback_age > lim.feedback_timeout_s:
            faults.extend(_stale_feedback(view.feedback_node_ages, lim.feedback_timeout_s))
        for node, age in view.node_ages.items():
            if age is None or age > lim.node_heartbeat_timeout_s:
                faults.append(f"node_lost:{node}")
        if view.estop or any(s == "estop" for s in view.node_states.values()):
            faults.append("estop")
        if view.phi is not None:
            tilt = [abs(float(x)) for x in view.phi]  # as np.max: a NaN is no tilt
            if max(tilt) > lim.max_tilt_rad and not any(math.isnan(x) for x in tilt):
                faults.append("tilt_limit")
        return tuple(sorted(faults))
