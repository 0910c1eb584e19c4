"""Attitude conversions: round trips, hand cases, scipy, pymavlink and MuJoCo as references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.quaternion import QuaternionBase
from scipy.spatial.transform import Rotation

from description.names import PLATFORM_BODY, QP
from description.params import SystemParams
from drivers.mavlink import attitude
from drivers.mavlink.errors import FrameError
from sim_bridge.plant import MujocoPlant

pytestmark = pytest.mark.timeout(60)

N = 300
EXACT = 1e-12  # float64 round trips [rad, rad/s, -]


def angle_error(a: np.ndarray | float, b: np.ndarray | float) -> float:
    """Largest difference of angles modulo 2 pi [rad]."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    return float(np.max(np.abs(np.remainder(d + np.pi, 2 * np.pi) - np.pi)))


def random_attitudes(n: int = N, seed: int = 1) -> list[tuple[np.ndarray, np.ndarray]]:
    """(angles, angle rates): |alpha|, |beta| up to 0.5 rad, gamma in (-pi, pi], rates ~1 rad/s."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        angles = np.array(
            [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-np.pi, np.pi)]
        )
        out.append((angles, rng.normal(scale=1.0, size=3)))
    return out


def skew_to_vector(S: np.ndarray) -> np.ndarray:
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2


# ---- round trips ------------------------------------------------------------------------------
def test_model_angles_round_trip() -> None:
    for angles, _ in random_attitudes():
        R = attitude.model_angles_to_rotation(*angles)
        assert np.allclose(R @ R.T, np.eye(3), atol=EXACT)
        back = attitude.rotation_to_model_angles(R)
        assert angle_error(back, angles) < EXACT


def test_model_angles_match_rx_ry_rz_products() -> None:
    """R = Rx(alpha) Ry(beta) Rz(gamma), written out from the elementary rotations."""
    a, b, g = 0.3, -0.4, 2.5
    Rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    Ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    Rz = np.array([[math.cos(g), -math.sin(g), 0], [math.sin(g), math.cos(g), 0], [0, 0, 1]])
    assert np.abs(attitude.model_angles_to_rotation(a, b, g) - Rx @ Ry @ Rz).max() < EXACT


def test_ned_frd_change_of_frame_round_trip() -> None:
    for angles, _ in random_attitudes():
        R = attitude.model_angles_to_rotation(*angles)
        R_ned = attitude.model_to_ned_frd(R)
        assert abs(np.linalg.det(R_ned) - 1.0) < EXACT
        assert np.abs(attitude.ned_frd_to_model(R_ned) - R).max() < EXACT


def test_ned_euler_round_trip_and_against_pymavlink() -> None:
    for angles, _ in random_attitudes():
        R_ned = attitude.model_to_ned_frd(attitude.model_angles_to_rotation(*angles))
        roll, pitch, yaw = attitude.ned_frd_euler(R_ned)
        assert np.abs(attitude.ned_frd_rotation_from_euler(roll, pitch, yaw) - R_ned).max() < EXACT
        # pymavlink's own quaternion class (an independent implementation of the convention)
        reference = QuaternionBase([roll, pitch, yaw])
        assert np.abs(np.asarray(reference.dcm) - R_ned).max() < 1e-12
        q = attitude.quaternion_from_rotation(R_ned)
        assert angle_error(QuaternionBase(list(q)).euler, (roll, pitch, yaw)) < 1e-12
        ref_q = np.asarray(reference.q)
        assert np.abs(q - np.sign(ref_q[0]) * ref_q).max() < 1e-12


def test_quaternion_round_trip() -> None:
    for angles, _ in random_attitudes():
        R = attitude.model_to_ned_frd(attitude.model_angles_to_rotation(*angles))
        q = attitude.quaternion_from_rotation(R)
        assert abs(np.linalg.norm(q) - 1.0) < EXACT and q[0] >= 0.0
        assert np.abs(attitude.rotation_from_quaternion(q) - R).max() < EXACT
        assert np.abs(attitude.rotation_from_quaternion(-q) - R).max() < EXACT  # q ~ -q


def test_quaternion_from_rotation_every_branch() -> None:
    """Rotations by nearly pi about x, y, z take each of Shepperd's branches."""
    for axis in np.eye(3):
        for angle in (0.2, 3.0, math.pi):
            K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            R = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
            q = attitude.quaternion_from_rotation(R)
            assert np.abs(attitude.rotation_from_quaternion(q) - R).max() < EXACT


def test_rate_conversions_round_trip() -> None:
    for angles, rates in random_attitudes():
        omega = attitude.body_from_model_rates(rates, *angles)
        assert np.abs(attitude.model_rates_from_body(omega, *angles) - rates).max() < EXACT
        pqr = attitude.frd_rates_from_body_flu(omega)
        assert np.array_equal(pqr, [omega[0], -omega[1], -omega[2]])
        assert np.array_equal(attitude.body_flu_from_frd_rates(pqr), omega)


def test_euler_rate_matrix_against_finite_differences() -> None:
    """omega_flu^ = R^T dR/dt, with dR/dt by central differences along the angle rates."""
    h = 1e-6
    for angles, rates in random_attitudes(50, seed=2):
        dR = (
            attitude.model_angles_to_rotation(*(angles + h * rates))
            - attitude.model_angles_to_rotation(*(angles - h * rates))
        ) / (2 * h)
        omega_fd = skew_to_vector(attitude.model_angles_to_rotation(*angles).T @ dR)
        assert np.abs(attitude.body_from_model_rates(rates, *angles) - omega_fd).max() < 1e-8


def test_top_level_pair_round_trip_and_paths_agree() -> None:
    for angles, rates in random_attitudes():
        omega = attitude.body_from_model_rates(rates, *angles)
        att = attitude.attitude_from_model(*angles, omega)
        # the Euler and the quaternion describe the same rotation
        R_euler = attitude.ned_frd_rotation_from_euler(att.roll, att.pitch, att.yaw)
        assert np.abs(attitude.rotation_from_quaternion(att.quaternion) - R_euler).max() < EXACT
        a1, r1 = attitude.model_from_attitude(att.roll, att.pitch, att.yaw, att.p, att.q, att.r)
        a2, r2 = attitude.model_from_attitude_quaternion(att.quaternion, att.p, att.q, att.r)
        for a, r in ((a1, r1), (a2, r2)):
            assert angle_error(a, angles) < EXACT
            assert np.abs(r - rates).max() < 1e-11


# ---- hand-computed cases -----------------------------------------------------------------------
def test_level_platform_with_gamma_zero_points_east() -> None:
    """gamma = 0: body x (forward) = ENU x = East, so NED yaw = +pi/2, roll = pitch = 0."""
    att = attitude.attitude_from_model(0.0, 0.0, 0.0, np.zeros(3))
    assert (att.roll, att.pitch) == pytest.approx((0.0, 0.0), abs=EXACT)
    assert att.yaw == pytest.approx(math.pi / 2, abs=EXACT)
    c = math.cos(math.pi / 4)
    assert np.abs(att.quaternion - [c, 0.0, 0.0, c]).max() < EXACT
    R_ned = attitude.model_to_ned_frd(np.eye(3))
    assert np.array_equal(R_ned, [[0, -1, 0], [1, 0, 0], [0, 0, 1]])  # Rz(+pi/2)


@pytest.mark.parametrize(
    ("gamma", "yaw"),
    [
        (0.3, math.pi / 2 - 0.3),
        (math.pi / 2, 0.0),
        (-math.pi / 2, math.pi),
        (math.pi, -math.pi / 2),
    ],
)
def test_level_platform_yaw_is_half_pi_minus_gamma(gamma: float, yaw: float) -> None:
    att = attitude.attitude_from_model(0.0, 0.0, gamma, np.zeros(3))
    assert att.yaw == pytest.approx(yaw, abs=1e-12)
    assert -math.pi < att.yaw <= math.pi


def test_pure_roll_and_pure_pitch_at_gamma_zero() -> None:
    """Roll about the forward axis is the same in FLU and FRD; pitch changes sign (y flips)."""
    att = attitude.attitude_from_model(0.1, 0.0, 0.0, np.array([1.0, 2.0, 3.0]))
    assert (att.roll, att.pitch, att.yaw) == pytest.approx((0.1, 0.0, math.pi / 2), abs=EXACT)
    assert (att.p, att.q, att.r) == (1.0, -2.0, -3.0)
    att = attitude.attitude_from_model(0.0, 0.2, 0.0, np.zeros(3))
    assert (att.roll, att.pitch, att.yaw) == pytest.approx((0.0, -0.2, math.pi / 2), abs=EXACT)


# ---- singularities and garbage ----------------------------------------------------------------
def test_gimbal_lock_decompositions_reproduce_the_rotation() -> None:
    for beta in (math.pi / 2, -math.pi / 2):
        R = attitude.model_angles_to_rotation(0.4, beta, -0.3)
        a, b, g = attitude.rotation_to_model_angles(R)
        assert g == 0.0 and b == pytest.approx(beta, abs=1e-12)
        assert np.abs(attitude.model_angles_to_rotation(a, b, g) - R).max() < 1e-12
    for pitch in (math.pi / 2, -math.pi / 2):
        R = attitude.ned_frd_rotation_from_euler(0.4, pitch, -0.3)
        roll, p, yaw = attitude.ned_frd_euler(R)
        assert yaw == 0.0
        assert np.abs(attitude.ned_frd_rotation_from_euler(roll, p, yaw) - R).max() < 1e-12


def test_euler_rates_singular_at_beta_half_pi() -> None:
    with pytest.raises(FrameError, match="singular"):
        attitude.model_rates_from_body(np.array([0.1, 0.0, 0.0]), 0.0, math.pi / 2, 0.0)
    assert np.linalg.det(attitude.euler_rate_matrix(0.3, 1.0)) == pytest.approx(math.cos(0.3))


def test_the_float_path_is_the_array_path_bit_for_bit() -> None:
    for angles, rates in random_attitudes():
        R = attitude.model_angles_to_rotation(*angles)
        omega = attitude.body_from_model_rates(rates, *angles)
        a, b, g = attitude.rotation_to_model_angles(R)
        expected = (a, b, g, *attitude.model_rates_from_body(omega, a, b, g).tolist())
        got = attitude.model_state_from_floats(tuple(R.ravel().tolist()), tuple(omega.tolist()))
        assert got == expected
        assert (
            angle_error(np.array(got[:3]), angles) < EXACT
            and np.abs(np.subtract(got[3:], rates)).max() < 1e-9
        )
    level = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    with pytest.raises(FrameError, match="singular"):
        attitude.model_state_from_floats(
            (0.0, 0.0, 1.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0), (0.1, 0, 0)
        )
    with pytest.raises(FrameError, match="finite"):
        attitude.model_state_from_floats(level, (math.nan, 0.0, 0.0))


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
        attitude.rotation_from_quaternion(q)


def test_nearly_unit_quaternion_is_normalized() -> None:
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q = q / np.linalg.norm(q) * (1 + 5e-4)
    R = attitude.rotation_from_quaternion(q)
    assert np.abs(R @ R.T - np.eye(3)).max() < EXACT
    assert np.abs(attitude.normalize_quaternion(-q) - q / np.linalg.norm(q)).max() < EXACT


def test_garbage_rotations_and_rates_rejected() -> None:
    with pytest.raises(FrameError):
        attitude.rotation_to_model_angles(np.diag([1.0, 1.0, -1.0]))  # a reflection
    with pytest.raises(FrameError):
        attitude.model_to_ned_frd(np.full((3, 3), math.nan))
    with pytest.raises(FrameError):
        attitude.frd_rates_from_body_flu([1.0, math.nan, 0.0])
    with pytest.raises(FrameError):
        attitude.model_from_attitude(math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(FrameError):
        attitude.model_angles_to_rotation(0.0, math.inf, 0.0)


# ---- against MuJoCo's own orientation ----------------------------------------------------------
@pytest.fixture(scope="module")
def plant() -> MujocoPlant:
    return MujocoPlant(SystemParams())


def mujoco_states(n: int, seed: int = 3) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for angles, rates in random_attitudes(n, seed):
        q = np.concatenate([angles, rng.uniform(-0.5, 0.5, 2), rng.uniform(-1.0, 1.0, 7)])
        qdot = np.concatenate([rates, rng.normal(scale=0.3, size=9)])
        out.append((q, qdot))
    return out


def test_mavlink_attitude_of_mujoco_platform_recovers_q_and_qdot(plant: MujocoPlant) -> None:
    """MuJoCo's xmat and body angular velocity -> MAVLink -> model equals its own q, qdot."""
    for q, qdot in mujoco_states(60):
        assert min(abs(q[0]), abs(q[1]), abs(q[2])) > 0 and np.all(qdot[:3] != 0)
        plant.reset(q, qdot)
        R = plant.platform_rotation()
        omega = plant.platform_angular_velocity_body()
        att = attitude.attitude_from_rotation(R, omega)
        q_true, qdot_true = plant.q()[QP], plant.qdot()[QP]
        for angles, rates in (
            attitude.model_from_attitude(att.roll, att.pitch, att.yaw, att.p, att.q, att.r),
            attitude.model_from_attitude_quaternion(att.quaternion, att.p, att.q, att.r),
        ):
            assert angle_error(angles, q_true) < 1e-9
            assert np.abs(rates - qdot_true).max() < 1e-9


def test_quaternion_matches_mujoco_xquat(plant: MujocoPlant) -> None:
    """MuJoCo's own body quaternion (w, x, y, z of R_enu_flu), mapped by T and F, is ours."""
    body = plant.model.body(PLATFORM_BODY).id
    for q, qdot in mujoco_states(20, seed=4):
        plant.reset(q, qdot)
        xquat = np.array(plant.data.xquat[body])
        assert np.abs(
            attitude.rotation_from_quaternion(xquat) - plant.platform_rotation()
        ).max() < (1e-12)
        ours = attitude.quaternion_from_rotation(plant.platform_rotation())
        assert np.abs(ours - np.sign(xquat[0]) * xquat).max() < 1e-12


def test_level_mujoco_platform_reports_yaw_east(plant: MujocoPlant) -> None:
    """The plant at rest (q = 0) must read roll = pitch = 0, yaw = +pi/2 (facing East)."""
    plant.reset()
    att = attitude.attitude_from_rotation(
        plant.platform_rotation(), plant.platform_angular_velocity_body()
    )
    assert (att.roll, att.pitch, att.yaw) == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-12)
    assert (att.p, att.q, att.r) == (0.0, 0.0, 0.0)


def test_ned_directions_seen_from_the_body_match_mujoco(plant: MujocoPlant) -> None:
    """Down, North and East in the FRD body frame, from R_ned_frd, agree with MuJoCo's ENU/FLU."""
    flu_to_frd = np.diag([1.0, -1.0, -1.0])
    enu = {"down": [0.0, 0.0, -1.0], "north": [0.0, 1.0, 0.0], "east": [1.0, 0.0, 0.0]}
    ned = {"down": [0.0, 0.0, 1.0], "north": [1.0, 0.0, 0.0], "east": [0.0, 1.0, 0.0]}
    for q, qdot in mujoco_states(20, seed=5):
        plant.reset(q, qdot)
        R_mj = plant.platform_rotation()
        R_ned = attitude.model_to_ned_frd(R_mj)
        for name in enu:
            in_frd_from_mujoco = flu_to_frd @ R_mj.T @ np.array(enu[name])
            assert np.abs(R_ned.T @ np.array(ned[name]) - in_frd_from_mujoco).max() < 1e-12
        pqr = attitude.frd_rates_from_body_flu(plant.platform_angular_velocity_body())
        assert np.abs(pqr - flu_to_frd @ plant.platform_angular_velocity_body()).max() == 0.0


# ---- scipy's Rotation as a second reference ---------------------------------------------------
def test_model_angles_agree_with_scipy_intrinsic_xyz() -> None:
    """Rx(alpha) Ry(beta) Rz(gamma) is scipy's intrinsic "XYZ"; the quaternions agree too."""
    for angles, _ in random_attitudes(seed=21):
        ref = Rotation.from_euler("XYZ", angles)
        R = attitude.model_angles_to_rotation(*angles)
        assert np.abs(R - ref.as_matrix()).max() < EXACT
        assert angle_error(attitude.rotation_to_model_angles(ref.as_matrix()), angles) < EXACT
        w_last = attitude.quaternion_from_rotation(R)[[1, 2, 3, 0]]
        q_ref = ref.as_quat()  # (x, y, z, w)
        assert min(np.abs(w_last - q_ref).max(), np.abs(w_last + q_ref).max()) < EXACT


def test_mavlink_euler_and_quaternion_agree_with_scipy() -> None:
    """ATTITUDE's ZYX angles are scipy's intrinsic "ZYX" of R_ned_frd; ATTITUDE_QUATERNION its
    quaternion (w, x, y, z)."""
    for angles, _ in random_attitudes(seed=22):
        sample = attitude.attitude_from_model(*angles, np.zeros(3))
        R_ned_frd = attitude.model_to_ned_frd(attitude.model_angles_to_rotation(*angles))
        ref = Rotation.from_matrix(R_ned_frd)
        yaw, pitch, roll = ref.as_euler("ZYX")
        assert angle_error([sample.roll, sample.pitch, sample.yaw], [roll, pitch, yaw]) < EXACT
        x, y, z, w = ref.as_quat(canonical=True)
        assert np.abs(np.asarray(sample.quaternion) - [w, x, y, z]).max() < EXACT


# ---- the receiver's float path -------------------------------------------------------------
def reference_model_state(R_ned_frd: np.ndarray, pqr: tuple[float, float, float]) -> np.ndarray:
    """Model angles and rates through the array functions: the reference of the float path."""
    a, b, g = attitude.rotation_to_model_angles(attitude.ned_frd_to_model(R_ned_frd))
    omega = attitude.body_flu_from_frd_rates(np.array(pqr))
    return np.array([a, b, g, *attitude.model_rates_from_body(omega, a, b, g)])


def test_the_receivers_float_path_is_the_array_path() -> None:
    """Quaternion: the same floats (angles bit for bit); Euler: within 1e-12."""
    rng = np.random.default_rng(5)
    cases = 0
    for angles, rates in random_attitudes(seed=3):
        R = attitude.model_angles_to_rotation(*angles)
        omega = attitude.body_from_model_rates(rates, *angles)
        att = attitude.attitude_from_rotation(R, omega)
        pqr = (att.p, att.q, att.r)
        # as on the wire: float32, and a little off unit (within the tolerance)
        q = att.quaternion.astype(np.float32).astype(np.float64) * (1 + rng.uniform(-5e-4, 5e-4))
        expected = reference_model_state(attitude.rotation_from_quaternion(q), pqr)
        w, x, y, z = q.tolist()
        got = attitude.model_state_from_quaternion(w, x, y, z, *pqr)
        assert [math.copysign(1.0, v) for v in got[:3]] == [
            math.copysign(1.0, v) for v in expected[:3]
        ]
        assert np.array_equal(got, expected)
        euler = attitude.model_state_from_euler(att.roll, att.pitch, att.yaw, *pqr)
        reference = reference_model_state(
            attitude.ned_frd_rotation_from_euler(att.roll, att.pitch, att.yaw), pqr
        )
        assert angle_error(np.array(euler[:3]), reference[:3]) < EXACT
        assert np.abs(np.subtract(euler[3:], reference[3:])).max() < EXACT
        assert angle_error(np.array(got[:3]), angles) < 1e-6  # float32 on the wire
        cases += 1
    assert cases == N
    with pytest.raises(FrameError, match="norm"):
        attitude.model_state_from_quaternion(1.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(FrameError, match="finite"):
        attitude.model_state_from_quaternion(1.0, 0.0, 0.0, 0.0, math.inf, 0.0, 0.0)
    with pytest.raises(FrameError, match="singular"):
        # nose up by pi/2 while the platform's x points East (yaw pi/2): beta = -pi/2
        attitude.model_state_from_euler(0.0, math.pi / 2, math.pi / 2, 0.1, 0.0, 0.0)
