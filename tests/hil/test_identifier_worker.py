"""`hil.daemon.identifier`: the online identifier beside the loop, off its hot path."""

from __future__ import annotations

import threading
from typing import Any

import msgspec
import numpy as np
import pytest

from controller.damping import Targets
from controller.equilibrium import equilibrium_state
from hil.config import CanConfig, Config, IdentificationConfig
from hil.daemon.identifier import estimate_fields
from hil.daemon.service import ControllerService
from hil.daemon.telemetry.snapshot import CycleSnapshot, LifecycleEvent, state_message
from tests.waiting import wait_until


class _Telemetry:
    def __init__(self) -> None:
        self.snaps: list[CycleSnapshot] = []

    def start(self) -> None: ...

    def close(self) -> None: ...

    def on_cycle(self, snap: CycleSnapshot) -> None:
        self.snaps.append(snap)

    def on_event(self, ev: LifecycleEvent) -> None: ...

    def take_commands(self) -> list[Any]:
        return []


def _service(**ident: Any) -> tuple[ControllerService, _Telemetry]:
    cfg = msgspec.structs.replace(
        Config(),
        can=CanConfig(interface="virtual", channel="ident"),
        identification=IdentificationConfig(**{"enabled": True, **ident}),
    )
    tel = _Telemetry()
    return ControllerService(cfg, telemetry=tel), tel


def _at_rest(svc: ControllerService) -> tuple[Targets, np.ndarray]:
    tg = svc.controller.targets
    return tg, equilibrium_state(tg.qm_star, tg.qr_des, tg.gamma_des)


def test_a_stalled_worker_never_holds_the_loop_up_and_its_drops_are_counted() -> None:
    svc, _ = _service(queue_size=8, compiled=False)
    worker = svc.identifier
    assert worker is not None
    tg, q = _at_rest(svc)
    entered, release = threading.Event(), threading.Event()
    update = worker._ident.update

    def stalled(*args: Any) -> None:
        entered.set()
        assert release.wait(10.0)
        update(*args)

    worker._ident.update = stalled  # type: ignore[method-assign]
    worker.start()
    try:
        period = svc.period
        worker.offer(0, 0.0, q.copy(), np.zeros(12), tg)
        wait_until(entered.is_set, timeout=5.0, what="the worker to take the first sample")
        for k in range(1, 100):  # the worker is stuck in the first: the loop goes on regardless
            worker.offer(k, k * period, q.copy(), np.zeros(12), tg)
        assert not release.is_set() and worker.samples == 0
        assert worker.fields == {}  # no estimate yet: the loop hands over none
        release.set()
        wait_until(lambda: worker.samples == 9, timeout=5.0, what="the queue's last 8 samples")
    finally:
        release.set()
        worker.close()
    # the first sample, then the 8 newest the queue kept: 91 dropped, one gap (the swing
    # states restart there, the parameters kept)
    c = worker.counters()
    assert (c["identify_samples"], c["identify_drops"], c["identify_gaps"]) == (9, 91, 1)
    assert svc.counters()["identify_drops"] == 91
    # the estimate is worked out every ESTIMATE_EVERY_S of controller time: after the first
    # sample (t = 0) and the first after the gap (t = 0.46 s), not for the 7 that follow it
    assert worker.fields["ident_samples"] == 2


def test_the_estimates_reach_the_state_message_labelled_beside_the_models() -> None:
    svc, tel = _service(compiled=False)
    worker = svc.identifier
    assert worker is not None
    _, q = _at_rest(svc)
    svc._publish(0.0, (q, np.zeros(12)), None, np.zeros(10))
    assert tel.snaps[-1].ident_wire_length is msgspec.UNSET  # none before the first estimate
    ident = worker._ident
    worker.fields = estimate_fields(ident.estimate(), ident.model, ident.compiled)
    svc._publish(0.0, (q, np.zeros(12)), None, np.zeros(10))
    msg = state_message(tel.snaps[-1], "p", 0, 0.0)
    assert msg.model_wire_length == svc.cfg.model.wire_length == 10.0
    assert msg.ident_wire_length == pytest.approx(10.0)  # the prior: the model's
    assert msg.ident_wire_length_sigma == pytest.approx(1.0 / np.sqrt(2.0))  # 1 m per axis
    assert msg.model_mass_share == pytest.approx([10.0 / 45.002] * 2, rel=1e-3)
    assert msg.ident_offset == [0.0, 0.0] and msg.ident_compiled is False


def test_off_in_the_config_no_worker_no_estimates() -> None:
    svc, tel = _service(enabled=False)
    assert svc.identifier is None
    _, q = _at_rest(svc)
    svc._publish(0.0, (q, np.zeros(12)), None, np.zeros(10))
    assert tel.snaps[-1].ident_wire_length is msgspec.UNSET
    assert not any(k.startswith("identify_") for k in svc.counters())


def test_new_targets_move_the_operating_point_and_keep_what_was_learnt() -> None:
    svc, _ = _service(compiled=False)
    worker = svc.identifier
    assert worker is not None
    before = worker._ident
    before.s[:, 2] = before.model.com_depth + 0.5  # learnt: a wire 0.5 m longer
    before.s[:, 4] = 0.003  # and an offset
    before.P[:, 2, 2] = 0.01
    tg = svc.controller.targets_for(np.zeros(7), 0.0)  # the arm folded: another pose
    after = worker._identifier(tg, before)
    assert not np.allclose(after.model.com_depth, before.model.com_depth, atol=1e-3)
    assert after.s[:, 2] == pytest.approx(after.model.com_depth + 0.5)
    assert after.estimate().wire_length == pytest.approx(10.5)
    assert np.allclose(after.P[:, 2, 2], 0.01)
    assert np.all(after.s[:, 4] == 0.0)  # the offset starts again from its prior
    assert worker.operating_points == 1


def test_a_weight_at_the_flange_restarts_the_filter_and_no_older_estimate_is_fed() -> None:
    """The identifier's CoM model lacks a payload: picked up or set down, the filter starts
    again from its prior, and the schedule never takes an estimate of the filter before."""
    svc, _ = _service(compiled=False)
    worker, ctrl = svc.identifier, svc.controller
    assert worker is not None
    from controller.robust import RobustDampingController

    assert isinstance(ctrl, RobustDampingController)
    tg, q = _at_rest(svc)
    period = svc.period
    fed: list[float] = []
    ctrl.identified = lambda t, w, s: fed.append(t) or False  # type: ignore[method-assign]

    def run(cycles: range) -> None:
        for k in cycles:
            worker.offer(k, k * period, q.copy(), np.zeros(12), tg)
            worker.take_pending()
            worker.feed(ctrl)

    run(range(0, 100))
    assert fed and worker.restarts == 0
    before = worker.latest
    ctrl._carried = 1.0  # the arm's disturbance observer reads 1 kg
    worker.feed(ctrl)
    n = len(fed)
    worker.feed(ctrl)  # the estimate of the filter before is not fed again, nor any older one
    assert len(fed) == n and worker.latest is before
    run(range(100, 200))
    assert worker.restarts == 1
    assert worker.latest is not None and worker.latest[2] == 1
    assert 0 < worker.latest[1].samples <= 100  # from its prior: only the samples since then
    ctrl._carried = 0.0  # set down: once more
    run(range(200, 260))
    assert worker.restarts == 2
