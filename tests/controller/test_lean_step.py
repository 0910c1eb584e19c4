"""The lean step gives the textbook formulas' numbers: PFL, the CoM block, the rail guard, the
and the dynamics helpers leave the loop's terms alone."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from controller.com_coordinates import com_coordinates
from controller.dynamics import PlatformDynamics
from controller.errors import ModelError
from controller.pfl import pfl_input
from controller.rail_guard import RailGuard
from description.names import ACTUATED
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
