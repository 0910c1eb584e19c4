"""What a scheduler drives: the daemon's cycle and its keep-alive, as a protocol."""

from __future__ import annotations

import threading
from typing import Protocol

from hil.daemon.commander import Commander
from hil.daemon.lifecycle import State
from hil.daemon.loop_timing import LoopTiming
from hil.daemon.sensors import SensorHub, SensorView
from hil.daemon.writer import CommandWriter


class DaemonLoop(Protocol):
    """The daemon as its schedulers see it (`hil.daemon.service.ControllerService`).

    Attributes
    ----------
    period
        The control period [s].
    started
        Monotonic time the daemon started [s] (real time's controller time is measured
        from it).
    stop_event
        Set when the daemon is asked to stop (the controlled stop then runs its course:
        `stop_done`).
    """

    period: float
    started: float
    stop_event: threading.Event
    hub: SensorHub
    timing: LoopTiming
    writer: CommandWriter
    commander: Commander

    def stop_done(self, t: float) -> bool:
        """Whether the controlled stop is over at controller time `t` [s] (once per cycle)."""
        ...

    def assess(
        self,
        view: SensorView,
        now: float,
        sample_fresh: bool = False,
        imu_age: float | None = None,
    ) -> tuple[State, tuple[str, ...]]:
        """The state the safety rules ask for, and the faults (`Commander.assess`)."""
        ...

    def cycle(
        self,
        now: float,
        t: float,
        view: SensorView,
        sample_fresh: bool = False,
        imu_age: float | None = None,
        assessed: tuple[State, tuple[str, ...]] | None = None,
    ) -> None:
        """One cycle read (done: `view`) -> update -> write at controller time `t` [s]."""
        ...

    def service_commands(self) -> None:
        """Apply the operator's pending commands (never blocks)."""
        ...

    def enter(self, state: State, faults: tuple[str, ...]) -> None:
        """Set the lifecycle to `state` with `faults` (nothing sent)."""
        ...

    def keep_alive(self, now: float, status: bool = True) -> None:
        """Between cycles: the heartbeat when due, the watchdog, and with `status` the
        status line."""
        ...
