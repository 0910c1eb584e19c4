"""``controller_error``: a failing law brakes; the fault clears with its cause (no processes)."""

from __future__ import annotations

from typing import Any

import pytest
from msgspec.structs import replace

from controller.errors import ModelError
from hil.config import CanConfig, Config
from hil.daemon.lifecycle import State
from hil.daemon.service import ControllerService
from tests.hil.test_daemon_unit import view


def test_controller_error_brakes_then_clears_when_the_law_evaluates_again(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    svc = ControllerService(replace(Config(), can=CanConfig(interface="virtual", channel="cerr")))
    sent: list[bool] = []
    svc._write = lambda u, enable, now: sent.append(enable)  # type: ignore[method-assign]
    svc._publish = lambda *a: None  # type: ignore[method-assign]
    ctrl = svc.controller
    broken = False
    calls = {"update": 0, "evaluate": 0}
    real_update, real_evaluate = ctrl.update, ctrl.evaluate

    def update(*args: Any) -> Any:
        calls["update"] += 1
        if broken:
            raise ModelError("the PFL's roll-pitch inertia block is singular")
        return real_update(*args)

    def evaluate(*args: Any) -> Any:
        calls["evaluate"] += 1
        if broken:
            raise ModelError("the PFL's roll-pitch inertia block is singular")
        return real_evaluate(*args)

    monkeypatch.setattr(ctrl, "update", update)
    monkeypatch.setattr(ctrl, "evaluate", evaluate)
    states: list[State] = []
    faults: list[tuple[str, ...]] = []
    evaluated: list[int] = []  # evaluations of the law per cycle
    for k in range(240):  # 1.2 s at 200 Hz; the law fails from 0.1 s to 0.3 s
        t = k * 0.005
        broken = 20 <= k < 60
        if k == 60:
            updates_while_broken = calls["update"]
        before = calls["evaluate"]
        svc.cycle(100.0 + t, t, view(100.0 + t))
        evaluated.append(calls["evaluate"] - before)
        states.append(svc.lifecycle.state)
        faults.append(svc.lifecycle.faults)
    assert states[:20] == [State.RUNNING] * 20 and all(sent[:20])
    # the first failure brakes; then the law is only evaluated (never updated) while braked
    assert updates_while_broken == 21
    hold = svc.cfg.safety.fault_hold_s
    cleared = 60 + round(hold / 0.005)  # held fault_hold_s after the last failure (k = 59)
    assert all(s == State.FAULT for s in states[20:cleared])
    assert all(f == ("controller_error",) for f in faults[20:cleared])
    assert not any(sent[20:cleared])  # disabled zeros while the fault lasts
    assert states[cleared:] == [State.RUNNING] * (240 - cleared) and all(sent[cleared:])
    # every braked cycle after the failing one evaluates the law once (whether `update`
    # itself goes through `evaluate` is the law's business)
    assert evaluated[21:cleared] == [1] * (cleared - 21)
    assert svc.commander.controller_error is None
