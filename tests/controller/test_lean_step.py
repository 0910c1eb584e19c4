"""The lean step gives the textbook formulas' numbers: PFL, the CoM block, the rail guard, the
robust law's step in its matrix form, and the dynamics helpers leave the loop's terms alone."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from controller.com_coordinates import com_coordinates
from controller.dynamics import PlatformDynamics
from controller.equilibrium import equilibrium_state
from controller.errors import ModelError
from controller.estimators import yaw_rotation
from controller.pfl import pfl_input
from controller.rail_guard import RailGuard
from controller.robust import RobustDampingController
from description.names import ACTUATED, PHI, QM, QR, YAW
from hil.config import Config
from hil.factory import build_controller
from tests.conftest import random_states

Vector = NDArray[np.float64]

STATES = random_states(10, seed=23)


@pytest.mark.parametrize("index", range(len(STATES)))
def test_schur_pfl_and_com_block_equal_the_full_matrix_forms(
    index: int, dynamics: PlatformDynamics
) -> None:
    q, qdot = STATES[index]
    y_ddot_ref = np.random.default_rng(index).normal(scale=2.0, size=10)
    terms = dynamics.compute(q, qdot)
    M_inv = np.linalg.inv(terms.M)
    u_full = np.linalg.solve(M_inv[ACTUATED, ACTUATED], M_inv[ACTUATED] @ terms.nle + y_ddot_ref)
    np.testing.assert_allclose(pfl_input(terms, y_ddot_ref), u_full, rtol=0, atol=1e-9)
    com = com_coordinates(terms, qdot)
    np.testing.assert_allclose(com.M_cm, com.M_bar[:2, 3:5], rtol=0, atol=1e-12)
    # the lazily read C and g belong to this state
    np.testing.assert_allclose(terms.C @ qdot + terms.g, terms.nle, atol=1e-9)


def test_com_coordinates_refuse_overwritten_terms(dynamics: PlatformDynamics) -> None:
    (q, qdot), (q2, qdot2) = STATES[:2]
    com = com_coordinates(dynamics.compute(q, qdot), qdot)
    dynamics.compute(q2, qdot2)
    with pytest.raises(ModelError, match="overwritten"):
        _ = com.M_bar


def test_rail_guard_equals_its_vector_formula() -> None:
    guard = RailGuard(travel=0.8, margin=0.05, brake=1.0, tau=0.2)
    rng = np.random.default_rng(3)
    engaged = 0
    for _ in range(500):
        qm, v, a = rng.uniform(-0.85, 0.85, 2), rng.normal(scale=1.0, size=2), rng.normal(size=2)
        soft = guard.travel - guard.margin
        d_up, d_lo = soft - qm, qm + soft
        v_up = np.sign(d_up) * np.sqrt(2.0 * guard.brake * np.abs(d_up))
        v_lo = np.sign(d_lo) * np.sqrt(2.0 * guard.brake * np.abs(d_lo))
        want = np.minimum(np.maximum(a, (-v_lo - v) / guard.tau), (v_up - v) / guard.tau)
        got, limited = guard.limit(qm, v, a)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(limited, want != a)
        engaged += int(limited.any())
    assert 0 < engaged < 500


def test_helpers_do_not_overwrite_the_terms_of_the_last_compute(
    dynamics: PlatformDynamics,
) -> None:
    (q, qdot), (q2, _) = STATES[:2]
    terms = dynamics.compute(q, qdot)
    M, nle, xc = terms.M.copy(), terms.nle.copy(), terms.xc.copy()
    dynamics.mass_matrix(q2)
    dynamics.gravity(q2)
    dynamics.com_jacobian(q2)
    np.testing.assert_array_equal(terms.M, M)
    np.testing.assert_array_equal(terms.nle, nle)
    np.testing.assert_array_equal(terms.xc, xc)
    # the lazily read terms are those of (q, qdot), not of the helpers' q2
    np.testing.assert_allclose(terms.g, dynamics.gravity(q), atol=1e-12)
    np.testing.assert_allclose(terms.C @ qdot + terms.g, nle, atol=1e-9)


@pytest.mark.parametrize("index", range(4))
def test_solve_mass_equals_the_dense_solve(index: int, dynamics: PlatformDynamics) -> None:
    q, qdot = STATES[index]
    terms = dynamics.compute(q, qdot)
    rhs = np.random.default_rng(index).normal(scale=50.0, size=12)
    want = np.linalg.solve(terms.M, rhs)
    np.testing.assert_allclose(dynamics.solve_mass(rhs), want, rtol=1e-10, atol=1e-12)


def _robust_reference(ctrl: RobustDampingController, q: Vector, qdot: Vector) -> Vector:
    """The robust law's u in its matrix form (the formulas of the module docstring)."""
    law, obs, g = ctrl.robust, ctrl.attitude, ctrl.gains
    if not obs.started:
        obs.start(q[PHI], qdot[PHI])
    qe, ve = q.copy(), qdot.copy()
    qe[PHI], ve[PHI] = obs.s[0], obs.s[1]
    terms = ctrl.dynamics.compute(qe, ve)
    R = yaw_rotation(float(qe[YAW]))
    b_world = R @ ctrl.balance.b
    xc_corr = terms.xc - b_world
    terms.nle[PHI] -= ctrl._K_g @ b_world
    qm_star = ctrl.targets.qm_star + ctrl._G @ ctrl.balance.b
    lo, hi = -ctrl._soft - qm_star, ctrl._soft - qm_star
    e = qe[QM] - qm_star
    M_cm = com_coordinates(terms, ve).M_bar[:2, 3:5]
    amp = np.max(np.hypot(R.T @ xc_corr, (R.T @ terms.xc_dot) / ctrl._omega_p))
    lim = law.accel_limit
    if amp > (law.swing_exit if ctrl._swing else law.swing_enter):
        mid, half = 0.5 * (hi + lo), 0.5 * (hi - lo)
        push = np.tanh(np.sign(np.diag(M_cm)) * (R.T @ terms.xc_dot) / law.swing_speed)
        w = law.swing_omega
        qm_ref = np.clip(w * w * (mid - half * push - e) - 2.0 * w * ve[QM], -lim, lim)
    else:
        demand = np.linalg.solve(law.K_m, M_cm.T @ (law.D_c @ terms.xc_dot + law.K_c @ xc_corr))
        if law.deadband > 0:
            demand *= min(max(amp / law.deadband - 1.0, 0.0), 1.0)
        e_d = np.clip(demand, lo, hi)
        qm_ref = np.clip(law.D @ (law.K_m @ (e_d - e) - law.D_m @ ve[QM]), -lim, lim)
    target = ctrl._out_target()
    ref = np.empty(10)
    ref[0] = -g.D_gamma * ve[YAW] - g.K_gamma * (qe[YAW] - target[0])
    assert ctrl.rail_guard is not None
    ref[1:3] = ctrl.rail_guard.limit(qe[QM], ve[QM], qm_ref)[0]
    ref[3:] = -g.D_r * ve[QR] - g.K_r * (qe[QR] - target[1:])
    M_inv = np.linalg.inv(terms.M)
    u = np.linalg.solve(M_inv[ACTUATED, ACTUATED], M_inv[ACTUATED] @ terms.nle + ref)
    int_lim = ctrl._int_torque_limit
    u += np.clip(-ctrl._lam_out * ctrl._K_i * ctrl.integral, -int_lim, int_lim)
    return np.asarray(np.clip(u, -ctrl.limits, ctrl.limits))


@pytest.mark.parametrize("swing", [False, True])
def test_robust_step_equals_its_matrix_form(swing: bool) -> None:
    ctrl = build_controller(Config(), law="robust")
    assert isinstance(ctrl, RobustDampingController)
    rng = np.random.default_rng(5 + swing)
    cut = over = in_mode = banded = 0
    for k, (q, qdot) in enumerate(random_states(40, seed=31 + swing)):
        if swing:
            q[QM] = rng.uniform(-0.8, 0.8, 2)  # some near the end stops: the guard acts
        else:  # near the balance, swinging fast enough for the stroke to cut the demand
            tg = ctrl.targets
            q = equilibrium_state(tg.qm_star, tg.qr_des, tg.gamma_des)
            q += rng.normal(scale=1e-5, size=12)
            qdot = rng.normal(scale=(2e-3, 1.5e-4)[k % 2], size=12)  # odd k: in the deadband
        # attitude estimate (near the measurement), CoM error and integrals off zero
        off = 0.02 if swing else 1e-5
        z = np.concatenate([rng.normal(scale=off, size=8), rng.normal(scale=20.0, size=10)])
        z[[0, 1, 3, 4]] += [q[0], qdot[0], q[1], qdot[1]]
        ctrl.set_state_vector(z)
        ctrl._swing = swing
        want = _robust_reference(ctrl, q, qdot)
        out, dz = ctrl.evaluate(q, qdot)
        np.testing.assert_allclose(out.u, want, rtol=0, atol=1e-9, err_msg=f"state {k}")
        assert dz.shape == (18,) and np.isfinite(dz).all()
        in_mode += ctrl._last_swing == swing
        xy = ctrl._last_xc_yaw
        amp = np.max(np.hypot(xy, ctrl.dynamics.terms.xc_dot / ctrl._omega_p))
        banded += bool(ctrl.robust.deadband < amp < 2 * ctrl.robust.deadband)
        cut += ctrl._last_cut
        over += ctrl._last_over
    assert in_mode >= 30  # most states in the mode under test
    assert over > 0  # the integral clamp was exercised
    if not swing:
        assert cut > 0 and banded > 0  # and the stroke, and the deadband's ramp
