"""The balancing mass position q_m*."""

from __future__ import annotations

import numpy as np
import pytest

from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position, equilibrium_state
from controller.errors import EquilibriumError
from description.params import SystemParams
from tests.conftest import PAPER_QR_DES


def test_paper_posture_balances_near_043_per_axis(dynamics: PlatformDynamics) -> None:
    qm = balancing_mass_position(dynamics, PAPER_QR_DES)
    # The paper's arm gives [-0.430813, 0.434241]; our LWR-like arm the same signs and size.
    assert qm[0] == pytest.approx(-0.427, abs=0.01)
    assert qm[1] == pytest.approx(0.427, abs=0.01)
    g = dynamics.gravity(equilibrium_state(qm, PAPER_QR_DES))
    np.testing.assert_allclose(g[:2], 0.0, atol=1e-9)
    # Balanced means the CoM hangs straight under the suspension point.
    np.testing.assert_allclose(dynamics.com(equilibrium_state(qm, PAPER_QR_DES))[:2], 0, atol=1e-12)


def test_hanging_arm_needs_centred_masses(dynamics: PlatformDynamics) -> None:
    qm = balancing_mass_position(dynamics, np.zeros(7))
    np.testing.assert_allclose(qm, 0.0, atol=1e-9)


def test_yaw_does_not_move_the_balance_point(dynamics: PlatformDynamics) -> None:
    a = balancing_mass_position(dynamics, PAPER_QR_DES, gamma=0.0)
    b = balancing_mass_position(dynamics, PAPER_QR_DES, gamma=1.2)
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_balance_outside_the_rails_is_refused() -> None:
    short = PlatformDynamics(SystemParams(rail_travel=0.3))
    with pytest.raises(EquilibriumError, match=r"outside the rails \(\+-0.3 m\)"):
        balancing_mass_position(short, PAPER_QR_DES)
