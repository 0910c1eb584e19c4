"""`controller.identification`: the online estimate of wire length, mass share and CoM offset.

On the paper's scenario (the arm's move from rest excites the swing) run offline by
`hil.desk.simulate.run_closed_loop` with the robust law, the plant's wire 10 % longer or shorter
than the model's and a noisy IMU (1 mrad, 2 mrad/s), the estimator fed what the controller read.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import sys
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from numpy.typing import NDArray

from controller import identification
from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position, equilibrium_state
from controller.errors import GainError
from controller.identification import OnlineIdentifier, PendulumModel, other_com
from description.params import SystemParams
from description.state_log import Q_COLUMNS, QDOT_COLUMNS
from hil.config import Config, config_from_mapping
from hil.desk.identify import IdentifyRun, identify_log
from hil.desk.simulate import ClosedLoopRun, Scenario, run_closed_loop

PAPER_QR = (math.pi / 4, math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0)
NOISY = {"imu_noise_rad": 1e-3, "imu_rate_noise_rad_s": 2e-3}
#: The plant's true mass share (10 kg of 45.002 kg), whatever the wire.
TRUE_SHARE = 10.0 / 45.002


def _config(wire: float) -> Config:
    """The robust law, the noisy IMU and a plant on a wire of `wire` m (the model's is 10 m)."""
    return config_from_mapping(
        {"controller": {"law": "robust"}, "plant": NOISY, "model": {"plant": {"wire_length": wire}}}
    )


def _run(wire: float, duration: float = 60.0) -> tuple[ClosedLoopRun, IdentifyRun]:
    cfg = _config(wire)
    run = run_closed_loop(cfg, "robust", Scenario(duration, 0.0, PAPER_QR))
    ident = identify_log(run.log, cfg.model, measured=run.measured, checkpoints=(30.0, 60.0))
    return run, ident


@pytest.fixture(scope="module", params=[11.0, 9.0], ids=["wire+10%", "wire-10%"])
def flight(request: pytest.FixtureRequest) -> tuple[float, ClosedLoopRun, IdentifyRun]:
    run, ident = _run(request.param)
    return request.param, run, ident


@pytest.fixture(scope="module")
def model() -> PendulumModel:
    dyn = PlatformDynamics(SystemParams())
    qr = np.array(PAPER_QR)
    return PendulumModel.from_dynamics(dyn, equilibrium_state(balancing_mass_position(dyn, qr), qr))


def test_the_model_pendulum(model: PendulumModel) -> None:
    # CoM 10.022 m below the pivot, equivalent length 16.6 mm more, S = 10 / 45.002
    assert model.com_depth == pytest.approx([10.0221, 10.0221], abs=1e-3)
    assert model.inertia_depth == pytest.approx([0.0166, 0.0166], abs=1e-3)
    assert model.mass_share == pytest.approx([TRUE_SHARE] * 2, rel=1e-3)
    assert model.coupling == pytest.approx([0.0036, 0.0069], abs=3e-4)


def test_sign_convention_on_the_truth_log(flight: tuple[float, ClosedLoopRun, IdentifyRun]) -> None:
    # x_c = L_c p + S q_m + w with p = (-beta, alpha): the plant's own CoM against its tilt
    wire, run, _ = flight
    log = run.log
    dyn = PlatformDynamics(SystemParams(wire_length=wire))
    q, qd = log.stack(Q_COLUMNS), log.stack(QDOT_COLUMNS)
    w = np.array([other_com(dyn, q[k], qd[k], np.zeros(2))[0] for k in range(0, len(q), 10)])
    rest = log.stack(["xc", "yc"])[::10] - w
    p = np.column_stack([-log["beta"], log["alpha"]])[::10]
    for ax, qm in enumerate(("qm_x", "qm_y")):
        X = np.column_stack([p[:, ax], log[qm][::10]])
        (depth, share), *_ = np.linalg.lstsq(X, rest[:, ax], rcond=None)
        assert depth == pytest.approx(wire + 0.022, rel=0.1)  # sign and size (8.4 m of 9.0 seen)
        assert share == pytest.approx(TRUE_SHARE, rel=0.05)


def test_wire_length_within_the_bound_with_an_honest_sigma(
    flight: tuple[float, ClosedLoopRun, IdentifyRun],
) -> None:
    wire, _, ident = flight
    # the law settles the platform by about 20 s: the swing that excites the estimator is then
    # gone and the estimate holds (10.70 +- 0.20 m for 11 m, 8.80 +- 0.15 m for 9 m, at 30 s as
    # at 60 s)
    for at, bound in ((30.0, 0.04), (60.0, 0.04)):
        est = ident.checkpoints[at]
        err = est.wire_length - wire
        assert abs(err) < bound * wire, (at, est.wire_length)
        assert abs(err) < 3.0 * est.wire_length_sigma, (at, err, est.wire_length_sigma)
        assert est.wire_length_sigma < 0.03 * wire  # it learnt: the prior is 1 m per axis


def test_mass_share_within_the_bound(flight: tuple[float, ClosedLoopRun, IdentifyRun]) -> None:
    _, _, ident = flight
    for at in (30.0, 60.0):
        est = ident.checkpoints[at]
        err = est.mass_share - TRUE_SHARE
        assert np.all(np.abs(err) < 0.04 * TRUE_SHARE), (at, est.mass_share)
        assert np.all(np.abs(err) < 3.0 * est.mass_share_sigma), (at, err, est.mass_share_sigma)
        assert est.masses == pytest.approx([10.0, 10.0], abs=0.5)
    assert np.all(np.abs(ident.estimate.offset) < 1e-3)  # the model's CoM is right but the wire


def test_at_rest_nothing_moves_and_nothing_winds_up(model: PendulumModel) -> None:
    # 60 s of a still platform: a constant tilt, the masses still, IMU noise only
    ident = OnlineIdentifier(model, 0.005)
    before = ident.estimate()
    rng = np.random.default_rng(3)
    tilt = np.array([2e-4, -1e-4])  # the CoM offset (rest -> c): p = (-beta, alpha) L_c
    zero = np.zeros(2)
    for _ in range(12_000):
        ident.update(
            tilt + rng.normal(0.0, 1e-3, 2), rng.normal(0.0, 2e-3, 2), zero, zero, zero, zero, zero
        )
    after = ident.estimate()
    assert after.excited == 0 and after.samples == 12_000
    assert after.com_depth == pytest.approx(before.com_depth, abs=0.01)
    assert after.mass_share == pytest.approx(before.mass_share, abs=1e-4)
    assert np.all(after.com_depth_sigma <= before.com_depth_sigma * 1.0001)
    assert np.all(after.mass_share_sigma <= before.mass_share_sigma * 1.0001)
    # the rest's information on c: -c / L_c is the measured tilt, c = (-(-1e-4), -2e-4) L_c
    expected_c = -np.array([-tilt[1], tilt[0]]) * model.com_depth
    assert np.all(np.abs(after.offset - expected_c) < 3.0 * after.offset_sigma)
    assert np.all(after.offset_sigma < 5e-4)  # from 50 mm of prior to under 0.5 mm


def test_other_com_is_the_arm_and_yaw_part() -> None:
    dyn = PlatformDynamics(SystemParams())
    qr = np.array(PAPER_QR)
    qm = balancing_mass_position(dyn, qr)
    q = equilibrium_state(qm, qr)
    w, w_dot = other_com(dyn, q, np.zeros(12), qm)
    assert np.abs(w).max() < 1e-9 and np.abs(w_dot).max() == 0.0  # balanced: no offset
    q2 = q.copy()
    q2[0], q2[3] = 0.01, 0.2  # tilt and masses do not count
    qd = np.zeros(12)
    qd[5] = 0.1  # joint 1 at 0.1 rad/s turns the outstretched arm
    w2, w2_dot = other_com(dyn, q2, qd, qm)
    assert np.abs(w2).max() < 1e-9 and np.abs(w2_dot).max() > 1e-3


@pytest.mark.parametrize(
    "kw", [{"attitude_noise": 0.0}, {"forgetting_time": -1.0}, {"delay_samples": -1}]
)
def test_bad_figures_are_refused(model: PendulumModel, kw: dict[str, float]) -> None:
    with pytest.raises(GainError):
        OnlineIdentifier(model, 0.005, **kw)  # type: ignore[arg-type]


def test_the_delay_holds_the_encoders_back(model: PendulumModel) -> None:
    ident = OnlineIdentifier(model, 0.005, delay_samples=3)
    z = np.zeros(2)
    for _ in range(3):
        ident.update(z, z, z, z, z)
    assert ident.estimate().samples == 0
    ident.update(z, z, z, z, z)
    assert ident.estimate().samples == 1


#: What `hil identify` fed the identifier on a recorded flight (`recorded_inputs`); regenerate
#: with ``.venv/bin/python -m tests.controller.test_identification`` (it says what it wrote).
RECORDED = Path(__file__).with_name("data") / "identification_inputs.npz"


def recorded_inputs() -> NDArray[np.float32]:
    """The update arguments, one row per call, of `identify_log` on 6 s of the paper's scenario.

    Wire +10 %, the noisy IMU: the first samples at rest (not excited), then the arm's move.
    Each row is ``phi, phi_dot, e, e_dot, e_ddot, w, w_dot`` (2 each), single precision as an
    IMU and the encoders give them.
    """
    cfg = _config(11.0)
    run = run_closed_loop(cfg, "robust", Scenario(10.0, 0.0, PAPER_QR))  # identify's least
    rows: list[NDArray[np.float64]] = []
    update = OnlineIdentifier.update

    def recording(self: OnlineIdentifier, *args: NDArray[np.float64]) -> None:
        rows.append(np.concatenate(args))
        update(self, *args)

    with mock.patch.object(OnlineIdentifier, "update", recording):
        identify_log(run.log, cfg.model, measured=run.measured)
    return np.array(rows[:1200], dtype=np.float32)


def test_the_compiled_step_is_the_plain_one(model: PendulumModel) -> None:
    # numba's compiled filter step against the same function in numpy, on a recorded flight
    pytest.importorskip("numba")
    inputs = np.load(RECORDED)["inputs"].astype(np.float64)
    fast = OnlineIdentifier(model, 0.005, delay_samples=2)
    plain = OnlineIdentifier(model, 0.005, delay_samples=2, compiled=False)
    assert fast.compiled and not plain.compiled
    for k, row in enumerate(inputs):
        args = np.split(row, 7)
        fast.update(*args)
        plain.update(*args)
        if k % 100 == 99 or k == len(inputs) - 1:
            got, want = dataclasses.asdict(fast.estimate()), dataclasses.asdict(plain.estimate())
            for name, value in want.items():
                assert got[name] == pytest.approx(value, rel=1e-9, abs=1e-15), (k, name)
    done = plain.estimate()
    assert 0 < done.excited < done.samples  # both branches: held (at rest) and excited


def test_without_numba_the_plain_step_with_one_log_line(
    model: PendulumModel, caplog: pytest.LogCaptureFixture
) -> None:
    identification._step_function.cache_clear()
    try:
        with mock.patch.dict(sys.modules, {"numba": None}), caplog.at_level(logging.WARNING):
            first = OnlineIdentifier(model, 0.005)
            second = OnlineIdentifier(model, 0.005)
    finally:
        identification._step_function.cache_clear()
    assert not first.compiled and not second.compiled
    lines = [r.getMessage() for r in caplog.records if r.name == "controller.identification"]
    assert len(lines) == 1 and "numba" in lines[0], lines


if __name__ == "__main__":
    RECORDED.parent.mkdir(exist_ok=True)
    np.savez_compressed(RECORDED, inputs=recorded_inputs())
    print(f"wrote {RECORDED}")
