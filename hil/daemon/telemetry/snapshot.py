"""What the control loop hands to telemetry, and how it becomes a message.

The loop builds a `CycleSnapshot` (or a `LifecycleEvent`) and hands it over; that is all it pays
(a frozen struct of copies, no encoding). The publisher thread turns it into the `State` (or
`Lifecycle`) message with `state_message` (`lifecycle_message`): every field of the message that
is not the header is taken from the snapshot *by name*; the names come from the message struct
(`STATE_FROM_SNAPSHOT`), so the message stays the one definition of what is published and a
field added to `State` only needs the loop to hand it over under the same name.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import msgspec
import numpy as np
from msgspec import UNSET, UnsetType
from numpy.typing import NDArray

from hil.telemetry.messages import SCHEMA_VERSION, Lifecycle, Published, State

Vector = NDArray[np.float64]


class CycleSnapshot(msgspec.Struct, frozen=True):
    """One control cycle, as telemetry sees it (arrays are copies owned by the snapshot).

    The fields named as in `hil.telemetry.messages.State` mean what the message says (units
    there); the others feed ``hil.timing`` and ``hil.status``.

    Attributes
    ----------
    t
        Controller time [s].
    cycle
        Loop iteration counter.
    state
        Lifecycle state name.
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
    yaw_phase, yaw_progress, yaw_time_left, arm_phase, arm_progress, arm_time_left
        Motion phase per target, share done, time left [s] (`hil.daemon.opstate`; UNSET
        from a loop that does not work them out).
    safe_to_manipulate
        The rule of docs/telemetry.md holds (UNSET as the phases).
    law_balance_offset, law_balancing_point (2,), law_swing_amplitude, law_swing_floor
        The law's estimates [m] (UNSET for a law without them).
    law_damping, law_swing_mode, law_arm_swing, law_arm_swing_share, law_arm_swing_allowed
        The law's switches, the arm-assisted mode's blend and its permission (UNSET for a law
        without them).
    law_carried_mass
        The weight the arm carries beyond the model, as a mass at the flange [kg] (UNSET as
        above).
    law_schedule_wire
        The flown gains' wire interval (lower, upper; fractions of the model's wire), UNSET
        without a gain schedule.
    ident_*, model_*
        The online identifier's estimates with their 1-sigma and the model's figures
        (`hil.daemon.identifier`; UNSET while it has none or is off): the worker's own lists,
        never modified once handed over.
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
    counters: Mapping[str, int] = msgspec.field(default_factory=dict)
    yaw_phase: str | UnsetType = UNSET
    yaw_progress: float | UnsetType = UNSET
    yaw_time_left: float | UnsetType = UNSET
    arm_phase: str | UnsetType = UNSET
    arm_progress: float | UnsetType = UNSET
    arm_time_left: float | UnsetType = UNSET
    safe_to_manipulate: bool | UnsetType = UNSET
    law_balance_offset: Vector | UnsetType = UNSET
    law_balancing_point: Vector | UnsetType = UNSET
    law_swing_amplitude: float | UnsetType = UNSET
    law_swing_floor: float | UnsetType = UNSET
    law_damping: bool | UnsetType = UNSET
    law_swing_mode: bool | UnsetType = UNSET
    law_arm_swing: bool | UnsetType = UNSET
    law_arm_swing_share: float | UnsetType = UNSET
    law_arm_swing_allowed: bool | UnsetType = UNSET
    law_carried_mass: float | UnsetType = UNSET
    law_schedule_wire: list[float] | UnsetType = UNSET
    ident_wire_length: float | UnsetType = UNSET
    ident_wire_length_sigma: float | UnsetType = UNSET
    model_wire_length: float | UnsetType = UNSET
    ident_com_depth: list[float] | UnsetType = UNSET
    ident_com_depth_sigma: list[float] | UnsetType = UNSET
    model_com_depth: list[float] | UnsetType = UNSET
    ident_mass_share: list[float] | UnsetType = UNSET
    ident_mass_share_sigma: list[float] | UnsetType = UNSET
    model_mass_share: list[float] | UnsetType = UNSET
    ident_masses: list[float] | UnsetType = UNSET
    ident_masses_sigma: list[float] | UnsetType = UNSET
    model_masses: list[float] | UnsetType = UNSET
    ident_offset: list[float] | UnsetType = UNSET
    ident_offset_sigma: list[float] | UnsetType = UNSET
    ident_samples: int | UnsetType = UNSET
    ident_excited: int | UnsetType = UNSET
    ident_residual_ratio: float | UnsetType = UNSET
    ident_compiled: bool | UnsetType = UNSET


class LifecycleEvent(msgspec.Struct, frozen=True):
    """A change of lifecycle state or of the active faults (the `Lifecycle` message's body).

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
    kind
        ``transition``, ``command`` or ``targets`` (`hil.telemetry.messages.Lifecycle`).
    op
        The command's op (empty for a transition).
    accepted
        Whether the command was applied.
    """

    t: float
    state: str
    previous: str
    faults: tuple[str, ...]
    reason: str
    kind: str = "transition"
    op: str = ""
    accepted: bool = True


_HEADER = frozenset(Published.__struct_fields__)
#: `State` fields computed from others: the tilt and its rate are q[0:2] and qdot[0:2].
_DERIVED = frozenset({"phi", "phi_dot"})
#: The `State` fields taken from a `CycleSnapshot` by name.
STATE_FROM_SNAPSHOT: tuple[str, ...] = tuple(
    f for f in State.__struct_fields__ if f not in _HEADER and f not in _DERIVED
)
#: The `Lifecycle` fields taken from a `LifecycleEvent` by name.
LIFECYCLE_FROM_EVENT: tuple[str, ...] = tuple(
    f for f in Lifecycle.__struct_fields__ if f not in _HEADER
)

_missing = [
    *(f for f in STATE_FROM_SNAPSHOT if f not in CycleSnapshot.__struct_fields__),
    *(f for f in LIFECYCLE_FROM_EVENT if f not in LifecycleEvent.__struct_fields__),
]
if _missing:  # pragma: no cover - a field added to a message but not to what the loop hands over
    raise ImportError(
        f"hil.daemon.telemetry.snapshot: the loop hands over no {', '.join(_missing)}"
    )


def _plain(value: Any) -> Any:
    """Arrays and numpy scalars as Python lists and numbers, tuples as lists."""
    tolist = getattr(value, "tolist", None)
    if tolist is not None:
        return tolist()
    if isinstance(value, tuple):
        return list(value)
    return value


def state_message(snap: CycleSnapshot, platform: str, seq: int, wall_time: float) -> State:
    """The ``hil.state`` message of one cycle.

    Parameters
    ----------
    snap
        The cycle.
    platform
        Platform id.
    seq
        Per-topic message counter.
    wall_time
        UNIX time when the loop handed the cycle over [s].
    """
    body = {name: _plain(getattr(snap, name)) for name in STATE_FROM_SNAPSHOT}
    q, qdot = body["q"], body["qdot"]
    return State(
        version=SCHEMA_VERSION,
        platform=platform,
        seq=seq,
        wall_time=wall_time,
        phi=q[0:2],
        phi_dot=qdot[0:2],
        **body,
    )


def lifecycle_message(ev: LifecycleEvent, platform: str, seq: int, wall_time: float) -> Lifecycle:
    """The ``hil.lifecycle`` message of one event (parameters as `state_message`)."""
    body = {name: _plain(getattr(ev, name)) for name in LIFECYCLE_FROM_EVENT}
    return Lifecycle(
        version=SCHEMA_VERSION, platform=platform, seq=seq, wall_time=wall_time, **body
    )
