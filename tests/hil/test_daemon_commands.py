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
from hil.factory import build_controller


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
    out = [proto.decode(m) for m in bus.sent]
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
