"""The daemon's words for its state: the systemd status line and the reason of a transition."""

from __future__ import annotations

from hil.daemon.lifecycle import State
from hil.daemon.policy import LOCKSTEP_STALL_S, PLANT_LOST


def status_line(
    state: State, faults: tuple[str, ...], law: str, rate_hz: float, waiting: str | None
) -> str:
    """The status line (systemd's ``STATUS=``) in `state` with `faults`.

    Parameters
    ----------
    state, faults
        The lifecycle's.
    law
        The control law's name.
    rate_hz
        The loop's nominal rate [Hz].
    waiting
        Why a link is not open yet (None: none known).
    """
    if state == State.RUNNING:
        return f"running: law {law}, {rate_hz:.0f} Hz"
    if state == State.FAULT:
        return "fault: " + ", ".join(faults)
    if state == State.STARTING:
        return f"starting: {waiting or 'opening buses'}"
    if state == State.WAITING:
        return "waiting for sensors: " + ", ".join(faults)
    if state == State.HOLDING:
        return "holding: " + (", ".join(faults) or "stop requested")
    return str(state.value)


def transition_reason(state: State, faults: tuple[str, ...], t: float | None, starting: str) -> str:
    """Why the lifecycle enters `state` with `faults` at controller time `t` [s] (None: not
    said); `starting` is the reason of ``STARTING`` (the current status line)."""
    at = "" if t is None else f" at t = {t:.3f} s"
    if state == State.STARTING:
        return starting
    if state == State.RUNNING:
        return "inputs fresh, actuating" + at
    if state == State.HOLDING:
        why = ", ".join(faults) or "stop requested"
        return f"{why}: holding arm and masses{at}"
    if PLANT_LOST in faults:
        # the cause first: the stale inputs that come with it are its consequences
        others = ", ".join(f for f in faults if f != PLANT_LOST)
        lost = f"{PLANT_LOST} (no sample from the lockstep plant for {LOCKSTEP_STALL_S:g} s)"
        return lost + (f", {others}" if others else "") + at
    return ", ".join(faults) + at
