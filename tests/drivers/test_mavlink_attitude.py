"""Attitude conversions: scipy's Rotation as the oracle, round trips, pymavlink and MuJoCo."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.quaternion import QuaternionBase
from scipy.spatial.transform import Rotation

from description.names import PLATFORM_BODY, QP
from description.params import SystemParams
from drivers.mavlink import attitude
from drivers.mavlink.errors import FrameError
from sim_bridge.plant import MujocoPlant

pytestmark = pytest.mark.timeout(120)

EXACT = 1e-12  # float64 round trips [rad, rad/s, -]
T = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # R_ned_enu
F = np.diag([1.0, -1.0, -1.0])  # R_flu_frd

tilt = st.floats(-1.4, 1.4)
turn = st.floats(-math.pi, math.pi)
rate = st.floats(-5.0, 5.0)
angles = st.tuples(tilt, tilt, turn)
rates = st.tuples(rate, rate, rate)


def mat(R: attitude.Rot9) -> np.ndarray:
    return np.reshape(R, (3, 3))


def angle_error(a: object, b: object) -> float:
    """Largest difference of angles modulo 2 pi [rad]."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    return float(np.max(np.abs(np.remainder(d + np.pi, 2 * np.pi) - np.pi)))


def skew_to_vector(S: np.ndarray) -> np.ndarray:
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2


# ---- each conversion against scipy -----------------------------------------------------------
@given(angles)
def test_model_rotation_and_angles_are_scipys_intrinsic_xyz(a: tuple[float, float, float]) -> None:
    ref = Rotation.from_euler("XYZ", a)
    R = attitude.model_rotation(*a)
    assert np.abs(mat(R) - ref.as_matrix()).max() < EXACT
    assert angle_error(attitude.model_angles(R), a) < 1e-9


@given(angles)
def test_ned_rotation_and_euler_are_scipys_intrinsic_zyx(a: tuple[float, float, float]) -> None:
    roll, pitch, yaw = a
    ref = Rotation.from_euler("ZYX", [yaw, pitch, roll])
    R = attitude.ned_rotation(roll, pitch, yaw)
    assert np.abs(mat(R) - ref.as_matrix()).max() < EXACT
    assert angle_error(attitude.ned_euler(R), a) < 1e-9
    # pymavlink's own quaternion class (an independent implementation of the convention)
    assert np.abs(np.asarray(QuaternionBase([roll, pitch, yaw]).dcm) - mat(R)).max() < EXACT


@given(angles)
def test_quaternions_are_scipys(a: tuple[float, float, float]) -> None:
    ref = Rotation.from_euler("XYZ", a)
    x, y, z, w = ref.as_quat(canonical=True)
    R = attitude.as_rot9(ref.as_matrix())
    q = attitude.quaternion(R)
    assert q[0] >= 0.0 and np.abs(np.subtract(q, [w, x, y, z])).max() < 1e-9
    assert np.abs(mat(attitude.quaternion_rotation(w, x, y, z)) - ref.as_matrix()).max() < EXACT
    assert np.abs(mat(attitude.quaternion_rotation(-w, -x, -y, -z)) - mat(R)).max() < EXACT


def test_quaternion_takes_every_branch_of_shepperds_method() -> None:
    for axis in np.eye(3):
        for angle in (0.2, 3.0, math.pi):
            ref = Rotation.from_rotvec(angle * axis)
            q = attitude.quaternion(attitude.as_rot9(ref.as_matrix()))
            x, y, z, w = ref.as_quat(canonical=True)
            assert (
                min(
                    np.abs(np.subtract(q, [w, x, y, z])).max(),
                    np.abs(np.add(q, [w, x, y, z])).max(),
                )
                < EXACT
            )


@given(angles)
def test_frame_swap_is_t_r_f_both_ways(a: tuple[float, float, float]) -> None:
    R = attitude.model_rotation(*a)
    swapped = attitude.swap_frames(R)
    assert np.abs(mat(swapped) - T @ mat(R) @ F).max() == 0.0
    assert attitude.swap_frames(swapped) == R
    assert attitude.swap_rates(attitude.swap_rates((0.1, -0.2, 0.3))) == (0.1, -0.2, 0.3)


@given(angles, rates)
def test_body_rates_are_the_rotations_derivative(
    a: tuple[float, float, float], r: tuple[float, float, float]
) -> None:
    """omega_flu = R^T dR/dt, by central differences, and `model_rates` inverts it."""
    h = 1e-6
    plus = Rotation.from_euler("XYZ", np.add(a, np.multiply(h, r))).as_matrix()
    minus = Rotation.from_euler("XYZ", np.subtract(a, np.multiply(h, r))).as_matrix()
    omega_fd = skew_to_vector(
        Rotation.from_euler("XYZ", a).as_matrix().T @ (plus - minus) / (2 * h)
    )
    omega = attitude.body_rates(r, a[1], a[2])
    assert np.abs(np.subtract(omega, omega_fd)).max() < 1e-7
    assert np.abs(np.subtract(attitude.model_rates(omega, a[1], a[2]), r)).max() < 1e-9


# ---- the two ends ------------------------------------------------------------------------------
@settings(max_examples=200)
@given(angles, rates)
def test_ned_attitude_then_model_state_is_the_identity(
    a: tuple[float, float, float], r: tuple[float, float, float]
) -> None:
    """What the sender sends, the receiver turns back into the model's state (both messages)."""
    omega = attitude.body_rates(r, a[1], a[2])
    att = attitude.ned_attitude(attitude.model_rotation(*a), omega)
    ref = Rotation.from_matrix(T @ Rotation.from_euler("XYZ", a).as_matrix() @ F)
    yaw, pitch, roll = ref.as_euler("ZYX")
    assert angle_error((att.roll, att.pitch, att.yaw), (roll, pitch, yaw)) < 1e-9
    pqr = (att.p, att.q, att.r)
    for R in (
        attitude.ned_rotation(att.roll, att.pitch, att.yaw),
        attitude.quaternion_rotation(*att.quaternion),
    ):
        state = attitude.model_state(R, pqr)
        assert angle_error(state[:3], a) < 1e-9
        assert np.abs(np.subtract(state[3:], r)).max() < 1e-7


def test_level_platform_points_east_and_yaw_is_half_pi_minus_gamma() -> None:
    for gamma in (0.0, 0.3, -2.0, math.pi):
        att = attitude.ned_attitude(attitude.model_rotation(0.0, 0.0, gamma), (0.0, 0.0, 0.0))
        assert (att.roll, att.pitch) == pytest.approx((0.0, 0.0), abs=EXACT)
        assert angle_error(att.yaw, math.pi / 2 - gamma) < EXACT
    att = attitude.ned_attitude(attitude.model_rotation(0.1, 0.0, 0.0), (1.0, 2.0, 3.0))
    assert (att.roll, att.pitch, att.p, att.q, att.r) == pytest.approx((0.1, 0.0, 1, -2, -3))


def test_gimbal_lock_decompositions_reproduce_the_rotation() -> None:
    for beta in (math.pi / 2, -math.pi / 2):
        R = attitude.model_rotation(0.4, beta, -0.3)
        a, b, g = attitude.model_angles(R)
        assert g == 0.0 and np.abs(mat(attitude.model_rotation(a, b, g)) - mat(R)).max() < 1e-12
        R = attitude.ned_rotation(0.4, beta, -0.3)
        roll, pitch, yaw = attitude.ned_euler(R)
        assert yaw == 0.0
        assert np.abs(mat(attitude.ned_rotation(roll, pitch, yaw)) - mat(R)).max() < 1e-12


@pytest.mark.parametrize(
    "q",
    [
        [math.nan, 0.0, 0.0, 0.0],
        [1.0, math.inf, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0],
        [1.1, 0.0, 0.0, 0.0],
        [0.5, 0.5, 0.5, 0.0],
    ],
)
def test_non_unit_or_non_finite_quaternion_rejected(q: list[float]) -> None:
    with pytest.raises(FrameError):
        attitude.quaternion_rotation(*q)


def test_nearly_unit_quaternion_is_normalized() -> None:
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q = q / np.linalg.norm(q) * (1 + 5e-4)
    R = mat(attitude.quaternion_rotation(*q))
    assert np.abs(R @ R.T - np.eye(3)).max() < EXACT
    unit = attitude.normalize_quaternion(*(-q))
    assert np.abs(np.subtract(unit, q / np.linalg.norm(q))).max() < EXACT


def test_garbage_rotations_and_rates_rejected() -> None:
    with pytest.raises(FrameError, match="proper rotation"):
        attitude.check_rotation(attitude.as_rot9(np.diag([1.0, 1.0, -1.0])))  # a reflection
    with pytest.raises(FrameError, match="finite"):
        attitude.check_rotation(attitude.as_rot9(np.full((3, 3), math.nan)))
    with pytest.raises(FrameError, match="shape"):
        attitude.as_vec3([1.0, 2.0])
    with pytest.raises(FrameError, match="finite"):
        attitude.ned_attitude(attitude.model_rotation(0, 0, 0), (1.0, math.nan, 0.0))
    with pytest.raises(FrameError, match="finite"):
        attitude.ned_rotation(math.nan, 0.0, 0.0)
    with pytest.raises(FrameError, match="finite"):
        attitude.model_rotation(0.0, math.inf, 0.0)
    with pytest.raises(FrameError, match="finite"):
        attitude.model_state(attitude.ned_rotation(0, 0, 0), (math.inf, 0.0, 0.0))
    with pytest.raises(FrameError, match="finite"):
        attitude.model_rates((0.0, 0.0, 0.0), math.nan, 0.0)
    with pytest.raises(FrameError, match="singular"):
        # nose up by pi/2 while the platform's x points East (yaw pi/2): beta = -pi/2
        attitude.model_state(attitude.ned_rotation(0.0, math.pi / 2, math.pi / 2), (0.1, 0, 0))
    with pytest.raises(FrameError, match="norm"):
        attitude.quaternion_rotation(1.01, 0.0, 0.0, 0.0)


# ---- against MuJoCo's own orientation ----------------------------------------------------------
@pytest.fixture(scope="module")
def plant() -> MujocoPlant:
    return MujocoPlant(SystemParams())


def mujoco_states(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a = [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-np.pi, np.pi)]
        q = np.concatenate([a, rng.uniform(-0.5, 0.5, 2), rng.uniform(-1.0, 1.0, 7)])
        out.append((q, rng.normal(scale=0.5, size=12)))
    return out


def test_mavlink_attitude_of_mujoco_platform_recovers_q_and_qdot(plant: MujocoPlant) -> None:
    """MuJoCo's xmat and body angular velocity -> MAVLink -> model equals its own q, qdot."""
    for q, qdot in mujoco_states(60, seed=3):
        plant.reset(q, qdot)
        R = attitude.as_rot9(plant.platform_rotation())
        att = attitude.ned_attitude(R, attitude.as_vec3(plant.platform_angular_velocity_body()))
        q_true, qdot_true = plant.q()[QP], plant.qdot()[QP]
        for R_ned in (
            attitude.ned_rotation(att.roll, att.pitch, att.yaw),
            attitude.quaternion_rotation(*att.quaternion),
        ):
            state = attitude.model_state(R_ned, (att.p, att.q, att.r))
            assert angle_error(state[:3], q_true) < 1e-9
            assert np.abs(np.subtract(state[3:], qdot_true)).max() < 1e-9


def test_quaternion_matches_mujoco_xquat(plant: MujocoPlant) -> None:
    """MuJoCo's own body quaternion (w, x, y, z of R_enu_flu) is ours."""
    body = plant.model.body(PLATFORM_BODY).id
    for q, qdot in mujoco_states(20, seed=4):
        plant.reset(q, qdot)
        xquat = np.array(plant.data.xquat[body])
        R = plant.platform_rotation()
        assert np.abs(mat(attitude.quaternion_rotation(*xquat)) - R).max() < EXACT
        ours = attitude.quaternion(attitude.as_rot9(R))
        assert np.abs(np.subtract(ours, np.sign(xquat[0]) * xquat)).max() < EXACT


def test_level_mujoco_platform_reports_yaw_east(plant: MujocoPlant) -> None:
    """The plant at rest (q = 0) must read roll = pitch = 0, yaw = +pi/2 (facing East)."""
    plant.reset()
    att = attitude.ned_attitude(
        attitude.as_rot9(plant.platform_rotation()),
        attitude.as_vec3(plant.platform_angular_velocity_body()),
    )
    assert (att.roll, att.pitch, att.yaw) == pytest.approx((0.0, 0.0, math.pi / 2), abs=EXACT)
    assert (att.p, att.q, att.r) == (0.0, 0.0, 0.0)
