"""The collocated PFL: the q and qbar forms give the same u, and u makes y_ddot = y_ddot_ref."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any, cast

import numpy as np
import pytest

from controller.com_coordinates import com_coordinates
from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position, equilibrium_state
from controller.errors import ControllerError, ModelError
from controller.pfl import B, pfl_input, pfl_input_com
from tests.conftest import PAPER_QR_DES, random_states

STATES = random_states(12, seed=7)


@pytest.mark.parametrize("index", range(len(STATES)))
def test_u_in_q_equals_u_in_qbar(index: int, dynamics: PlatformDynamics) -> None:
    q, qdot = STATES[index]
    rng = np.random.default_rng(index)
    y_ddot_ref = rng.normal(scale=2.0, size=10)
    terms = dynamics.compute(q, qdot)
    u_q = pfl_input(terms, y_ddot_ref)
    u_qbar = pfl_input_com(com_coordinates(terms, qdot), y_ddot_ref)
    # Forces reach ~1e2 N; the two forms agree to 1e-7 of that.
    np.testing.assert_allclose(u_q, u_qbar, rtol=0, atol=1e-5)
    assert np.max(np.abs(u_q)) > 1.0  # a non-trivial command was compared


@pytest.mark.parametrize("index", range(4))
def test_pfl_input_produces_the_reference_acceleration(
    index: int, dynamics: PlatformDynamics
) -> None:
    q, qdot = STATES[index]
    y_ddot_ref = np.linspace(-1.0, 1.0, 10)
    terms = dynamics.compute(q, qdot)
    u = pfl_input(terms, y_ddot_ref)
    qddot = dynamics.forward_dynamics(q, qdot, B @ u)
    np.testing.assert_allclose(qddot[2:], y_ddot_ref, atol=1e-8)


def test_com_coordinates_transform(dynamics: PlatformDynamics) -> None:
    q, qdot = STATES[0]
    terms = dynamics.compute(q, qdot)
    com = com_coordinates(terms, qdot)
    np.testing.assert_allclose(com.T @ com.T_inv, np.eye(12), atol=1e-12)
    np.testing.assert_allclose(com.qbar_dot[:2], terms.xc_dot, atol=1e-12)
    np.testing.assert_allclose(com.qbar_dot[2:], qdot[2:], atol=0)
    # M-bar is symmetric positive definite and its x_c block is the total mass (~45 kg).
    np.testing.assert_allclose(com.M_bar, com.M_bar.T, atol=1e-8)
    assert np.all(np.linalg.eigvalsh(com.M_bar) > 0)
    # u does not reach the CoM: the first two rows of T^-T B vanish (paper, section 3).
    np.testing.assert_allclose((com.T_inv.T @ B)[:2], 0.0, atol=1e-12)


def test_mbar_blocks_at_the_paper_equilibrium(dynamics: PlatformDynamics) -> None:
    qm_star = balancing_mass_position(dynamics, PAPER_QR_DES)
    q = equilibrium_state(qm_star, PAPER_QR_DES)
    terms = dynamics.compute(q, np.zeros(12))
    com = com_coordinates(terms, np.zeros(12))
    np.testing.assert_allclose(np.diag(com.M_cc), 45.0, atol=0.5)
    # The x_c - q_m coupling is small, well under 1 kg against ~45 kg for the x_c block: why the
    # proposed law needs D_c, K_c >> D_m, K_m.
    assert np.max(np.abs(com.M_cm)) < 1.0
    assert np.max(np.abs(com.M_cm)) > 0.05
    # Gravity on x_c vanishes at x_c = 0 ...
    np.testing.assert_allclose(terms.xc, 0.0, atol=1e-12)
    np.testing.assert_allclose(com.g_bar[:2], 0.0, atol=1e-9)


def test_gravity_on_xc_vanishes_whenever_xc_is_zero(dynamics: PlatformDynamics) -> None:
    # ... also with the masses off balance and the platform tilted so that x_c = 0 again.
    qm = np.array([0.3, -0.2])
    q = equilibrium_state(qm, PAPER_QR_DES)
    for _ in range(20):  # Newton on phi for x_c(phi) = 0
        terms = dynamics.compute(q, np.zeros(12))
        q[:2] -= np.linalg.solve(terms.Jc[:, :2], terms.xc)
    terms = dynamics.compute(q, np.zeros(12))
    com = com_coordinates(terms, np.zeros(12))
    assert np.max(np.abs(q[:2])) > 1e-3  # tilted, not level
    np.testing.assert_allclose(com.g_bar[:2], 0.0, atol=1e-8)
    assert np.max(np.abs(terms.g[:2])) < 1e-6  # and the joint gravity on phi too


def test_singular_com_jacobian_is_reported(dynamics: PlatformDynamics) -> None:
    q = np.zeros(12)
    q[1] = np.pi / 2  # platform pitched 90 deg: x_c no longer depends on roll
    terms = dynamics.compute(q, np.zeros(12))
    with pytest.raises(ModelError, match="singular"):
        com_coordinates(terms, np.zeros(12))


def test_singular_pfl_solve_is_a_controller_error(dynamics: PlatformDynamics) -> None:
    # A LinAlgError would escape the daemon's `except ControllerError` and end it.
    q, qdot = STATES[0]
    terms = dynamics.compute(q, qdot)
    M = terms.M.copy()
    M[:2, :2] = 0.0  # a singular roll-pitch block
    singular = cast(Any, SimpleNamespace(M=M, nle=terms.nle.copy()))
    with pytest.raises(ControllerError, match="singular"):
        pfl_input(singular, np.zeros(10))
    com = cast(
        Any,
        SimpleNamespace(
            T_inv=np.eye(12),
            M_bar=np.zeros((12, 12)),
            C_bar_qbar_dot=np.zeros(12),
            g_bar=np.zeros(12),
            Tdot_qdot=np.zeros(12),
        ),
    )
    with pytest.raises(ControllerError, match="singular") as info:
        pfl_input_com(com, np.zeros(10))
    assert isinstance(info.value, ModelError)
    assert not isinstance(info.value, np.linalg.LinAlgError)
