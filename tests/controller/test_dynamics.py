"""pinocchio (the controller's model) against MuJoCo (the plant), both from the one MJCF."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from controller.dynamics import PlatformDynamics
from description.params import SystemParams
from sim_bridge.plant import MujocoPlant
from tests.conftest import random_states

STATES = random_states(20, seed=1)


@pytest.fixture(scope="module")
def plant(params: SystemParams) -> MujocoPlant:
    return MujocoPlant(params)


@pytest.mark.parametrize("index", range(len(STATES)))
def test_mass_matrix_bias_and_com_agree_with_mujoco(
    index: int, dynamics: PlatformDynamics, plant: MujocoPlant
) -> None:
    q, qdot = STATES[index]
    plant.reset(q, qdot)
    terms = dynamics.compute(q, qdot)
    # M is about 4.5e3 kg m^2 in roll/pitch: 1e-9 relative is 5e-6 absolute.
    np.testing.assert_allclose(terms.M, plant.mass_matrix(), rtol=0, atol=1e-8)
    np.testing.assert_allclose(terms.nle, plant.bias_forces(), rtol=0, atol=1e-8)
    np.testing.assert_allclose(terms.xc, plant.centre_of_mass()[:2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(dynamics.com(q), plant.centre_of_mass(), rtol=0, atol=1e-12)


def test_coriolis_matrix_reproduces_bias_and_is_passive(dynamics: PlatformDynamics) -> None:
    for q, qdot in STATES[:5]:
        terms = dynamics.compute(q, qdot)
        np.testing.assert_allclose(terms.C @ qdot + terms.g, terms.nle, atol=1e-9)
        h = 1e-6
        Mdot = (dynamics.mass_matrix(q + h * qdot) - dynamics.mass_matrix(q - h * qdot)) / (2 * h)
        skew = Mdot - 2 * terms.C
        np.testing.assert_allclose(skew + skew.T, 0.0, atol=1e-4)


def test_com_jacobian_and_its_drift_match_finite_differences(dynamics: PlatformDynamics) -> None:
    q, qdot = STATES[3]
    terms = dynamics.compute(q, qdot)
    h = 1e-6
    J_fd = np.column_stack(
        [(dynamics.com(q + h * e)[:2] - dynamics.com(q - h * e)[:2]) / (2 * h) for e in np.eye(12)]
    )
    np.testing.assert_allclose(terms.Jc, J_fd, atol=1e-7)
    np.testing.assert_allclose(terms.xc_dot, terms.Jc @ qdot, atol=1e-12)
    Jp = dynamics.com_jacobian(q + h * qdot)[:2]
    Jm = dynamics.com_jacobian(q - h * qdot)[:2]
    np.testing.assert_allclose(terms.Jc_dot_qdot, (Jp - Jm) / (2 * h) @ qdot, atol=1e-7)


def test_model_is_the_described_system(params: SystemParams, dynamics: PlatformDynamics) -> None:
    # 10 kg platform, two 10 kg masses, 15 kg arm, 10 m wire; 12 DoF in the paper's order.
    assert dynamics.model.nv == 12
    assert sum(params.arm_link_masses) == pytest.approx(15.0)
    assert params.total_mass == pytest.approx(45.0, abs=0.01)
    q = np.zeros(12)
    com = dynamics.com(q)
    assert com[2] == pytest.approx(-10.0, abs=0.3)
    M = dynamics.mass_matrix(q)
    # Roll/pitch inertia about the suspension point ~ 45 kg * (10 m)^2.
    assert 4.3e3 < M[0, 0] < 4.7e3
    names = [dynamics.model.names[i] for i in range(1, dynamics.model.njoints)]
    assert names == [
        "roll",
        "pitch",
        "yaw",
        "mass_x",
        "mass_y",
        *(f"arm_q{i}" for i in range(1, 8)),
    ]


def test_rotation_order_is_roll_pitch_yaw(params: SystemParams) -> None:
    plant = MujocoPlant(params)
    q = np.zeros(12)
    q[:3] = [0.2, -0.1, 0.7]
    plant.reset(q)
    a, b, c = q[:3]
    expected = pin.utils.rotate("x", a) @ pin.utils.rotate("y", b) @ pin.utils.rotate("z", c)
    np.testing.assert_allclose(plant.platform_rotation(), expected, atol=1e-12)


def test_parameters_change_the_model() -> None:
    heavy = PlatformDynamics(SystemParams(platform_mass=20.0, wire_length=8.0))
    M = heavy.mass_matrix(np.zeros(12))
    assert 55.0 * 7.5**2 < M[0, 0] < 55.0 * 8.5**2
