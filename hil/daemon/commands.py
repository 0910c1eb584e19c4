"""The operator's commands to the daemon: ``set_targets``, ``stop``, ``resume`` and the arm
swing switch.

Telemetry authenticates and validates each request (docs/telemetry.md) and queues it; the loop
hands them to `CommandHandler` once per cycle, which applies them and replies. A ``stop``
sends an operator ESTOP frame and latches ``operator_stop`` (zero commands until a
``resume``); a ``resume`` clears it, releases the daemon's e-stop latch and sends the ESTOP
clear; ``set_targets`` asks the law for the targets (its own check of reachability);
``forbid_arm_swing`` / ``allow_arm_swing`` switch the robust law's arm-assisted swing damping
(a forbidden mode fades out and the arm returns to its target through its PD). Every
answered request is told to `CommandHandler.on_answer` (the daemon makes it an event).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from controller.damping import DampingController
from controller.errors import ControllerError
from drivers.can.frames import EstopAction, EstopReason, Node
from drivers.can.protocol import CanProtocol
from drivers.can.sequence import next_seq

log = logging.getLogger("hil.daemon")

#: After a resume, how long the drives' estop heartbeats still count as the operator stop's [s]
#: (they answer the CLEAR within a heartbeat period or two).
RESUME_GRACE_S = 0.5


class CommandBus(Protocol):
    """What the handler needs of the daemon's inputs (`hil.daemon.sensors.SensorHub`)."""

    @property
    def estop_latched(self) -> bool: ...

    def send(self, frames: list[Any]) -> bool: ...

    def operator_resume(self) -> None: ...


class PendingCommand(Protocol):
    """One validated request (`hil.daemon.telemetry.command_gate`): its fields and its reply."""

    op: str
    qr_des: Any
    gamma_des: Any

    def reply(self, ok: bool, message: str) -> None: ...


class CommandHandler:
    """Applies the operator's requests.

    Parameters
    ----------
    controller
        The law whose targets ``set_targets`` changes.
    protocol
        Encodes the ESTOP frames.
    bus
        Sends them, and holds the daemon's e-stop latch.
    on_answer
        Called with (op, accepted, message) once each request is answered; ``set_targets``
        accepted means the targets changed (message: the new targets).

    Attributes
    ----------
    stop_requested
        An operator ``stop`` is in force (the daemon adds the fault ``operator_stop``).
    estop_before_stop
        The daemon's e-stop latch was already set when the operator stopped (a hardware
        e-stop, which keeps its own fault ``estop``).
    estop_counter
        Rolling counter of the last ESTOP frame sent (0..255).
    resumed_at
        Monotonic time [s] of the last accepted ``resume`` of an operator stop, None before:
        for `RESUME_GRACE_S` after it the drives may still answer with heartbeats in state
        estop, the operator stop's own echo, not a hardware e-stop.
    """

    def __init__(
        self,
        controller: DampingController,
        protocol: CanProtocol,
        bus: CommandBus,
        on_answer: Callable[[str, bool, str], None] | None = None,
    ):
        self.controller = controller
        self.protocol = protocol
        self.bus = bus
        self.on_answer = on_answer
        self.stop_requested = False
        self.estop_before_stop = False
        self.estop_counter = 0
        self.resumed_at: float | None = None

    def stop_echo(self, now: float) -> bool:
        """The drives' estop state at monotonic `now` [s] may still be the operator stop's."""
        return self.resumed_at is not None and now - self.resumed_at < RESUME_GRACE_S

    def apply_all(self, pending: list[Any]) -> None:
        """Apply each request in turn (never blocks)."""
        for request in pending:
            self.apply(request)

    def apply(self, pending: PendingCommand) -> None:
        """One request; it is answered through ``pending.reply(ok, message)``."""
        ok, message = self._apply(pending)
        pending.reply(ok, message)
        if self.on_answer is not None:
            self.on_answer(pending.op, ok, message)

    def _apply(self, pending: PendingCommand) -> tuple[bool, str]:
        op = pending.op
        if op == "stop":
            if not self.stop_requested:
                self.estop_before_stop = self.bus.estop_latched
            self.stop_requested = True
            self.send_estop(EstopAction.STOP)
            log.warning("operator stop: ESTOP sent, zero commands until resume")
            return True, "stopped: zero commands until resume"
        if op == "resume":
            if not self.stop_requested and not self.bus.estop_latched:
                return False, "not stopped"
            if self.stop_requested and not self.estop_before_stop:
                self.resumed_at = time.monotonic()
            self.stop_requested = False
            self.estop_before_stop = False
            self.bus.operator_resume()
            self.send_estop(EstopAction.CLEAR)
            log.warning("operator resume: ESTOP cleared")
            return True, "resumed: actuating once the inputs are fresh"
        if op == "set_targets":
            return self._set_targets(pending)
        if op in ("forbid_arm_swing", "allow_arm_swing"):
            return self._arm_swing(op == "allow_arm_swing")
        return False, f"unknown command {op!r}"

    def _arm_swing(self, allow: bool) -> tuple[bool, str]:
        arm = getattr(self.controller, "arm_swing", None)
        if arm is None:
            return False, "this law has no arm-assisted swing damping"
        arm.allowed = allow
        log.info("operator: arm-assisted swing damping %s", "allowed" if allow else "forbidden")
        if allow and not arm.config.enabled:
            return True, "allowed, but arm_swing.enabled is false in the config: it stays off"
        return True, "arm swing damping " + ("allowed" if allow else "forbidden: arm on targets")

    def _set_targets(self, pending: PendingCommand) -> tuple[bool, str]:
        tg = self.controller.targets
        qr = tg.qr_des if pending.qr_des is None else np.asarray(pending.qr_des, dtype=float)
        gamma = tg.gamma_des if pending.gamma_des is None else float(pending.gamma_des)
        try:
            new = self.controller.targets_for(qr, gamma)
        except ControllerError as exc:
            return False, str(exc)
        self.controller.set_targets(new)
        log.info(
            "operator targets: gamma_des %.4f rad, qr_des %s, q_m* [%.4f, %.4f] m",
            new.gamma_des,
            np.array2string(new.qr_des, precision=4),
            *new.qm_star,
        )
        qr_text = ", ".join(f"{v:.4f}" for v in new.qr_des)
        return True, (
            f"targets set: gamma_des {new.gamma_des:.4f} rad, qr_des [{qr_text}] rad; "
            f"q_m* = [{new.qm_star[0]:.4f}, {new.qm_star[1]:.4f}] m"
        )

    def send_estop(self, action: EstopAction) -> None:
        """An operator ESTOP frame (stop or clear) with the next rolling counter."""
        self.estop_counter = next_seq(self.estop_counter)
        frame = self.protocol.encode_estop(
            Node.CONTROLLER, action, EstopReason.OPERATOR, self.estop_counter
        )
        self.bus.send([frame])
