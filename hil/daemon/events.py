"""The daemon's events for telemetry: its lifecycle's transitions and the operator's answers."""

from __future__ import annotations

from hil.daemon.lifecycle import Lifecycle, State
from hil.daemon.telemetry.snapshot import LifecycleEvent


def transition_event(
    t: float, new: State, old: State, faults: tuple[str, ...], reason: str
) -> LifecycleEvent:
    """The lifecycle went from `old` to `new` with `faults` at controller time `t` [s]."""
    return LifecycleEvent(t=t, state=new.value, previous=old.value, faults=faults, reason=reason)


def command_event(
    t: float, lifecycle: Lifecycle, op: str, accepted: bool, message: str
) -> LifecycleEvent:
    """An operator command `op` was answered at controller time `t` [s] (kind ``targets``
    when it changed them, else ``command``)."""
    st = lifecycle.state.value
    changed = op == "set_targets" and accepted
    return LifecycleEvent(
        t=t,
        state=st,
        previous=st,
        faults=lifecycle.faults,
        reason=message,
        kind="targets" if changed else "command",
        op=op,
        accepted=accepted,
    )
