"""The daemon's fault decision: from the inputs' view to a state and a reaction, as pure functions.

`hil.daemon.safety` names the faults (stateful: its rules hold a fault for a while), the
reaction table is `hil.daemon.policy.react`; this module puts them together the way the
daemon's loop asks each cycle, without a service:

- `inputs_view`: the ages and checks the safety rules read, from a `SensorView` at a time;
- `classify`: the lifecycle state (starting, waiting, running, fault) for the active faults;
- `reaction_for`: the reaction (act, bridge, hold, brake) in that state, for the episode's age
  and whether a controlled stop is under way; `decide` does both.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from drivers.can.frames import Node
from hil.daemon.lifecycle import State
from hil.daemon.policy import PolicyLimits, Reaction, allows_hold, base_name, react
from hil.daemon.safety import InputsView
from hil.daemon.sensors import SensorView

#: Faults that only mean "no data yet" while starting up (base names, `base_name`).
STARTUP_FAULTS = frozenset({"imu_stale", "feedback_stale", "node_lost"})

_NODE_NAMES = {n: n.name.lower() for n in Node}


@dataclass(frozen=True)
class Decision:
    """What the loop does this cycle.

    Attributes
    ----------
    state
        The state the rules ask for: ``STARTING`` (a link is not open), ``WAITING`` (no
        complete data yet), ``RUNNING`` (no fault) or ``FAULT`` (a fault; the reaction says
        whether the law still runs, bridged, or the hold, or the brakes).
    faults
        The active faults, sorted.
    reaction
        `Reaction.BRAKE` in ``STARTING`` and ``WAITING`` (nothing actuates).
    """

    state: State
    faults: tuple[str, ...]
    reaction: Reaction


def inputs_view(
    view: SensorView, now: float, sample_fresh: bool = False, imu_age: float | None = None
) -> InputsView:
    """The inputs as the safety rules read them at monotonic time `now` [s].

    Parameters
    ----------
    view
        The snapshot of the inputs.
    now
        Monotonic time of the cycle [s].
    sample_fresh
        Lockstep: the sample is new by its sequence number, so it counts as fresh whatever its
        wall-clock age (the plant may have held it while the daemon got ready).
    imu_age
        Lockstep, with `sample_fresh`: the IMU's age in simulated time [s] (0 when None).
    """
    if view.imu is None:
        age_imu = None
    elif sample_fresh:
        age_imu = imu_age if imu_age is not None else 0.0
    else:
        age_imu = now - view.imu.received_monotonic
    node_ages: dict[str, float] = {}
    if view.feedback is None:
        age_fb = None
    elif sample_fresh:
        age_fb = 0.0
    else:
        age_fb = now - view.feedback.t_oldest
        node_ages = {_NODE_NAMES[n]: now - t for n, t in view.feedback.node_t.items()}
    return InputsView(
        imu_age=age_imu,
        feedback_age=age_fb,
        node_ages={k: (None if t is None else now - t) for k, t in view.node_seen.items()},
        node_states=view.node_states,
        estop=view.estop,
        phi=view.imu.angles[:2] if view.imu is not None else None,
        checks=view.checks,
        feedback_node_ages=node_ages,
    )


def classify(
    links_open: bool, faults: Iterable[str], had_data: bool
) -> tuple[State, tuple[str, ...]]:
    """The state the rules ask for, and the active faults (sorted, without repeats).

    Parameters
    ----------
    links_open
        Both the CAN bus and the IMU link are open (else ``STARTING``, no faults).
    faults
        The active fault names (the safety rules', plus ``controller_error`` and
        ``operator_stop`` from the daemon).
    had_data
        The inputs were complete and fault-free once since start-up: until then, missing
        inputs (``imu_stale``, ``feedback_stale``, ``node_lost:*``) mean ``WAITING``, not a
        fault.
    """
    if not links_open:
        return State.STARTING, ()
    found = tuple(sorted(set(faults)))
    if not found:
        return State.RUNNING, ()
    if not had_data and all(base_name(f) in STARTUP_FAULTS for f in found):
        return State.WAITING, found
    return State.FAULT, found


def reaction_for(
    state: State,
    faults: tuple[str, ...],
    episode_age: float,
    limits: PolicyLimits,
    stopping: bool = False,
) -> Reaction:
    """The reaction in `state` to `faults`, `episode_age` [s] into the episode (nan: none).

    Nothing actuates while ``STARTING`` or ``WAITING`` (brake). In a controlled stop
    (`stopping`) the loop holds where the law would act or bridge, if the positions can be
    trusted, and brakes otherwise.
    """
    if state not in (State.RUNNING, State.FAULT):
        return Reaction.BRAKE
    reaction = react(faults, episode_age, limits)
    if stopping and reaction in (Reaction.ACT, Reaction.BRIDGE):
        reaction = Reaction.HOLD if all(allows_hold(f) for f in faults) else Reaction.BRAKE
    return reaction


def decide(
    links_open: bool,
    faults: Iterable[str],
    had_data: bool,
    episode_age: float,
    limits: PolicyLimits,
    stopping: bool = False,
) -> Decision:
    """`classify` then `reaction_for`: the whole decision of one cycle.

    `episode_age` is the age of the fault episode at this cycle [s] (`FaultEpisode.age`, nan
    when there is none); the other parameters are those of `classify` and `reaction_for`.
    """
    state, found = classify(links_open, faults, had_data)
    return Decision(state, found, reaction_for(state, found, episode_age, limits, stopping))


class LockstepImuWait:
    """Lockstep: how long a complete feedback set waits for its IMU message.

    The plant sends a sample's feedback frames and its IMU message one after the other; the
    daemon answers the sample once both are in. When the IMU message does not follow within
    `grace` [s] of the moment the set was first seen without it (`grace_missing` when the
    previous sample went without one too), the sample is answered without it (counted by the
    caller). The sequence number of the set wraps at 256, so the time a set was first seen is
    forgotten when a sample is answered: a later sample that carries the same number waits
    its own grace, not what is left of an old one.

    Parameters
    ----------
    grace, grace_missing
        The waits [s].
    """

    def __init__(self, grace: float, grace_missing: float) -> None:
        self.grace = grace
        self.grace_missing = grace_missing
        self._seq: int | None = None  # the set waiting since `_since`
        self._since = 0.0

    def keep_waiting(self, seq: int, now: float, previous_had_imu: bool) -> bool:
        """Whether the set `seq`, complete but without a new IMU message at `now` [s], waits
        on (True) or is answered without it (False)."""
        if self._seq != seq:
            self._seq, self._since = seq, now
        grace = self.grace if previous_had_imu else self.grace_missing
        return now - self._since < grace

    def answered(self) -> None:
        """A sample was answered (with or without its IMU message): forget the wait."""
        self._seq = None
