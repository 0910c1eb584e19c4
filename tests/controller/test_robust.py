"""The robust law's parts: gain validation, observers, internal state, the linearized loop."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from controller.equilibrium import equilibrium_state
from controller.errors import GainError
from controller.estimators import AttitudeObserver, BalanceObserver, kalman_gain
from controller.gains import ALL_LAW_NAMES, LAW_NAMES
from controller.registry import gain_names, make_law
from controller.robust import ROBUST_GAIN_NAMES, RobustDampingController, RobustLaw
from controller.robust_tuning import PlantCase, UncertaintySet, analyse_loop, analyse_over
from description.names import PHI, QM
from hil.config import DEFAULT_LAW_GAINS, config_from_mapping
from hil.daemon.factory import build_controller
from tests.conftest import random_states

#: The robust law's internal state's size (`RobustDampingController.state_vector`).
NZ = 35


def robust_gains(**changes: object) -> dict[str, object]:
    g: dict[str, object] = dict(DEFAULT_LAW_GAINS["robust"])
    g.update(changes)
    return g


def test_robust_is_a_fifth_law_beside_the_paper_four() -> None:
    assert LAW_NAMES == ("pfl", "com-only", "pfl-pd", "proposed")
    assert (*LAW_NAMES, "robust") == ALL_LAW_NAMES
    assert gain_names("robust") == ROBUST_GAIN_NAMES
    law = make_law("robust", robust_gains())
    assert isinstance(law, RobustLaw)
    assert law.gains()["D_c"] == [46.0, 23.0]


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"tau_b": 0.0}, r"gains.robust.tau_b must be in \(0, 10000\] s, got 0"),
        ({"integral_ratio": 1.5}, r"gains.robust.integral_ratio must be in \(0, 0.99\]"),
        ({"est_attitude_noise": "x"}, r"gains.robust.est_attitude_noise must be a number"),
        ({"D_c": [1.0, 2.0, 3.0]}, r"gains.robust.D_c must be a number or a list of 2"),
        ({"K_x": 1.0}, r"gains.robust.K_x: not a gain of law 'robust'"),
    ],
)
def test_bad_robust_gains_name_the_field(changes: dict[str, object], message: str) -> None:
    with pytest.raises(GainError, match=message):
        make_law("robust", robust_gains(**changes), where="gains.robust")


def test_missing_robust_gain_is_named() -> None:
    g = robust_gains()
    del g["accel_limit"]
    with pytest.raises(GainError, match=r"gains.robust.accel_limit: missing"):
        make_law("robust", g, where="gains.robust")


def test_attitude_observer_has_no_offset_under_a_constant_model_error() -> None:
    # a pendulum (1 rad/s) with a constant push of 0.01 rad/s^2 that the model does not know:
    # the disturbance state takes it, and the estimate ends on the measurement, not beside it
    L = kalman_gain(1e-3, 1e-3, 0.005, 0.01, 0.01)
    obs = AttitudeObserver.with_gain(L)
    phi, rate = np.array([0.02, -0.01]), np.zeros(2)
    obs.start(phi, rate)
    dt, push = 0.005, np.array([0.01, -0.02])
    for _ in range(int(120 / dt)):
        obs.step(dt, phi, rate, -obs.s[0])  # the model: phi_ddot = -phi
        rate = rate + (push - phi) * dt
        phi = phi + rate * dt
    np.testing.assert_allclose(obs.s[2], push, rtol=0.02)
    np.testing.assert_allclose(obs.s[0], phi, atol=1e-4)  # a lag on a 20 mrad swing


def test_attitude_observer_cuts_white_attitude_noise() -> None:
    L = kalman_gain(1e-3, 1e-3, 0.005, 0.01, 0.01)
    obs = AttitudeObserver.with_gain(L)
    obs.start(np.zeros(2), np.zeros(2))
    rng = np.random.default_rng(3)
    est = []
    for _ in range(4000):
        obs.step(0.005, rng.normal(0, 1e-3, 2), np.zeros(2), np.zeros(2))
        est.append(obs.s[0].copy())
    rms = float(np.sqrt(np.mean(np.square(est[1000:]))))
    assert rms < 0.3e-3  # from 1 mrad of raw noise


def test_balance_observer_converges_and_counts_its_clamp() -> None:
    b = BalanceObserver.create(tau=2.0, limit=0.1)
    for _ in range(4000):  # 10 time constants
        b.step(0.005, np.array([0.02, -0.01]))
    np.testing.assert_allclose(b.b, [0.02, -0.01], rtol=1e-3)
    assert b.clamped == 0
    for _ in range(2000):
        b.step(0.005, np.array([0.5, 0.0]))
    assert b.b[0] == pytest.approx(0.1) and b.clamped > 0


def test_state_vector_round_trip_and_restart_after_a_gap() -> None:
    cfg = config_from_mapping({"controller": {"law": "robust"}})
    ctrl = build_controller(cfg)
    assert isinstance(ctrl, RobustDampingController)
    z = np.arange(NZ, dtype=float) * 1e-3
    ctrl.set_state_vector(z)
    np.testing.assert_array_equal(ctrl.state_vector(), z)
    q = np.zeros(12)
    ctrl.update(0.0, 0.005, q, np.zeros(12))
    ctrl.update(0.005, 0.005, q, np.zeros(12))
    assert ctrl.restarts == 0
    ctrl.update(1.0, 0.005, q, np.zeros(12))  # a 1 s gap: the observer restarts
    assert ctrl.restarts == 1


def _damping_after_one_step(amplitude: float, floor: float) -> bool:
    """Whether the deadband's coupling term still acts after one step at rest, having acted,
    with the switches' swing estimate at `amplitude` [m] and its noise `floor` [m] (1 sigma,
    in the plane)."""
    ctrl = build_controller(config_from_mapping({"controller": {"law": "robust"}}))
    assert isinstance(ctrl, RobustDampingController)
    tg = ctrl.targets
    q = equilibrium_state(tg.qm_star, tg.qr_des, tg.gamma_des)
    gate = ctrl.swing_gate
    ctrl.update(0.0, 0.005, q, np.zeros(12))
    # per axis floor / sqrt(2): `floor` in the plane
    gate.noise = np.full(2, (floor / math.sqrt(2)) ** 2 / (gate.k * ctrl.sample_period))
    gate.h[:] = [[amplitude, 0.0], [0.0, 0.0]]
    ctrl._damping = True
    ctrl.update(0.005, 0.005, q, np.zeros(12))
    return bool(ctrl.diagnostics().damping)


def test_the_deadband_leaves_a_band_as_wide_as_the_estimate_s_noise() -> None:
    """Entry 3 mm, exit 2.5 mm; with a noisy estimate (0.34 mm, a 2.8 mrad/s gyro) the exit
    moves down to 3 mm less 4 sigmas, 1.64 mm, so that the noise alone does not take a swing
    left just under the exit back over the entry."""
    assert not _damping_after_one_step(0.0024, floor=1e-5)  # quiet: left alone under 2.5 mm
    assert _damping_after_one_step(0.0024, floor=3.4e-4)  # noisy: damped on ...
    assert _damping_after_one_step(0.0017, floor=3.4e-4)
    assert not _damping_after_one_step(0.0015, floor=3.4e-4)  # ... to 1.64 mm
    # never under 4 sigmas of the noise itself (0.6 mm: entry 3 mm, exit 2.4 mm)
    assert _damping_after_one_step(0.0025, floor=6e-4)
    assert not _damping_after_one_step(0.0023, floor=6e-4)


def test_linearized_loop_is_stable_on_every_plant_of_the_box() -> None:
    """Stability over lengths/masses +-10 %, rails and mount +-1 cm, latency up to 20 ms."""
    cfg = config_from_mapping({"controller": {"law": "robust"}})
    ctrl = build_controller(cfg)
    cases = UncertaintySet().corners(ctrl.dynamics.params)
    assert len(cases) == 20

    def build(gains: object) -> RobustDampingController:
        del gains
        return build_controller(cfg)  # type: ignore[return-value]

    report = analyse_over(build, cfg.law_gains["robust"], cases)
    rates = {a.case.name: a.rate for a in report.analyses}
    assert min(rates.values()) > 0.004, rates  # 0.0068 1/s worst (combined-)
    assert report.worst_jitter < 0.01  # < 1 cm of mass RMS per mrad of IMU noise: 4.6 mm


def test_the_paper_law_is_not_stable_over_the_box() -> None:
    """What the robust law is for: the proposed law goes unstable with a 10 % shorter wire."""
    cfg = config_from_mapping({"controller": {"law": "proposed"}})
    ctrl = build_controller(cfg)
    short = UncertaintySet().corners(ctrl.dynamics.params)[2]
    assert short.name == "wire_length-10%"
    assert analyse_loop(ctrl, short).rate < 0


def test_robust_equilibrium_is_level_with_the_masses_at_the_true_balance_point() -> None:
    from msgspec.structs import replace

    from controller.dynamics import PlatformDynamics
    from controller.equilibrium import balancing_mass_position

    cfg = config_from_mapping({"controller": {"law": "robust"}})
    ctrl = build_controller(cfg)
    p = ctrl.dynamics.params
    heavy = replace(p, arm_link_masses=tuple(m * 1.05 for m in p.arm_link_masses))
    a = analyse_loop(ctrl, PlantCase("arm+5%", heavy))
    q = a.x_eq[:12]
    true_qm = balancing_mass_position(PlatformDynamics(heavy), ctrl.targets.qr_des)
    assert np.max(np.abs(q[:2])) < 1e-9  # level (the IMU is exact here)
    np.testing.assert_allclose(q[3:5], true_qm, atol=1e-6)
    assert np.max(np.abs(q[3:5] - ctrl.targets.qm_star)) > 0.015  # the model's q_m* is 21 mm off


#: The robust step's numbers on `recorded_run`'s inputs; regenerate only for an intended change
#: of the law: ``.venv/bin/python -m tests.controller.test_robust`` (it says what it wrote).
RECORDED = Path(__file__).with_name("data") / "robust_step_recorded.npz"
#: The gains the recording was made with: fixed here, so that it pins the step's arithmetic and
#: a retune of the defaults does not change it.
RECORDED_GAINS = {
    "D": 1.0,
    "D_c": [70.0, 25.0],
    "K_c": 10.0,
    "D_m": 1.0,
    "K_m": 0.5,
    "mass_dob_tau": 0.0,
    "swing_speed": 0.004,
}
#: The internal state's size when the numbers were recorded: without the masses' observer,
#: the last two entries of the state (off in `RECORDED_GAINS`, so zero and left out).
RECORDED_NZ = 33


def recorded_run() -> dict[str, NDArray[np.float64]]:
    """Drive a default robust controller through fixed inputs; what it gives, by name.

    ``evaluate``: 80 single evaluations at set internal states, half in the swing mode with the
    masses anywhere on the rails (the rail guard acts), half near the balance (the stroke cuts
    the demand, the deadband's ramp, integrals large enough to be clamped and to saturate the
    command): [u, u_raw, y_ddot_ref, dz/dt] per row. ``update``: 300 updates of a fresh
    controller from integrals large enough to be clamped, on a decaying noisy swing (swing
    mode from a large swing estimate, then the law near the balance), with new targets at
    step 100 (the input shaper), a
    0.5 s gap at step 200 (the observer restarts) and a jolt of the arm at steps 150 and 250
    (the command saturates):
    [u, u_raw, y_ddot_ref] per row; ``final``: its state vector and counters at the end.
    """
    cfg = config_from_mapping(
        {"gains": {"robust": {**DEFAULT_LAW_GAINS["robust"], **RECORDED_GAINS}}}
    )
    ctrl = build_controller(cfg, law="robust")
    assert isinstance(ctrl, RobustDampingController)
    rng = np.random.default_rng(2026)
    tg = ctrl.targets
    q_eq = equilibrium_state(tg.qm_star, tg.qr_des, tg.gamma_des)
    evaluated, guarded_evaluations = [], 0
    for k, (q, qdot) in enumerate(random_states(80, seed=41)):
        swing = k % 2 == 0
        if swing:
            q[QM] = rng.uniform(-0.8, 0.8, 2)
        else:
            q = q_eq + rng.normal(scale=1e-5, size=12)
            qdot = rng.normal(scale=(2e-3, 1.5e-4)[(k // 2) % 2], size=12)
        off = 0.02 if swing else 1e-5
        z = np.concatenate(
            [
                rng.normal(scale=off, size=8),
                rng.normal(scale=40.0, size=10),
                rng.normal(scale=0.1 if swing else 1e-3, size=4),
                rng.normal(scale=0.5, size=7),  # the arm's disturbance observer
                rng.normal(scale=0.02, size=4),  # the weight's balancing-point filter
                np.zeros(NZ - RECORDED_NZ),  # the masses' disturbance observer, off
            ]
        )
        z[[0, 1, 3, 4]] += [q[0], qdot[0], q[1], qdot[1]]
        ctrl.set_state_vector(z)
        ctrl.swing_gate.h[:] = ctrl.swing_estimate.h
        ctrl._swing = swing
        out, dz = ctrl.evaluate(q, qdot)
        guarded_evaluations += bool(ctrl._last_guarded.any())
        evaluated.append(np.concatenate([out.u, out.u_raw, out.y_ddot_ref, dz[:RECORDED_NZ]]))
    ctrl = build_controller(cfg, law="robust")
    assert isinstance(ctrl, RobustDampingController)
    z = np.zeros(NZ)
    z[8:18] = rng.normal(scale=10.0, size=10)
    z[18:22] = [0.025, 0.0, 0.0, 0.0]  # in the swing mode's hysteresis: on, then its exit
    ctrl.set_state_vector(z)
    ctrl.swing_gate.h[0] = [0.0024, 0.0]  # what the switches read: below the exit, then rising
    ctrl._swing = True
    period, t = cfg.period, 0.0
    updated = []
    for k in range(300):
        if k == 100:
            ctrl.set_targets(ctrl.targets_for(tg.qr_des + 0.1, tg.gamma_des + 0.2))
        t += 0.5 if k == 200 else period
        amp = 0.0005 * math.exp(-t / 0.4)
        q, qdot = q_eq.copy(), rng.normal(scale=1e-4, size=12)
        q[PHI] += amp * np.array([math.sin(3.0 * t), math.cos(2.5 * t)])
        qdot[PHI] += amp * np.array([3.0 * math.cos(3.0 * t), -2.5 * math.sin(2.5 * t)])
        q += rng.normal(scale=1e-4, size=12)
        if k in (150, 250):  # a jolt of the arm: the command saturates
            qdot[5:] += 30.0
        out = ctrl.update(t, period, q, qdot)
        updated.append(np.concatenate([out.u, out.u_raw, out.y_ddot_ref]))
    counters = [
        *ctrl.saturation_counts,
        *ctrl.rail_guard_counts,
        ctrl.stroke_limited,
        ctrl.integral_clamped,
        ctrl.swing_steps,
        ctrl.restarts,
        ctrl.balance.clamped,
        guarded_evaluations,
    ]
    return {
        "evaluate": np.array(evaluated),
        "update": np.array(updated),
        "final": np.concatenate(
            [ctrl.state_vector()[:RECORDED_NZ], np.asarray(counters, dtype=float)]
        ),
    }


def test_robust_step_gives_the_recorded_numbers() -> None:
    """The step gives the recorded commands, derivatives and counters (to rounding)."""
    want = np.load(RECORDED)
    got = recorded_run()
    for name in ("evaluate", "update", "final"):
        np.testing.assert_allclose(got[name], want[name], rtol=1e-9, atol=1e-9, err_msg=name)
    # the inputs exercise what they are meant to: every branch and counter of the step
    final = want["final"]
    n = RECORDED_NZ
    saturations, guarded = final[n : n + 10].sum(), final[n + 17]
    clamped, swing, restarts = final[n + 13 : n + 16]
    assert saturations > 0 and guarded > 0 and clamped > 0 and restarts == 1
    assert 0 < swing < 300
    ev = want["evaluate"]
    assert np.any(ev[:, :10] != ev[:, 10:20])  # some evaluations saturate


if __name__ == "__main__":
    RECORDED.parent.mkdir(exist_ok=True)
    run = recorded_run()
    np.savez_compressed(
        RECORDED, evaluate=run["evaluate"], update=run["update"], final=run["final"]
    )
    print(f"wrote {RECORDED}")
