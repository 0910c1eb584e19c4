"""Lifecycle states of the controller daemon and the log line of every change."""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable

log = logging.getLogger("hil.lifecycle")


class State(enum.Enum):
    """The daemon's states (ros2_control-style lifecycle, reduced to what this service needs).

    starting              opening the buses
    waiting_for_sensors   buses open, waiting until IMU and CAN feedback are fresh
    running               actuating (the law; short gaps of an input are bridged)
    holding               a fault that leaves the arm and mass positions trustworthy, or the
                          controlled stop: gravity-compensated hold of the last good positions
    fault                 a safety rule tripped: disabled zero commands (the drives brake)
                          until the cause clears
    stopping              SIGTERM/SIGINT received, hold done: the controller's heartbeat says
                          stopping and disabled zeros go out (the drives brake), then exit
    """

    STARTING = "starting"
    WAITING = "waiting_for_sensors"
    RUNNING = "running"
    HOLDING = "holding"
    FAULT = "fault"
    STOPPING = "stopping"


Listener = Callable[[State, State, tuple[str, ...], str], None]


class Lifecycle:
    """Holds the state and the active faults; logs each change once and tells listeners."""

    def __init__(self) -> None:
        self.state = State.STARTING
        self.faults: tuple[str, ...] = ()
        self._listeners: list[Listener] = []

    def subscribe(self, listener: Listener) -> None:
        """Call `listener(new, old, faults, reason)` on every change."""
        self._listeners.append(listener)

    def set(self, state: State, reason: str, faults: tuple[str, ...] = ()) -> bool:
        """Move to `state` with `faults`; returns True if anything changed."""
        if state == self.state and faults == self.faults:
            return False
        old = self.state
        self.state, self.faults = state, faults
        listed = ", ".join(faults) or "none"
        if state == old:
            if reason == listed:
                log.warning("faults now %s", listed)
            else:
                log.warning("faults now %s: %s", listed, reason)
        else:
            level = logging.WARNING if state in (State.FAULT, State.HOLDING) else logging.INFO
            log.log(level, "state %s -> %s: %s", old.value, state.value, reason)
        for listener in self._listeners:
            listener(state, old, faults, reason)
        return True
