"""The robust law's parts: gain validation, observers, internal state, the linearized loop."""

from __future__ import annotations

import numpy as np
import pytest

from controller.errors import GainError
from controller.estimators import AttitudeObserver, BalanceObserver, kalman_gain
from controller.laws import ALL_LAW_NAMES, LAW_NAMES, gain_names, make_law
from controller.robust import ROBUST_GAIN_NAMES, RobustDampingController, RobustLaw
from controller.robust_tuning import PlantCase, UncertaintySet, analyse_loop, analyse_over
from hil.config import DEFAULT_LAW_GAINS, config_from_mapping
from hil.factory import build_controller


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
    assert law.gains()["D_c"] == [70.0, 25.0]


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
    z = np.arange(18, dtype=float) * 1e-3
    ctrl.set_state_vector(z)
    np.testing.assert_array_equal(ctrl.state_vector(), z)
    q = np.zeros(12)
    ctrl.update(0.0, 0.005, q, np.zeros(12))
    ctrl.update(0.005, 0.005, q, np.zeros(12))
    assert ctrl.restarts == 0
    ctrl.update(1.0, 0.005, q, np.zeros(12))  # a 1 s gap: the observer restarts
    assert ctrl.restarts == 1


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
    assert min(rates.values()) > 0.002, rates  # 0.0035 1/s worst (combined-) when written
    assert report.worst_jitter < 0.01  # < 1 cm of mass RMS per mrad of IMU noise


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
