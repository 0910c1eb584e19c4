"""The operator's commands handled alone: targets, stop and resume, with the ESTOP frames sent."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from msgspec.structs import replace

from description.params import SystemParams
from drivers.can.frames import EstopAction, EstopFrame, EstopReason, Node
from drivers.can.protocol import CanProtocol
from hil.config import Config
from hil.daemon.commands import CommandHandler
from hil.daemon.factory import build_controller


@dataclass
class Pending:
    op: str
    qr_des: tuple[float, ...] | None = None
    gamma_des: float | None = None
    answer: tuple[bool, str] | None = None

    def reply(self, accepted: bool, reason: str) -> None:
        self.answer = (accepted, reason)


@dataclass
class FakeBus:
    """Records what the handler sends; holds an e-stop latch like the sensor hub's."""

    estop_latched: bool = False
    sent: list[Any] = field(default_factory=list)
    resumes: int = 0

    def send(self, frames: list[Any]) -> bool:
        self.sent.extend(frames)
        return True

    def operator_resume(self) -> None:
        self.resumes += 1
        self.estop_latched = False


def handler(cfg: Config | None = None) -> tuple[CommandHandler, FakeBus]:
    bus = FakeBus()
    cfg = cfg or Config()
    return CommandHandler(build_controller(cfg), CanProtocol(), bus), bus


def estops(bus: FakeBus) -> list[EstopFrame]:
    proto = CanProtocol()
    out = [proto.decode(*m) for m in bus.sent]
    assert all(isinstance(f, EstopFrame) for f in out)
    return out  # type: ignore[return-value]


def test_set_targets_moves_the_balance_point() -> None:
    h, bus = handler()
    p = Pending("set_targets", gamma_des=0.3)
    h.apply(p)
    assert p.answer is not None and p.answer[0] and "q_m* = [-0.4269, 0.4269]" in p.answer[1]
    assert h.controller.targets.gamma_des == 0.3 and bus.sent == []


def test_a_posture_whose_balance_point_is_beyond_the_rails_is_refused() -> None:
    short = replace(Config(), model=SystemParams.from_mapping({"rail_travel": 0.5}))
    h, _ = handler(short)
    p = Pending("set_targets", qr_des=(0.0, 1.5707963, 0, 0, 0, 0, 0))
    h.apply(p)
    assert p.answer is not None and not p.answer[0]
    assert "outside the rails (+-0.5 m)" in p.answer[1]
    assert h.controller.targets.qr_des[0] == pytest.approx(np.pi / 4)  # unchanged
    assert h.controller.targets.qr_des[1] == pytest.approx(np.pi / 2)


def test_stop_sends_an_estop_and_holds_until_resume_which_clears_it() -> None:
    h, bus = handler()
    p = Pending("resume")
    h.apply(p)
    assert p.answer == (False, "not stopped") and bus.sent == []
    h.apply(p := Pending("stop"))
    assert p.answer is not None and p.answer[0] and h.stop_requested
    h.apply(p := Pending("resume"))
    assert p.answer is not None and p.answer[0] and not h.stop_requested and bus.resumes == 1
    frames = estops(bus)
    assert [(f.action, f.source_node, f.reason) for f in frames] == [
        (EstopAction.STOP, Node.CONTROLLER, EstopReason.OPERATOR),
        (EstopAction.CLEAR, Node.CONTROLLER, EstopReason.OPERATOR),
    ]
    assert [f.counter for f in frames] == [1, 2]  # a rolling counter


def test_resume_releases_an_estop_latched_by_the_bus_and_unknown_ops_are_refused() -> None:
    h, bus = handler()
    bus.estop_latched = True  # a drive's estop, not ours
    h.apply(p := Pending("resume"))
    assert p.answer is not None and p.answer[0] and not bus.estop_latched
    h.apply(p := Pending("reboot"))
    assert p.answer == (False, "unknown command 'reboot'")


def test_every_answered_command_is_told_once_with_its_outcome() -> None:
    told: list[tuple[str, bool, str]] = []
    bus = FakeBus()
    h = CommandHandler(
        build_controller(Config()),
        CanProtocol(),
        bus,
        on_answer=lambda op, ok, msg: told.append((op, ok, msg)),
    )
    h.apply(Pending("set_targets", gamma_des=0.3))
    h.apply(Pending("resume"))  # not stopped: refused, still told
    h.apply(Pending("stop"))
    h.apply(Pending("resume"))
    h.apply(Pending("jump"))
    assert [(op, ok) for op, ok, _ in told] == [
        ("set_targets", True),
        ("resume", False),
        ("stop", True),
        ("resume", True),
        ("jump", False),
    ]
    assert "gamma_des 0.3000 rad" in told[0][2] and "q_m* = [-0.4269, 0.4269] m" in told[0][2]
    assert told[1][2] == "not stopped"


def test_a_stop_notes_whether_the_estop_latch_was_set_before_it() -> None:
    h, bus = handler()
    h.apply(Pending("stop"))
    assert h.stop_requested and not h.estop_before_stop  # the latch comes from our own frame
    bus.estop_latched = True
    h.apply(Pending("stop"))  # a second stop: still the operator's
    assert not h.estop_before_stop
    h.apply(Pending("resume"))
    bus.estop_latched = True  # a hardware e-stop, then an operator stop on top
    h.apply(Pending("stop"))
    assert h.estop_before_stop
    h.apply(Pending("resume"))
    assert not h.stop_requested and not h.estop_before_stop


def test_the_operator_forbids_and_allows_the_arm_swing_mode() -> None:
    h, bus = handler()
    arm = h.controller.arm_swing  # type: ignore[attr-defined]
    assert arm is not None and arm.allowed
    p = Pending("forbid_arm_swing")
    h.apply(p)
    assert p.answer == (True, "arm swing damping forbidden: arm on targets")
    assert not arm.allowed and bus.sent == []
    p = Pending("allow_arm_swing")
    h.apply(p)
    assert p.answer is not None and p.answer[0] and arm.allowed


def test_allowing_the_arm_swing_mode_says_when_the_config_keeps_it_off() -> None:
    cfg = replace(Config(), arm_swing=replace(Config().arm_swing, enabled=False))
    h, _ = handler(cfg)
    p = Pending("allow_arm_swing")
    h.apply(p)
    assert p.answer is not None and p.answer[0]
    assert "arm_swing.enabled is false" in p.answer[1]


def test_a_law_without_the_arm_swing_mode_refuses_the_switch() -> None:
    cfg = replace(Config(), controller=replace(Config().controller, law="proposed"))
    h, _ = handler(cfg)
    p = Pending("forbid_arm_swing")
    h.apply(p)
    assert p.answer == (False, "this law has no arm-assisted swing damping")
