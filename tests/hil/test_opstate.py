"""The state an operator decides on: motion phases, the shaped move's progress, safe to
manipulate, and what the daemon hands to telemetry of it."""

from __future__ import annotations

import math
from typing import Any

import msgspec
import numpy as np
import pytest

from controller.equilibrium import equilibrium_state
from controller.robust import RobustDampingController
from hil.config import CanConfig, Config
from hil.daemon.factory import build_controller
from hil.daemon.lifecycle import State as LoopState
from hil.daemon.opstate import (
    ARRIVED_TOL,
    TargetPhase,
    arm_error,
    safe_to_manipulate,
    target_phase,
    yaw_error,
)
from hil.daemon.service import ControllerService
from hil.daemon.telemetry.snapshot import CycleSnapshot, LifecycleEvent


def test_a_target_is_moving_then_arrived_within_5_mrad_then_settled() -> None:
    assert ARRIVED_TOL == 5e-3
    moving = target_phase(0.2, (0.4, 7.5), platform_settled=True)
    assert moving == TargetPhase("moving", 0.4, 7.5)
    assert target_phase(0.0051, (1.0, 0.0), True).phase == "moving"
    assert target_phase(0.0049, (0.99, 0.1), False) == TargetPhase("arrived", 1.0, 0.0)
    assert target_phase(0.0049, None, True) == TargetPhase("settled", 1.0, 0.0)
    no_shaper = target_phase(0.3, None, True)
    assert no_shaper.phase == "moving" and math.isnan(no_shaper.progress)
    assert target_phase(math.nan, None, True).phase == ""
    # yaw wraps: 2 pi - 1 mrad from the target is 1 mrad away
    assert yaw_error(math.pi - 0.0005, -math.pi + 0.0005) == pytest.approx(0.001)
    assert arm_error(np.array([0.1, 0, 0, 0, 0, 0, 0.0]), np.zeros(7)) == pytest.approx(0.1)
    assert math.isnan(arm_error(np.full(7, np.nan), np.zeros(7)))


def test_safe_to_manipulate_needs_running_no_fault_and_every_target_settled() -> None:
    s, a = TargetPhase("settled", 1.0, 0.0), TargetPhase("arrived", 1.0, 0.0)
    assert safe_to_manipulate("running", (), s, s)
    assert not safe_to_manipulate("running", (), s, a)
    assert not safe_to_manipulate("running", ("imu_stale",), s, s)
    assert not safe_to_manipulate("holding", (), s, s)


@pytest.fixture(scope="module")
def robust() -> RobustDampingController:
    ctl = build_controller(Config(), law="robust")
    assert isinstance(ctl, RobustDampingController)
    return ctl


def test_the_robust_laws_move_progress_follows_its_shaper(robust: RobustDampingController) -> None:
    ctl = robust
    assert ctl.move_progress() == (1.0, 0.0)  # before the first update
    tg = ctl.targets
    q = equilibrium_state(tg.qm_star, tg.qr_des, tg.gamma_des)
    duration = max(d for _, d in ctl._shaper) + ctl._step_time  # ZVD: 1.5 pendulum periods
    ctl.update(0.0, 0.005, q, np.zeros(12))  # the first update starts a move from where it is
    share, left = ctl.move_progress()
    assert share == 0.0 and left == pytest.approx(duration)
    t0 = duration
    ctl.update(t0, 0.005, q, np.zeros(12))
    assert ctl.move_progress() == (1.0, 0.0)
    ctl.set_targets(ctl.targets_for(tg.qr_des + np.array([0.1, 0, 0, 0, 0, 0, 0]), 0.2))
    share0, left0 = ctl.move_progress()
    duration = max(d for _, d in ctl._shaper) + ctl._step_time  # the new pose's period
    assert share0 == 0.0 and left0 == pytest.approx(duration)
    assert 5.0 < duration < 60.0
    ctl.update(duration * 0.5 + t0, 0.005, q, np.zeros(12))
    share, left = ctl.move_progress()
    assert share == pytest.approx(0.5, abs=1e-9)  # a symmetric shaper is half done at half time
    assert left == pytest.approx(duration / 2)
    ctl.update(t0 + duration + 1.0, 0.005, q, np.zeros(12))
    assert ctl.move_progress() == (1.0, 0.0)


class _Telemetry:
    def __init__(self) -> None:
        self.snaps: list[CycleSnapshot] = []
        self.events: list[LifecycleEvent] = []

    def start(self) -> None: ...

    def close(self) -> None: ...

    def on_cycle(self, snap: CycleSnapshot) -> None:
        self.snaps.append(snap)

    def on_event(self, ev: LifecycleEvent) -> None:
        self.events.append(ev)

    def take_commands(self) -> list[Any]:
        return []


@pytest.fixture()
def service() -> tuple[ControllerService, _Telemetry]:
    cfg = msgspec.structs.replace(Config(), can=CanConfig(interface="virtual", channel="opst"))
    tel = _Telemetry()
    return ControllerService(cfg, telemetry=tel), tel


def test_the_daemon_hands_over_phases_and_the_laws_estimates(
    service: tuple[ControllerService, _Telemetry],
) -> None:
    svc, tel = service
    ctl = svc.controller
    assert isinstance(ctl, RobustDampingController)
    tg = ctl.targets
    q = equilibrium_state(tg.qm_star, tg.qr_des, tg.gamma_des)
    out = ctl.update(0.0, svc.period, q, np.zeros(12))
    svc._publish(0.0, (q, np.zeros(12)), out, out.u)
    snap = tel.snaps[-1]
    # at the target, at rest, but not running yet: settled, not safe
    assert (snap.yaw_phase, snap.arm_phase) == ("settled", "settled")
    assert snap.state != "running" and not snap.safe_to_manipulate
    assert isinstance(snap.law_balancing_point, np.ndarray)
    assert isinstance(snap.law_balance_offset, np.ndarray)
    assert np.allclose(snap.law_balancing_point, ctl.balancing_point())
    assert np.allclose(snap.law_balance_offset, ctl.balance.b)
    assert snap.law_damping is False and snap.law_swing_mode is False
    assert 0.0 <= snap.law_swing_amplitude < 1e-3  # type: ignore[operator]
    # running with no fault: safe; a fault takes it away (the phases stay)
    svc.lifecycle.set(LoopState.RUNNING, "inputs fresh")
    svc._publish(0.0, (q, np.zeros(12)), out, out.u)
    assert tel.snaps[-1].state == "running" and tel.snaps[-1].safe_to_manipulate
    svc.lifecycle.set(LoopState.FAULT, "imu_stale", ("imu_stale",))
    svc._publish(0.0, (q, np.zeros(12)), out, out.u)
    assert tel.snaps[-1].arm_phase == "settled" and not tel.snaps[-1].safe_to_manipulate
    svc.lifecycle.set(LoopState.RUNNING, "inputs fresh")
    # a new arm target 0.1 rad away: moving, with the shaper's progress and time left
    ctl.set_targets(ctl.targets_for(tg.qr_des + np.array([0.1, 0, 0, 0, 0, 0, 0]), 0.0))
    svc._publish(0.0, (q, np.zeros(12)), out, out.u)
    snap = tel.snaps[-1]
    assert snap.arm_phase == "moving" and snap.yaw_phase == "settled"
    assert snap.arm_progress == 0.0 and snap.arm_time_left > 5.0
    assert snap.state == "running" and not snap.safe_to_manipulate
    # an incomplete measurement: no phase
    svc._publish(0.0, None, None, np.zeros(10))
    assert tel.snaps[-1].arm_phase == "" and not tel.snaps[-1].safe_to_manipulate


class _Pending:
    def __init__(self, op: str, gamma_des: float | None = None) -> None:
        self.op, self.qr_des, self.gamma_des = op, None, gamma_des
        self.answer: tuple[bool, str] | None = None

    def reply(self, ok: bool, message: str) -> None:
        self.answer = (ok, message)


def test_every_operator_command_and_target_change_is_an_event(
    service: tuple[ControllerService, _Telemetry],
) -> None:
    svc, tel = service
    for p in (_Pending("set_targets", gamma_des=0.25), _Pending("stop"), _Pending("resume")):
        svc.commands.apply(p)
    svc.commands.apply(_Pending("resume"))  # not stopped: refused
    kinds = [(e.kind, e.op, e.accepted) for e in tel.events]
    assert kinds[0] == ("targets", "set_targets", True)
    assert kinds[1:3] == [("command", "stop", True), ("command", "resume", True)]
    assert kinds[3] == ("command", "resume", False) and len(kinds) == 4
    first = tel.events[0]
    assert "gamma_des 0.2500 rad" in first.reason and first.state == first.previous


def test_a_daemons_false_is_on_the_wire(service: tuple[ControllerService, _Telemetry]) -> None:
    import json

    from hil.daemon.telemetry.snapshot import state_message
    from hil.telemetry.schema import to_json

    svc, tel = service
    ctl = svc.controller
    tg = ctl.targets
    q = equilibrium_state(tg.qm_star, tg.qr_des, tg.gamma_des)
    out = ctl.update(0.0, svc.period, q, np.zeros(12))
    svc._publish(0.0, (q, np.zeros(12)), out, out.u)
    js = json.loads(to_json(state_message(tel.snaps[-1], "p1", 0, 1.0)))
    assert js["safe_to_manipulate"] is False and js["yaw_phase"] == "settled"
    assert js["law_damping"] is False and len(js["law_balancing_point"]) == 2
