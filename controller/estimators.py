"""Estimators in front of the robust law: platform attitude from the IMU, and the balance offset.

Neither is in the paper, which assumes exact states and an exact model. Both are written as
continuous-time observers ``z_dot = f(z, inputs)`` integrated by the caller's period (explicit
Euler; at 200 Hz the fastest observer pole, a few rad/s, is far inside its stability region), so
that `controller.robust_tuning` can linearize the loop with them in it.

`AttitudeObserver`
    A steady-state Kalman filter per tilt axis on ``s = [phi, phi_dot, d]`` [rad, rad/s,
    rad/s^2]: ``phi_ddot = a_model + d``, where ``a_model`` is the model's roll/pitch
    acceleration under the command being applied (the masses' and arm's reactions are known to
    the controller) and ``d`` a random-walk disturbance that absorbs the model's error (wire
    length, masses, latency). It measures the IMU attitude and the gyro rates. With ``d`` in
    the state, the estimate has no steady-state offset from the measurement whatever the model
    error, so the law's equilibrium is the one of the measured attitude.
`SwingEstimator`
    A narrow-band observer of the CoM swing in the yaw frame: a harmonic oscillator at the
    swing's frequency, ``x_dot = v + k (x_m - x)``, ``v_dot = -omega^2 x + k (v_m - v)``,
    fed with the law's CoM position and velocity. A swing at omega passes without lag or loss;
    noise passes only within the band k around it, so its amplitude ``hypot(x, v / omega)`` is
    what the law's switches read (deadband, swing mode). The innovations' variance gives the
    estimate's own noise floor.
`BalanceObserver`
    A first-order low-pass of the model's CoM position x_c, expressed in the yaw frame: at rest
    the true CoM hangs under the suspension point, so whatever x_c the model computes at rest
    is the model's CoM error. Its estimate ``b`` moves the law's CoM origin and, through the
    model's CoM sensitivity to the masses, the balancing mass position (`controller.robust`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controller.errors import GainError

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


def kalman_gain(
    attitude_noise: float,
    rate_noise: float,
    sample_period: float,
    accel_noise: float,
    disturbance_rate: float,
) -> Matrix:
    """Steady-state Kalman-Bucy gain L (3, 2) of one tilt axis.

    Parameters
    ----------
    attitude_noise
        1-sigma white noise of one attitude sample [rad].
    rate_noise
        1-sigma white noise of one gyro sample [rad/s].
    sample_period
        Time between samples [s]; a sample noise sigma becomes the spectral density
        ``sigma^2 * sample_period``.
    accel_noise
        Spectral density (sqrt) of the unmodelled acceleration [rad/s^2/sqrt(Hz)].
    disturbance_rate
        Spectral density (sqrt) of the disturbance's random walk [rad/s^3/sqrt(Hz)].

    Returns
    -------
    L : (3, 2)
        ``s_dot = A s + b a_model + L (y - C s)`` with ``y = [phi, phi_dot]``. A new array;
        the Riccati equation is solved once per set of figures in a process (a campaign
        builds a controller per run with the same ones).
    """
    figures = (attitude_noise, rate_noise, sample_period, accel_noise, disturbance_rate)
    for name, v in zip(
        ("attitude_noise", "rate_noise", "sample_period", "accel_noise", "disturbance_rate"),
        figures,
        strict=True,
    ):
        if not np.isfinite(v) or v <= 0:
            raise GainError(f"estimator {name} must be positive and finite, got {v!r}")
    return np.array(_steady_state_gain(*(float(v) for v in figures)))


@functools.lru_cache(maxsize=64)
def _steady_state_gain(
    attitude_noise: float,
    rate_noise: float,
    sample_period: float,
    accel_noise: float,
    disturbance_rate: float,
) -> tuple[tuple[float, ...], ...]:
    """`kalman_gain`'s L (3, 2) as rows of floats, for figures already checked."""
    from scipy.linalg import solve_continuous_are

    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    Q = np.diag([0.0, accel_noise**2, disturbance_rate**2])
    R = np.diag([attitude_noise**2, rate_noise**2]) * sample_period
    P = solve_continuous_are(A.T, C.T, Q, R)
    L = np.asarray(P @ C.T @ np.linalg.inv(R), dtype=float)
    return tuple(tuple(row) for row in L.tolist())


@dataclass
class AttitudeObserver:
    """Roll/pitch estimate from IMU attitude and gyro with the model's acceleration.

    Attributes
    ----------
    L : (3, 2)
        Observer gain (`kalman_gain`), the same on both axes; fixed once created (its entries
        are kept as floats for `derivative_xy`).
    s : (3, 2)
        State per axis (columns roll, pitch): phi [rad], phi_dot [rad/s], d [rad/s^2].
    started
        False until the first measurement initialises the state.
    """

    L: Matrix
    s: Matrix
    started: bool = False
    _L_rows: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._L_rows = tuple(tuple(row) for row in np.asarray(self.L, dtype=float).tolist())

    @classmethod
    def with_gain(cls, L: Matrix) -> AttitudeObserver:
        return cls(L=np.asarray(L, dtype=float), s=np.zeros((3, 2)))

    def reset(self) -> None:
        """Forget the state; the next `start` takes the measurement as it is."""
        self.s[:] = 0.0
        self.started = False

    def start(self, phi: Vector, phi_dot: Vector) -> None:
        """Initialise from a measurement (2,) each, with no disturbance."""
        self.s[0] = phi
        self.s[1] = phi_dot
        self.s[2] = 0.0
        self.started = True

    def derivative(self, phi_m: Vector, phi_dot_m: Vector, a_model: Vector) -> Matrix:
        """ds/dt (3, 2) for measurements `phi_m`, `phi_dot_m` (2,) and model acceleration (2,)."""
        (p0, p1), (r0, r1), (a0, a1) = (
            np.asarray(x, dtype=float).tolist() for x in (phi_m, phi_dot_m, a_model)
        )
        return np.array(self.derivative_xy(p0, p1, r0, r1, a0, a1)).reshape(2, 3).T

    def derivative_xy(
        self,
        p0: float,
        p1: float,
        r0: float,
        r1: float,
        a0: float,
        a1: float,
        s_rows: Sequence[Sequence[float]] | None = None,
    ) -> list[float]:
        """`derivative` on Python floats, axis-major: [phi, phi_dot, d] of roll, then of pitch.

        Measured attitude (p0, p1) [rad], rates (r0, r1) [rad/s], model acceleration (a0, a1)
        [rad/s^2]: ``s_dot = [phi_dot, a + d, 0] + L [phi_m - phi, phi_dot_m - phi_dot]``.
        `s_rows` is the state as ``s.tolist()`` gives it, when the caller has read it already.
        """
        (l00, l01), (l10, l11), (l20, l21) = self._L_rows
        (s00, s01), (s10, s11), (s20, s21) = self.s.tolist() if s_rows is None else s_rows
        i0, j0 = p0 - s00, r0 - s10  # innovations of roll: attitude, rate
        i1, j1 = p1 - s01, r1 - s11
        return [
            l00 * i0 + l01 * j0 + s10,
            l10 * i0 + l11 * j0 + (a0 + s20),
            l20 * i0 + l21 * j0,
            l00 * i1 + l01 * j1 + s11,
            l10 * i1 + l11 * j1 + (a1 + s21),
            l20 * i1 + l21 * j1,
        ]

    def step(self, dt: float, phi_m: Vector, phi_dot_m: Vector, a_model: Vector) -> None:
        """Advance the state by `dt` [s] (explicit Euler)."""
        self.s += dt * self.derivative(phi_m, phi_dot_m, a_model)


@dataclass
class BalanceObserver:
    """Low-pass estimate ``b`` (2,) [m] of the model's CoM error, in the yaw frame.

    ``b_dot = (R(gamma)^T x_c - b) / tau``: at rest the true CoM is under the pivot, so the
    model's x_c at rest is its error. Rotating into the yaw frame keeps ``b`` attached to the
    platform, where the error lives (a heavier arm, a misplaced rail), when the yaw target moves.

    Attributes
    ----------
    tau
        Time constant [s].
    b : (2,)
        The estimate [m].
    limit
        |b| per axis is kept within this [m]; each step that needed it is counted in
        `clamped` (an error this large is a wrong model, not a balance offset).
    """

    tau: float
    b: Vector
    limit: float
    clamped: int = 0

    @classmethod
    def create(cls, tau: float, limit: float) -> BalanceObserver:
        if not np.isfinite(tau) or tau <= 0:
            raise GainError(f"balance estimator tau must be positive, got {tau!r}")
        return cls(tau=float(tau), b=np.zeros(2), limit=float(limit))

    def derivative(self, xc_yaw: Vector) -> Vector:
        """db/dt (2,) [m/s] for the model's CoM `xc_yaw` (2,) [m] in the yaw frame."""
        return np.asarray((xc_yaw - self.b) / self.tau)

    def step(self, dt: float, xc_yaw: Vector) -> None:
        """Advance by `dt` [s]; clamp to `limit` and count (on Python floats: two axes)."""
        x0, x1 = np.asarray(xc_yaw, dtype=float).tolist()
        self.step_xy(dt, x0, x1)

    def step_xy(
        self, dt: float, x0: float, x1: float, b0: float | None = None, b1: float = 0.0
    ) -> None:
        """`step` for the model's CoM (x0, x1) [m] in the yaw frame, given as floats.

        (b0, b1) is the estimate now as floats, when the caller has read it already.
        """
        if b0 is None:
            b0, b1 = self.b.tolist()
        tau, lim = self.tau, self.limit
        b0 = b0 + dt * ((x0 - b0) / tau)
        b1 = b1 + dt * ((x1 - b1) / tau)
        if abs(b0) > lim or abs(b1) > lim:
            self.clamped += 1
            b0, b1 = min(max(b0, -lim), lim), min(max(b1, -lim), lim)
        self.b[0], self.b[1] = b0, b1


@dataclass
class SwingEstimator:
    """Narrow-band estimate of the CoM swing per yaw-frame axis, with its noise floor.

    Attributes
    ----------
    omega
        The swing's angular frequency the oscillator runs at [rad/s] (``sqrt(g / L_c)``).
    k
        Bandwidth: how fast the estimate follows the measurement [1/s]; noise outside about
        +-k of omega is cut.
    tau_noise
        Time constant of the innovations' variance estimate [s].
    h : (2, 2)
        State: row 0 the CoM position x [m], row 1 its velocity v [m/s], columns the axes.
    noise : (2,)
        Variance of one sample's innovation per axis, ``(x_m - x)^2 + ((v_m - v) / omega)^2``
        low-passed over `tau_noise` [m^2].
    """

    omega: float
    k: float
    tau_noise: float = 10.0
    h: Matrix = field(default_factory=lambda: np.zeros((2, 2)))
    noise: Vector = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        for name in ("omega", "k", "tau_noise"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise GainError(f"swing estimator {name} must be positive, got {v!r}")
        self._A = np.array([[-self.k, 1.0], [-(self.omega**2), -self.k]])

    def amplitude(self) -> Vector:
        """The swing's amplitude per axis ``hypot(x, v / omega)`` (2,) [m]."""
        return np.asarray(np.hypot(self.h[0], self.h[1] / self.omega))

    def floor(self, dt: float) -> Vector:
        """The amplitude estimate's own noise, 1 sigma per axis (2,) [m].

        For white innovations of variance ``noise`` per sample of `dt` [s], each of x and
        v / omega carries ``k dt noise / 2`` of it, so the amplitude carries ``sqrt(k dt noise)``.
        """
        return np.asarray(np.sqrt(self.k * dt * self.noise))

    def derivative(self, x_m: Vector, v_m: Vector) -> Matrix:
        """dh/dt (2, 2) for the measured CoM position `x_m` and velocity `v_m` (2,) each."""
        return np.asarray(self._A @ self.h + self.k * np.array((x_m, v_m)))

    def step(self, dt: float, x_m: Vector, v_m: Vector) -> None:
        """Advance the state and the innovations' variance by `dt` [s] (explicit Euler)."""
        innovation = np.hypot(x_m - self.h[0], (v_m - self.h[1]) / self.omega)
        self.noise += dt * (innovation**2 - self.noise) / self.tau_noise
        self.h += dt * self.derivative(x_m, v_m)

    def reset(self) -> None:
        """Forget the swing (the noise estimate is kept: the sensor is the same)."""
        self.h[:] = 0.0


def yaw_rotation(gamma: float) -> Matrix:
    """R(gamma) (2, 2): yaw frame to world x-y."""
    c, s = np.cos(gamma), np.sin(gamma)
    return np.array([[c, -s], [s, c]])
