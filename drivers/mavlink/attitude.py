"""Attitude conversions: the model's (ENU world, FLU body, Rx Ry Rz angles) <-> MAVLink's NED/FRD.

This module is the one place that knows the frames. Each conversion is written once, on plain
floats (a rotation is its nine entries row by row, `Rot9`): they run once per IMU sample at
1 kHz on both ends of the link, where numpy's per-call overhead on 3x3 matrices outweighs the
arithmetic. scipy's `Rotation` does the same conversions and is the tests' reference; it is not
used here because its per-call cost and its import would land on that path and on every tool
that reads MAVLink.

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
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from drivers.mavlink.errors import FrameError

#: A rotation's nine entries, row by row: ``(R00, R01, R02, R10, ..., R22)``.
Rot9 = tuple[float, float, float, float, float, float, float, float, float]
#: Three floats: a vector, angles or rates.
Vec3 = tuple[float, float, float]
#: A model state: alpha, beta, gamma [rad] then alpha_dot, beta_dot, gamma_dot [rad/s].
ModelState = tuple[float, float, float, float, float, float]

#: Largest | |q| - 1 | accepted before normalizing a quaternion (float32 noise is ~1e-7).
QUATERNION_NORM_TOLERANCE = 1e-3
#: Smallest |cos(beta)| for which the Euler-rate map is inverted (beta = +-pi/2 is singular).
MIN_COS_BETA = 1e-6
_ROTATION_TOLERANCE = 1e-6
#: Below this cos of the middle angle an Euler decomposition is at gimbal lock.
_GIMBAL_LOCK = 1e-12


class NedAttitude(NamedTuple):
    """One attitude sample in MAVLink's frames.

    Attributes
    ----------
    roll, pitch, yaw
        ZYX Euler angles of R_ned_frd [rad]; roll, yaw in (-pi, pi], pitch in [-pi/2, pi/2].
    p, q, r
        Body angular velocity in FRD [rad/s].
    quaternion
        The same rotation as a unit quaternion, order (w, x, y, z), w >= 0.
    """

    roll: float
    pitch: float
    yaw: float
    p: float
    q: float
    r: float
    quaternion: tuple[float, float, float, float]


class EulerAttitude(NamedTuple):
    """ATTITUDE's values: an attitude in MAVLink's frames as Euler angles, and its rates.

    Attributes
    ----------
    roll, pitch, yaw
        ZYX Euler angles of R_ned_frd [rad].
    p, q, r
        Body angular velocity in FRD [rad/s].
    """

    roll: float
    pitch: float
    yaw: float
    p: float
    q: float
    r: float


class QuaternionAttitude(NamedTuple):
    """ATTITUDE_QUATERNION's values: an attitude in MAVLink's frames as a quaternion, and its
    rates.

    Attributes
    ----------
    w, x, y, z
        R_ned_frd as a Hamilton quaternion, order (w, x, y, z).
    p, q, r
        Body angular velocity in FRD [rad/s].
    """

    w: float
    x: float
    y: float
    z: float
    p: float
    q: float
    r: float


def wrap_angle(angle: float) -> float:
    """Wrap an angle to (-pi, pi] [rad]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def _finite(what: str, *values: float) -> None:
    for value in values:
        if not math.isfinite(value):
            raise FrameError(f"{what} must be finite, got {list(values)}")


def _floats(value: ArrayLike, shapes: tuple[tuple[int, ...], ...], what: str) -> list[float]:
    a = np.asarray(value, dtype=np.float64)
    if a.shape not in shapes:
        raise FrameError(f"{what} must have shape {' or '.join(map(str, shapes))}, got {a.shape}")
    out: list[float] = a.ravel().tolist()
    return out


def as_rot9(R: ArrayLike, what: str = "rotation") -> Rot9:
    """A (3, 3) or (9,) array as a `Rot9` of plain floats; `FrameError` for another shape.

    Not checked otherwise: `check_rotation` (and `ned_attitude`, which calls it) does that.
    """
    a, b, c, d, e, f, g, h, i = _floats(R, ((3, 3), (9,)), what)
    return (a, b, c, d, e, f, g, h, i)


def as_vec3(v: ArrayLike, what: str = "vector") -> Vec3:
    """A (3,) array as three plain floats; `FrameError` for another shape (finiteness is the
    conversions' to check)."""
    x, y, z = _floats(v, ((3,),), what)
    return (x, y, z)


def check_rotation(R: Rot9, what: str = "rotation") -> Rot9:
    """`R` itself; raise `FrameError` unless it is a proper rotation.

    Raises
    ------
    FrameError
        Non-finite entries, or ``|R R^T - I|`` or ``|det R - 1|`` above 1e-6.
    """
    a, b, c, d, e, f, g, h, i = R
    if not all(map(math.isfinite, R)):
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
    return R


# ---- the model's angles: R_enu_flu = Rx(alpha) Ry(beta) Rz(gamma) ------------------------------
def model_rotation(alpha: float, beta: float, gamma: float) -> Rot9:
    """``R_enu_flu = Rx(alpha) Ry(beta) Rz(gamma)`` (FLU body -> ENU world) of the platform angles.

    Parameters
    ----------
    alpha, beta, gamma
        Platform roll about x, pitch about y, yaw about z (intrinsic x-y-z) [rad].
    """
    _finite("model angles", alpha, beta, gamma)
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    return (
        cb * cg,
        -cb * sg,
        sb,
        ca * sg + sa * sb * cg,
        ca * cg - sa * sb * sg,
        -sa * cb,
        sa * sg - ca * sb * cg,
        sa * cg + ca * sb * sg,
        ca * cb,
    )


def model_angles(R_enu_flu: Rot9) -> Vec3:
    """Platform angles (alpha, beta, gamma) [rad] of a proper ``Rx(alpha) Ry(beta) Rz(gamma)``.

    With ``R = Rx Ry Rz``: ``R[0, 2] = sin(beta)``, ``R[0, :2] = cos(beta) (cos g, -sin g)``,
    ``R[1:, 2] = cos(beta) (-sin a, cos a)``. alpha, gamma in (-pi, pi], beta in [-pi/2, pi/2].
    At ``|beta| = pi/2`` only alpha + gamma (or alpha - gamma) is defined: gamma is set to 0.
    """
    r00, r01, r02, _, r11, r12, _, r21, r22 = R_enu_flu
    cos_beta = math.hypot(r00, r01)
    beta = math.atan2(r02, cos_beta)
    if cos_beta > _GIMBAL_LOCK:
        alpha = math.atan2(-r12, r22)
        gamma = math.atan2(-r01, r00)
    else:  # gimbal lock: R[2,1] = sin(alpha), R[1,1] = cos(alpha) with gamma = 0
        alpha = math.atan2(r21, r11)
        gamma = 0.0
    # wrap_angle of an atan2, without the call: only -pi moves (to pi)
    return (
        (math.pi if alpha == -math.pi else alpha),
        beta,
        (math.pi if gamma == -math.pi else gamma),
    )


# ---- ENU/FLU <-> NED/FRD ------------------------------------------------------------------------
def swap_frames(R: Rot9) -> Rot9:
    """``T R F``: R_ned_frd from R_enu_flu, and back (T and F are symmetric and self-inverse).

    Rows 0 and 1 swapped, row 2 and columns 1, 2 negated.
    """
    a, b, c, d, e, f, g, h, i = R
    return (d, -e, -f, a, -b, -c, -g, h, i)


def swap_rates(omega: Vec3) -> Vec3:
    """``F omega``: (p, q, r) in FRD from the angular velocity in FLU, and back: ``(x, -y, -z)``."""
    x, y, z = omega
    return (x, -y, -z)


# ---- MAVLink's angles: R_ned_frd = Rz(yaw) Ry(pitch) Rx(roll), and its quaternion ---------------
def ned_rotation(roll: float, pitch: float, yaw: float) -> Rot9:
    """``R_ned_frd = Rz(yaw) Ry(pitch) Rx(roll)`` (FRD body -> NED world) of ATTITUDE's angles."""
    _finite("roll, pitch, yaw", roll, pitch, yaw)
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )


def ned_euler(R_ned_frd: Rot9) -> Vec3:
    """ZYX Euler angles (roll, pitch, yaw) [rad] of a proper R_ned_frd (MAVLink ATTITUDE).

    roll, yaw in (-pi, pi], pitch in [-pi/2, pi/2]. At ``|pitch| = pi/2`` yaw is set to 0 and
    roll carries the remaining rotation.
    """
    r00, r01, _, r10, r11, _, r20, r21, r22 = R_ned_frd
    cos_pitch = math.hypot(r00, r10)
    pitch = math.atan2(-r20, cos_pitch)
    if cos_pitch > _GIMBAL_LOCK:
        roll = math.atan2(r21, r22)
        yaw = math.atan2(r10, r00)
    else:  # gimbal lock: with yaw = 0, R[0,1] = sin(pitch) sin(roll), R[1,1] = cos(roll)
        roll = math.atan2(r01 * math.copysign(1.0, -r20), r11)
        yaw = 0.0
    # wrap_angle of an atan2, without the call: only -pi moves (to pi)
    return (math.pi if roll == -math.pi else roll), pitch, (math.pi if yaw == -math.pi else yaw)


def normalize_quaternion(
    w: float, x: float, y: float, z: float, tolerance: float = QUATERNION_NORM_TOLERANCE
) -> tuple[float, float, float, float]:
    """``q / |q|`` of a nearly unit quaternion (w, x, y, z), sign chosen so that w >= 0.

    Raises
    ------
    FrameError
        Non-finite, or a norm farther than `tolerance` from 1.
    """
    if not (math.isfinite(w) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise FrameError(f"quaternion must be finite, got {[w, x, y, z]}")
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(norm - 1.0) > tolerance:
        raise FrameError(f"quaternion norm {norm:.6g} is not within {tolerance:g} of 1")
    scale = (1.0 if w >= 0.0 else -1.0) / norm
    return w * scale, x * scale, y * scale, z * scale


def quaternion(R: Rot9) -> tuple[float, float, float, float]:
    """Hamilton unit quaternion (w, x, y, z), w >= 0, of a proper rotation (Shepperd's method)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = R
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
    return normalize_quaternion(*q)


def quaternion_rotation(
    w: float, x: float, y: float, z: float, tolerance: float = QUATERNION_NORM_TOLERANCE
) -> Rot9:
    """The rotation of a Hamilton quaternion (w, x, y, z) (ATTITUDE_QUATERNION's q1..q4),
    normalized first (`normalize_quaternion`, which raises for a bad one)."""
    w, x, y, z = normalize_quaternion(w, x, y, z, tolerance)
    return (
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )


# ---- the model's angle rates -------------------------------------------------------------------
def body_rates(rates: Vec3, beta: float, gamma: float) -> Vec3:
    """omega_flu = E (alpha_dot, beta_dot, gamma_dot) [rad/s] for Rx Ry Rz (alpha does not enter).

    ``omega_flu = Rz(g)^T Ry(b)^T e_x alpha_dot + Rz(g)^T e_y beta_dot + e_z gamma_dot``, so::

        E = [[ cos b cos g,  sin g, 0],
             [-cos b sin g,  cos g, 0],
             [ sin b,        0,     1]]

    with ``det E = cos b``: singular at ``beta = +-pi/2``.
    """
    a_dot, b_dot, g_dot = rates
    _finite("model angles and rates", beta, gamma, a_dot, b_dot, g_dot)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    return (cb * cg * a_dot + sg * b_dot, -cb * sg * a_dot + cg * b_dot, sb * a_dot + g_dot)


def model_rates(
    omega_flu: Vec3, beta: float, gamma: float, min_cos_beta: float = MIN_COS_BETA
) -> Vec3:
    """(alpha_dot, beta_dot, gamma_dot) [rad/s] from omega_flu [rad/s]: E's inverse::

        alpha_dot = (cos g wx - sin g wy) / cos b
        beta_dot  =  sin g wx + cos g wy
        gamma_dot =  wz - sin b alpha_dot

    Raises
    ------
    FrameError
        Non-finite input, or |cos(beta)| below `min_cos_beta` (the map is singular at
        ``beta = +-pi/2``).
    """
    wx, wy, wz = omega_flu
    isfinite = math.isfinite
    if not (isfinite(wx) and isfinite(wy) and isfinite(wz) and isfinite(beta) and isfinite(gamma)):
        raise FrameError(f"model angles and rates must be finite, got {[beta, gamma, wx, wy, wz]}")
    cb = math.cos(beta)
    if abs(cb) < min_cos_beta:
        raise FrameError(
            f"Euler rates are singular at beta = {beta:.6g} rad (|cos beta| < {min_cos_beta:g})"
        )
    cg, sg = math.cos(gamma), math.sin(gamma)
    alpha_dot = (cg * wx - sg * wy) / cb
    return alpha_dot, sg * wx + cg * wy, wz - math.sin(beta) * alpha_dot


# ---- the two ends --------------------------------------------------------------------------------
def ned_attitude(R_enu_flu: Rot9, omega_flu: Vec3) -> NedAttitude:
    """MAVLink's attitude (Euler, FRD rates, quaternion) of the model's rotation and FLU rates.

    Raises
    ------
    FrameError
        `R_enu_flu` not a proper rotation, or non-finite rates.
    """
    R = swap_frames(check_rotation(R_enu_flu, "R_enu_flu"))
    p, q, r = swap_rates(omega_flu)
    _finite("omega_flu", p, q, r)
    return NedAttitude(*ned_euler(R), p, q, r, quaternion(R))


def model_state(R_ned_frd: Rot9, pqr: Vec3, min_cos_beta: float = MIN_COS_BETA) -> ModelState:
    """The model's angles and angle rates of a proper R_ned_frd and FRD body rates (p, q, r).

    Raises
    ------
    FrameError
        Non-finite rates, or the Euler-rate singularity (see `model_rates`).
    """
    alpha, beta, gamma = model_angles(swap_frames(R_ned_frd))
    alpha_dot, beta_dot, gamma_dot = model_rates(swap_rates(pqr), beta, gamma, min_cos_beta)
    return alpha, beta, gamma, alpha_dot, beta_dot, gamma_dot
