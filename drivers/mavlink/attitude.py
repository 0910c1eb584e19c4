"""Attitude conversions: the model's (ENU world, FLU body, Rx Ry Rz angles) <-> MAVLink's NED/FRD.

This module is the one place that knows the frames; everything is plain floats and numpy.
scipy's `Rotation` does the same conversions (the tests use it as a second reference), but
one sample through it costs about seven times as much here (quaternion -> model angles: ~175
us against ~25 us with the rates, measured 2026-12-17), on the IMU's 1 kHz path, and importing
it adds ~0.4 s to every tool that reads MAVLink.

Model side
    World frame ENU (x East, y North, z Up). Platform body frame FLU (x forward, along the
    mass-x rail; y left; z up). The platform angles q_p = (alpha, beta, gamma) [rad] are roll
    about x, pitch about y and yaw about z, applied in that order as intrinsic rotations::

        R_enu_flu = Rx(alpha) @ Ry(beta) @ Rz(gamma)

    which is what MuJoCo builds from the three nested hinges (x, then y, then z).

MAVLink side
    World frame NED (x North, y East, z Down), body frame FRD (x forward, y right, z down).
    ATTITUDE carries the ZYX Euler angles of ``R_ned_frd = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` and
    the body rates (p, q, r) [rad/s] in FRD; ATTITUDE_QUATERNION carries the same rotation as a
    Hamilton unit quaternion (w, x, y, z) that maps FRD vectors into NED.

Between them two constant, symmetric, self-inverse matrices::

    T = R_ned_enu = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]   (swap x/y, flip z)
    F = R_flu_frd = diag(1, -1, -1)                      (flip y and z)
    R_ned_frd = T @ R_enu_flu @ F,    R_enu_flu = T @ R_ned_frd @ F
    omega_frd = F @ omega_flu,        i.e. p = wx, q = -wy, r = -wz

Example: the level platform with gamma = 0 points its x axis East, so its NED yaw is +pi/2;
in general a level platform has yaw = pi/2 - gamma, roll = alpha and pitch = -beta to first order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.mavlink.errors import FrameError

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

#: R_ned_enu: ENU world -> NED world (symmetric, its own inverse).
NED_FROM_ENU: Matrix = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: R_flu_frd: FRD body -> FLU body (symmetric, its own inverse).
FLU_FROM_FRD: Matrix = np.diag([1.0, -1.0, -1.0])

#: Largest | |q| - 1 | accepted before normalizing a quaternion (float32 noise is ~1e-7).
QUATERNION_NORM_TOLERANCE = 1e-3
#: Smallest |cos(beta)| for which the Euler-rate map is inverted (beta = +-pi/2 is singular).
MIN_COS_BETA = 1e-6
_ROTATION_TOLERANCE = 1e-6


class NedAttitude(NamedTuple):
    """One attitude sample in MAVLink's frames.

    Attributes
    ----------
    roll, pitch, yaw
        ZYX Euler angles of R_ned_frd [rad]; roll, yaw in (-pi, pi], pitch in [-pi/2, pi/2].
    p, q, r
        Body angular velocity in FRD [rad/s].
    quaternion
        The same rotation as a unit quaternion (4,), order (w, x, y, z), w >= 0.
    """

    roll: float
    pitch: float
    yaw: float
    p: float
    q: float
    r: float
    quaternion: Vector


# ---- helpers ----------------------------------------------------------------------------------
def wrap_angle(angle: float) -> float:
    """Wrap an angle to (-pi, pi] [rad]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def _rot_x(a: float) -> Matrix:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> Matrix:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> Matrix:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _finite_scalars(what: str, *values: float) -> None:
    if not all(map(math.isfinite, values)):
        raise FrameError(f"{what} must be finite, got {tuple(float(v) for v in values)}")


def _vector3(value: ArrayLike, what: str) -> Vector:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,):
        raise FrameError(f"{what} must have shape (3,), got {v.shape}")
    if not all(map(math.isfinite, v.tolist())):
        raise FrameError(f"{what} must be finite, got {v.tolist()}")
    return v


def check_rotation(R: ArrayLike, what: str = "rotation") -> Matrix:
    """Return `R` as a float (3, 3) array; raise `FrameError` unless it is a proper rotation.

    Parameters
    ----------
    R
        Candidate rotation matrix (3, 3).
    what
        Name used in the error message.

    Returns
    -------
    numpy.ndarray
        The same matrix, (3, 3) float64.

    Raises
    ------
    FrameError
        Wrong shape, non-finite entries, or ``|R R^T - I|`` or ``|det R - 1|`` above 1e-6.
    """
    M = np.asarray(R, dtype=np.float64)
    if M.shape != (3, 3):
        raise FrameError(f"{what} must have shape (3, 3), got {M.shape}")
    # plain floats: this runs on every sample, and numpy's overhead on 3x3 is ~10x the work
    (a, b, c), (d, e, f), (g, h, i) = M.tolist()
    _check_rotation_floats(what, a, b, c, d, e, f, g, h, i)
    return M


def _check_rotation_floats(
    what: str,
    a: float,
    b: float,
    c: float,
    d: float,
    e: float,
    f: float,
    g: float,
    h: float,
    i: float,
) -> None:
    """`check_rotation` on the nine entries of a matrix, row by row."""
    if not all(map(math.isfinite, (a, b, c, d, e, f, g, h, i))):
        raise FrameError(f"{what} must be finite")
    orthonormality = max(
        abs(a * a + b * b + c * c - 1.0),
        abs(d * d + e * e + f * f - 1.0),
        abs(g * g + h * h + i * i - 1.0),
        abs(a * d + b * e + c * f),
        abs(a * g + b * h + c * i),
        abs(d * g + e * h + f * i),
    )
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if orthonormality > _ROTATION_TOLERANCE or abs(det - 1.0) > _ROTATION_TOLERANCE:
        raise FrameError(f"{what} is not a proper rotation matrix")


# ---- model angles <-> rotation -------------------------------------------------------------------
def model_angles_to_rotation(alpha: float, beta: float, gamma: float) -> Matrix:
    """Rotation of the platform in the world, ``R_enu_flu = Rx(alpha) Ry(beta) Rz(gamma)``.

    Parameters
    ----------
    alpha, beta, gamma
        Platform roll about x, pitch about y, yaw about z (intrinsic x-y-z) [rad].

    Returns
    -------
    numpy.ndarray
        R_enu_flu (3, 3): maps FLU body vectors to ENU world vectors.
    """
    _finite_scalars("model angles", alpha, beta, gamma)
    return _rot_x(alpha) @ _rot_y(beta) @ _rot_z(gamma)


def rotation_to_model_angles(R_enu_flu: ArrayLike) -> tuple[float, float, float]:
    """Platform angles (alpha, beta, gamma) of ``R_enu_flu = Rx(alpha) Ry(beta) Rz(gamma)``.

    With ``R = Rx Ry Rz``: ``R[0, 2] = sin(beta)``, ``R[0, :2] = cos(beta) (cos g, -sin g)``,
    ``R[1:, 2] = cos(beta) (-sin a, cos a)``.

    Parameters
    ----------
    R_enu_flu
        Rotation (3, 3), FLU body -> ENU world.

    Returns
    -------
    tuple of float
        alpha, gamma in (-pi, pi] and beta in [-pi/2, pi/2] [rad]. At the singularity
        ``|beta| = pi/2`` only alpha + gamma (or alpha - gamma) is defined: gamma is set to 0.

    Raises
    ------
    FrameError
        If `R_enu_flu` is not a proper rotation.
    """
    return _model_angles(check_rotation(R_enu_flu, "R_enu_flu"))


def _model_angles(R: Matrix) -> tuple[float, float, float]:
    return _angles_of(R[0, 0], R[0, 1], R[0, 2], R[1, 1], R[1, 2], R[2, 1], R[2, 2])


def _angles_of(
    r00: float, r01: float, r02: float, r11: float, r12: float, r21: float, r22: float
) -> tuple[float, float, float]:
    cos_beta = math.hypot(r00, r01)
    beta = math.atan2(r02, cos_beta)
    if cos_beta > 1e-12:
        alpha = math.atan2(-r12, r22)
        gamma = math.atan2(-r01, r00)
    else:  # gimbal lock: R[2,1] = sin(alpha), R[1,1] = cos(alpha) with gamma = 0
        alpha = math.atan2(r21, r11)
        gamma = 0.0
    return wrap_angle(alpha), beta, wrap_angle(gamma)


def model_state_from_floats(
    R: tuple[float, ...], omega_flu: tuple[float, float, float], min_cos_beta: float = MIN_COS_BETA
) -> tuple[float, float, float, float, float, float]:
    """`rotation_to_model_angles` then `model_rates_from_body`, on plain floats (no arrays).

    For per-period loops whose rotation is a product of rotations (the emulated IMU): the
    rotation is not checked for orthonormality; the rates' singularity and finiteness are.

    Parameters
    ----------
    R : (9,)
        Rotation FLU body -> ENU world, row by row.
    omega_flu : (3,)
        Angular velocity of the platform in its FLU body frame [rad/s].
    min_cos_beta
        Smallest accepted |cos(beta)| (see `model_rates_from_body`).

    Returns
    -------
    tuple of float
        alpha, beta, gamma [rad] and alpha_dot, beta_dot, gamma_dot [rad/s].

    Raises
    ------
    FrameError
        For non-finite input, or at (or within `min_cos_beta` of) ``beta = +-pi/2``.
    """
    alpha, beta, gamma = _angles_of(R[0], R[1], R[2], R[4], R[5], R[7], R[8])
    wx, wy, wz = omega_flu
    _finite_scalars("model angles and rates", alpha, beta, gamma, wx, wy, wz)
    return (alpha, beta, gamma, *_model_rates(wx, wy, wz, beta, gamma, min_cos_beta))


# ---- world/body frame changes ------------------------------------------------------------------
def model_to_ned_frd(R_enu_flu: ArrayLike) -> Matrix:
    """MAVLink's attitude rotation from the model's: ``R_ned_frd = T R_enu_flu F``.

    Parameters
    ----------
    R_enu_flu
        Rotation (3, 3), FLU body -> ENU world.

    Returns
    -------
    numpy.ndarray
        R_ned_frd (3, 3), FRD body -> NED world.
    """
    return _swap_frames(check_rotation(R_enu_flu, "R_enu_flu"))


def ned_frd_to_model(R_ned_frd: ArrayLike) -> Matrix:
    """The model's rotation from MAVLink's: ``R_enu_flu = T R_ned_frd F`` (T, F self-inverse).

    Parameters
    ----------
    R_ned_frd
        Rotation (3, 3), FRD body -> NED world.

    Returns
    -------
    numpy.ndarray
        R_enu_flu (3, 3), FLU body -> ENU world.
    """
    return _swap_frames(check_rotation(R_ned_frd, "R_ned_frd"))


def _swap_frames(R: Matrix) -> Matrix:
    """T @ R @ F: ENU/FLU <-> NED/FRD (both ways, T and F being self-inverse)."""
    out: Matrix = NED_FROM_ENU @ R @ FLU_FROM_FRD
    return out


def frd_rates_from_body_flu(omega_flu: ArrayLike) -> Vector:
    """Body rates (p, q, r) in FRD from the angular velocity in FLU: ``(wx, -wy, -wz)``.

    Parameters
    ----------
    omega_flu
        Angular velocity of the platform in its FLU body frame (3,) [rad/s].

    Returns
    -------
    numpy.ndarray
        (p, q, r) (3,) [rad/s], FRD body frame.
    """
    return FLU_FROM_FRD @ _vector3(omega_flu, "omega_flu")


def body_flu_from_frd_rates(pqr: ArrayLike) -> Vector:
    """Angular velocity in FLU from body rates (p, q, r) in FRD: ``(p, -q, -r)``.

    Parameters
    ----------
    pqr
        Body rates (3,) [rad/s], FRD body frame.

    Returns
    -------
    numpy.ndarray
        omega_flu (3,) [rad/s].
    """
    return FLU_FROM_FRD @ _vector3(pqr, "(p, q, r)")


# ---- NED/FRD Euler angles and quaternions --------------------------------------------------
def ned_frd_euler(R_ned_frd: ArrayLike) -> tuple[float, float, float]:
    """ZYX Euler angles of ``R_ned_frd = Rz(yaw) Ry(pitch) Rx(roll)`` (MAVLink ATTITUDE).

    Parameters
    ----------
    R_ned_frd
        Rotation (3, 3), FRD body -> NED world.

    Returns
    -------
    tuple of float
        roll, yaw in (-pi, pi], pitch in [-pi/2, pi/2] [rad]. At ``|pitch| = pi/2`` yaw is set
        to 0 and roll carries the remaining rotation.
    """
    return _ned_euler(check_rotation(R_ned_frd, "R_ned_frd"))


def _ned_euler(R: Matrix) -> tuple[float, float, float]:
    return _ned_euler_of(R[0, 0], R[0, 1], R[1, 0], R[1, 1], R[2, 0], R[2, 1], R[2, 2])


def _ned_euler_of(
    r00: float, r01: float, r10: float, r11: float, r20: float, r21: float, r22: float
) -> tuple[float, float, float]:
    cos_pitch = math.hypot(r00, r10)
    pitch = math.atan2(-r20, cos_pitch)
    if cos_pitch > 1e-12:
        roll = math.atan2(r21, r22)
        yaw = math.atan2(r10, r00)
    else:  # gimbal lock: with yaw = 0, R[0,1] = sin(pitch) sin(roll), R[1,1] = cos(roll)
        roll = math.atan2(r01 * math.copysign(1.0, -r20), r11)
        yaw = 0.0
    return wrap_angle(roll), pitch, wrap_angle(yaw)


def ned_frd_rotation_from_euler(roll: float, pitch: float, yaw: float) -> Matrix:
    """``R_ned_frd = Rz(yaw) Ry(pitch) Rx(roll)`` from MAVLink ATTITUDE angles.

    Parameters
    ----------
    roll, pitch, yaw
        ZYX Euler angles [rad].

    Returns
    -------
    numpy.ndarray
        R_ned_frd (3, 3), FRD body -> NED world.
    """
    _finite_scalars("roll, pitch, yaw", roll, pitch, yaw)
    return _rot_z(yaw) @ _rot_y(pitch) @ _rot_x(roll)


def normalize_quaternion(q_wxyz: ArrayLike, tolerance: float = QUATERNION_NORM_TOLERANCE) -> Vector:
    """Unit quaternion from a nearly unit one; reject garbage.

    Parameters
    ----------
    q_wxyz
        Quaternion (4,), order (w, x, y, z).
    tolerance
        Largest accepted | |q| - 1 |.

    Returns
    -------
    numpy.ndarray
        ``q / |q|`` (4,), sign chosen so that w >= 0 (q and -q are the same rotation).

    Raises
    ------
    FrameError
        Wrong shape, non-finite, or norm farther than `tolerance` from 1.
    """
    return np.array(_normalized(*_quaternion4(q_wxyz), tolerance))


def _quaternion4(q_wxyz: ArrayLike) -> tuple[float, float, float, float]:
    q = np.asarray(q_wxyz, dtype=np.float64)
    if q.shape != (4,):
        raise FrameError(f"quaternion must have shape (4,), got {q.shape}")
    w, x, y, z = q.tolist()
    return w, x, y, z


def _normalized(
    w: float, x: float, y: float, z: float, tolerance: float
) -> tuple[float, float, float, float]:
    """`normalize_quaternion` on plain floats."""
    if not all(map(math.isfinite, (w, x, y, z))):
        raise FrameError(f"quaternion must be finite, got {[w, x, y, z]}")
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(norm - 1.0) > tolerance:
        raise FrameError(f"quaternion norm {norm:.6g} is not within {tolerance:g} of 1")
    scale = (1.0 if w >= 0.0 else -1.0) / norm
    return w * scale, x * scale, y * scale, z * scale


def quaternion_from_rotation(R: ArrayLike) -> Vector:
    """Hamilton unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method).

    Parameters
    ----------
    R
        Rotation (3, 3); for MAVLink, R_ned_frd.

    Returns
    -------
    numpy.ndarray
        (w, x, y, z) (4,), unit, w >= 0, such that ``rotation_from_quaternion(q) == R``.
    """
    return _quaternion(check_rotation(R))


def _quaternion(M: Matrix) -> Vector:
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = M.tolist()
    return np.array(_quaternion_of(m00, m01, m02, m10, m11, m12, m20, m21, m22))


def _quaternion_of(
    m00: float,
    m01: float,
    m02: float,
    m10: float,
    m11: float,
    m12: float,
    m20: float,
    m21: float,
    m22: float,
) -> tuple[float, float, float, float]:
    """`quaternion_from_rotation` (Shepperd) on the nine entries of a rotation, row by row."""
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = (s / 4, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, s / 4, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, s / 4, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, s / 4)
    return _normalized(*q, QUATERNION_NORM_TOLERANCE)


def rotation_from_quaternion(
    q_wxyz: ArrayLike, tolerance: float = QUATERNION_NORM_TOLERANCE
) -> Matrix:
    """Rotation matrix of a Hamilton quaternion (w, x, y, z), normalized first.

    Parameters
    ----------
    q_wxyz
        Quaternion (4,), order (w, x, y, z) as in MAVLink ATTITUDE_QUATERNION (q1..q4).
    tolerance
        Largest accepted | |q| - 1 | (see `normalize_quaternion`).

    Returns
    -------
    numpy.ndarray
        Rotation (3, 3); for MAVLink, R_ned_frd (FRD body -> NED world).

    Raises
    ------
    FrameError
        If the quaternion is not finite or not unit within `tolerance`.
    """
    w, x, y, z = _normalized(*_quaternion4(q_wxyz), tolerance)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


# ---- Euler rates of the model angles ----------------------------------------------------------
def euler_rate_matrix(beta: float, gamma: float) -> Matrix:
    """E such that ``omega_flu = E @ (alpha_dot, beta_dot, gamma_dot)`` for Rx Ry Rz.

    ``omega_flu = Rz(g)^T Ry(b)^T e_x alpha_dot + Rz(g)^T e_y beta_dot + e_z gamma_dot``, so::

        E = [[ cos b cos g,  sin g, 0],
             [-cos b sin g,  cos g, 0],
             [ sin b,        0,     1]]

    with ``det E = cos b``: singular at ``beta = +-pi/2``. It does not depend on alpha.

    Parameters
    ----------
    beta, gamma
        Platform pitch and yaw [rad].

    Returns
    -------
    numpy.ndarray
        E (3, 3) [-].
    """
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    return np.array([[cb * cg, sg, 0.0], [-cb * sg, cg, 0.0], [sb, 0.0, 1.0]])


def body_from_model_rates(rates: ArrayLike, alpha: float, beta: float, gamma: float) -> Vector:
    """Platform angular velocity in FLU from the model's angle rates.

    Parameters
    ----------
    rates
        (alpha_dot, beta_dot, gamma_dot) (3,) [rad/s].
    alpha, beta, gamma
        Platform angles [rad] (alpha does not enter; it is taken for symmetry).

    Returns
    -------
    numpy.ndarray
        omega_flu = E(beta, gamma) @ rates (3,) [rad/s], FLU body frame.
    """
    _finite_scalars("model angles", alpha, beta, gamma)
    return euler_rate_matrix(beta, gamma) @ _vector3(rates, "model rates")


def model_rates_from_body(
    omega_flu: ArrayLike,
    alpha: float,
    beta: float,
    gamma: float,
    min_cos_beta: float = MIN_COS_BETA,
) -> Vector:
    """The model's angle rates from the platform's angular velocity in FLU (inverse of E).

    ::

        alpha_dot = (cos g wx - sin g wy) / cos b
        beta_dot  =  sin g wx + cos g wy
        gamma_dot =  wz - sin b alpha_dot

    Parameters
    ----------
    omega_flu
        Angular velocity of the platform in its FLU body frame (3,) [rad/s].
    alpha, beta, gamma
        Platform angles [rad].
    min_cos_beta
        Smallest accepted |cos(beta)|; the map is singular at ``beta = +-pi/2``.

    Returns
    -------
    numpy.ndarray
        (alpha_dot, beta_dot, gamma_dot) (3,) [rad/s].

    Raises
    ------
    FrameError
        At (or within `min_cos_beta` of) the singularity, or for non-finite input.
    """
    wx, wy, wz = _vector3(omega_flu, "omega_flu")
    _finite_scalars("model angles", alpha, beta, gamma)
    return np.array(_model_rates(wx, wy, wz, beta, gamma, min_cos_beta))


def _model_rates(
    wx: float, wy: float, wz: float, beta: float, gamma: float, min_cos_beta: float
) -> tuple[float, float, float]:
    cb = math.cos(beta)
    if abs(cb) < min_cos_beta:
        raise FrameError(
            f"Euler rates are singular at beta = {beta:.6g} rad (|cos beta| < {min_cos_beta:g})"
        )
    cg, sg = math.cos(gamma), math.sin(gamma)
    alpha_dot = (cg * wx - sg * wy) / cb
    beta_dot = sg * wx + cg * wy
    gamma_dot = wz - math.sin(beta) * alpha_dot
    return alpha_dot, beta_dot, gamma_dot


# ---- the two ends ------------------------------------------------------------------------------
def attitude_from_rotation(R_enu_flu: ArrayLike, omega_flu: ArrayLike) -> NedAttitude:
    """MAVLink attitude (Euler, rates, quaternion) from the model's rotation and FLU rates.

    Parameters
    ----------
    R_enu_flu
        Platform rotation (3, 3), FLU body -> ENU world (e.g. MuJoCo's ``xmat``).
    omega_flu
        Platform angular velocity in FLU (3,) [rad/s].

    Returns
    -------
    NedAttitude
        roll, pitch, yaw [rad] of R_ned_frd, (p, q, r) [rad/s] in FRD, quaternion (w, x, y, z).
    """
    R = np.asarray(R_enu_flu, dtype=np.float64)
    if R.shape != (3, 3):
        raise FrameError(f"R_enu_flu must have shape (3, 3), got {R.shape}")
    w = np.asarray(omega_flu, dtype=np.float64)
    if w.shape != (3,):
        raise FrameError(f"omega_flu must have shape (3,), got {w.shape}")
    roll, pitch, yaw, p, q, r, *quaternion = ned_state_from_floats(R.ravel().tolist(), w.tolist())
    return NedAttitude(roll, pitch, yaw, p, q, r, np.array(quaternion))


NedRotation = tuple[float, float, float, float, float, float, float, float, float]


def ned_frd_from_floats(
    R_enu_flu: Sequence[float], omega_flu: Sequence[float]
) -> tuple[NedRotation, tuple[float, float, float]]:
    """R_ned_frd and the FRD rates from the model's rotation and rates, on plain floats.

    Parameters
    ----------
    R_enu_flu : (9,)
        Platform rotation, FLU body -> ENU world, row by row; checked as by `check_rotation`.
    omega_flu : (3,)
        Platform angular velocity in FLU [rad/s].

    Returns
    -------
    R_ned_frd : tuple of 9 float
        ``T R F`` row by row, the entries the matrix product gives (its zeros are all +0.0).
    pqr : tuple of 3 float
        (p, q, r) [rad/s], as ``F @ omega_flu`` gives them.

    Raises
    ------
    FrameError
        Not a proper rotation, or non-finite rates.
    """
    a, b, c, d, e, f, g, h, i = R_enu_flu
    _check_rotation_floats("R_enu_flu", a, b, c, d, e, f, g, h, i)
    wx, wy, wz = omega_flu
    if not all(map(math.isfinite, (wx, wy, wz))):
        raise FrameError(f"omega_flu must be finite, got {[wx, wy, wz]}")
    # rows 0 and 1 swapped, row 2 and columns 1, 2 negated
    rotation = (
        d + 0.0,
        -e + 0.0,
        -f + 0.0,
        a + 0.0,
        -b + 0.0,
        -c + 0.0,
        -g + 0.0,
        h + 0.0,
        i + 0.0,
    )
    return rotation, (wx + 0.0, -wy + 0.0, -wz + 0.0)


def ned_euler_from_floats(R_ned_frd: NedRotation) -> tuple[float, float, float]:
    """`ned_frd_euler` (roll, pitch, yaw [rad]) of a proper rotation given row by row (9,)."""
    n00, n01, _, n10, n11, _, n20, n21, n22 = R_ned_frd
    return _ned_euler_of(n00, n01, n10, n11, n20, n21, n22)


def quaternion_from_floats(R_ned_frd: NedRotation) -> tuple[float, float, float, float]:
    """`quaternion_from_rotation` (w, x, y, z) of a proper rotation given row by row (9,)."""
    return _quaternion_of(*R_ned_frd)


def ned_state_from_floats(
    R_enu_flu: Sequence[float], omega_flu: Sequence[float]
) -> tuple[float, float, float, float, float, float, float, float, float, float]:
    """`attitude_from_rotation` on plain floats (`ned_frd_from_floats` and the two forms).

    Returns
    -------
    tuple of float
        roll, pitch, yaw [rad], p, q, r [rad/s] (FRD), and the quaternion w, x, y, z: the
        same floats as `attitude_from_rotation` gives, bit for bit.

    Raises
    ------
    FrameError
        Not a proper rotation, or non-finite rates.
    """
    rotation, (p, q, r) = ned_frd_from_floats(R_enu_flu, omega_flu)
    return (*ned_euler_from_floats(rotation), p, q, r, *quaternion_from_floats(rotation))


def attitude_from_model(
    alpha: float, beta: float, gamma: float, omega_flu: ArrayLike
) -> NedAttitude:
    """MAVLink attitude from the platform angles and the FLU angular velocity.

    Parameters
    ----------
    alpha, beta, gamma
        Platform angles (Rx Ry Rz, ENU/FLU) [rad].
    omega_flu
        Platform angular velocity in FLU (3,) [rad/s]; from model rates use
        `body_from_model_rates`.

    Returns
    -------
    NedAttitude
        (roll, pitch, yaw, p, q, r, quaternion), NED/FRD.
    """
    R_ned_frd = _swap_frames(model_angles_to_rotation(alpha, beta, gamma))
    roll, pitch, yaw = _ned_euler(R_ned_frd)
    p, q, r = frd_rates_from_body_flu(omega_flu).tolist()
    return NedAttitude(roll, pitch, yaw, p, q, r, _quaternion(R_ned_frd))


def _model_from_ned(
    n01: float,
    n02: float,
    n10: float,
    n11: float,
    n12: float,
    n21: float,
    n22: float,
    p: float,
    q: float,
    r: float,
    min_cos_beta: float,
) -> tuple[float, float, float, float, float, float]:
    """Model angles and rates from the entries n_ij of a proper R_ned_frd and FRD rates.

    On plain floats: this runs for every IMU sample. The frame swap ``T R F`` gives the
    entries the matrix product gives (its zeros are all +0.0), so even the signs of zeros are
    those of the matrix form.
    """
    # _angles_of(T R F), written out: this is the receiver's hot path (one call per sample)
    r00, r01 = n10 + 0.0, -n11 + 0.0
    cos_beta = math.hypot(r00, r01)
    beta = math.atan2(-n12 + 0.0, cos_beta)
    if cos_beta > 1e-12:
        alpha = math.atan2(-(-n02 + 0.0), n22 + 0.0)
        gamma = math.atan2(-r01, r00)
    else:  # gimbal lock: as _angles_of
        alpha = math.atan2(n21 + 0.0, -n01 + 0.0)
        gamma = 0.0
    # wrap_angle of an atan2: only -pi moves (to pi)
    if alpha == -math.pi:
        alpha = math.pi
    if gamma == -math.pi:
        gamma = math.pi
    wx, wy, wz = float(p), 0.0 - float(q), 0.0 - float(r)  # as F @ pqr: no -0.0
    if not (math.isfinite(wx) and math.isfinite(wy) and math.isfinite(wz)):
        raise FrameError(f"omega_flu must be finite, got {[wx, wy, wz]}")
    cb = math.cos(beta)
    if abs(cb) < min_cos_beta:
        raise FrameError(
            f"Euler rates are singular at beta = {beta:.6g} rad (|cos beta| < {min_cos_beta:g})"
        )
    cg, sg = math.cos(gamma), math.sin(gamma)
    alpha_dot = (cg * wx - sg * wy) / cb
    beta_dot = sg * wx + cg * wy
    gamma_dot = wz - math.sin(beta) * alpha_dot
    return alpha, beta, gamma, alpha_dot, beta_dot, gamma_dot


def model_state_from_euler(
    roll: float,
    pitch: float,
    yaw: float,
    p: float,
    q: float,
    r: float,
    min_cos_beta: float = MIN_COS_BETA,
) -> tuple[float, float, float, float, float, float]:
    """`model_from_attitude` on plain floats (what the receiver runs per ATTITUDE).

    ``R_ned_frd = Rz(yaw) Ry(pitch) Rx(roll)`` is written out entry by entry; it agrees with
    the matrix product of `ned_frd_rotation_from_euler` to rounding (~1e-16).

    Returns
    -------
    tuple of float
        alpha, beta, gamma [rad], alpha_dot, beta_dot, gamma_dot [rad/s].

    Raises
    ------
    FrameError
        Non-finite input, or at (within `min_cos_beta` of) ``beta = +-pi/2``.
    """
    _finite_scalars("roll, pitch, yaw", roll, pitch, yaw)
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return _model_from_ned(
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        cp * sr,
        cp * cr,
        p,
        q,
        r,
        min_cos_beta,
    )


def model_state_from_quaternion(
    w: float,
    x: float,
    y: float,
    z: float,
    p: float,
    q: float,
    r: float,
    tolerance: float = QUATERNION_NORM_TOLERANCE,
    min_cos_beta: float = MIN_COS_BETA,
) -> tuple[float, float, float, float, float, float]:
    """`model_from_attitude_quaternion` on plain floats (what the receiver runs per sample).

    Returns
    -------
    tuple of float
        alpha, beta, gamma [rad], alpha_dot, beta_dot, gamma_dot [rad/s]: the same floats
        as `model_from_attitude_quaternion`.

    Raises
    ------
    FrameError
        A quaternion that is not finite or not unit within `tolerance`, non-finite rates, or
        the Euler-rate singularity.
    """
    # _normalized, written out (the receiver's hot path)
    if not (math.isfinite(w) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise FrameError(f"quaternion must be finite, got {[w, x, y, z]}")
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(norm - 1.0) > tolerance:
        raise FrameError(f"quaternion norm {norm:.6g} is not within {tolerance:g} of 1")
    scale = (1.0 if w >= 0.0 else -1.0) / norm
    w, x, y, z = w * scale, x * scale, y * scale, z * scale
    # the entries of rotation_from_quaternion's matrix that the angles need
    return _model_from_ned(
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
        p,
        q,
        r,
        min_cos_beta,
    )


def model_from_attitude(
    roll: float,
    pitch: float,
    yaw: float,
    p: float,
    q: float,
    r: float,
    min_cos_beta: float = MIN_COS_BETA,
) -> tuple[Vector, Vector]:
    """Model angles and rates from a MAVLink ATTITUDE (ZYX Euler of R_ned_frd, FRD rates).

    Parameters
    ----------
    roll, pitch, yaw
        ZYX Euler angles of R_ned_frd [rad].
    p, q, r
        Body rates in FRD [rad/s] (ATTITUDE's rollspeed, pitchspeed, yawspeed).
    min_cos_beta
        See `model_rates_from_body`.

    Returns
    -------
    angles : numpy.ndarray
        (alpha, beta, gamma) (3,) [rad].
    rates : numpy.ndarray
        (alpha_dot, beta_dot, gamma_dot) (3,) [rad/s].
    """
    state = model_state_from_euler(roll, pitch, yaw, p, q, r, min_cos_beta)
    return np.array(state[:3]), np.array(state[3:])


def model_from_attitude_quaternion(
    q_wxyz: ArrayLike,
    p: float,
    q: float,
    r: float,
    tolerance: float = QUATERNION_NORM_TOLERANCE,
    min_cos_beta: float = MIN_COS_BETA,
) -> tuple[Vector, Vector]:
    """Model angles and rates from a MAVLink ATTITUDE_QUATERNION.

    Parameters
    ----------
    q_wxyz
        Quaternion of R_ned_frd (4,), order (w, x, y, z) (q1..q4 on the wire).
    p, q, r
        Body rates in FRD [rad/s].
    tolerance
        Largest accepted | |q| - 1 | before normalizing.
    min_cos_beta
        See `model_rates_from_body`.

    Returns
    -------
    angles : numpy.ndarray
        (alpha, beta, gamma) (3,) [rad].
    rates : numpy.ndarray
        (alpha_dot, beta_dot, gamma_dot) (3,) [rad/s].
    """
    state = model_state_from_quaternion(*_quaternion4(q_wxyz), p, q, r, tolerance, min_cos_beta)
    return np.array(state[:3]), np.array(state[3:])
