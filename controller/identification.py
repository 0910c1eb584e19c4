"""Online identification of what makes the model's CoM wrong: wire length, mass share, offset.

docs/control.md ("What limits the decay rate: the physics") traces the robust law's slow decay
to ``kappa``: the model computes the CoM ``x_c`` from the IMU tilt and the encoders with a wrong
pendulum length and a wrong share of the masses. This module estimates, while flying, per tilt
axis (world x and y) and with a 1-sigma each:

- the CoM depth ``L_c`` below the pivot [m] (hence the wire length: a longer wire moves every
  body down by the same amount, ``dL_c = d wire_length``),
- the masses' share of the CoM ``S = dx_c/dq_m`` [m/m] (the model's: ``m_mass / M_total``,
  0.222), which maps to ``mass_x``, ``mass_y`` with the rest of the mass as the model has it,
- the CoM offset ``c`` [m]: what must be added to the model's CoM at zero (measured) tilt with
  the masses at their reference (the balance offset of `controller.estimators.BalanceObserver`,
  with an IMU attitude bias folded in).

The model (per axis, small angles)
----------------------------------
Kinematics. The true CoM is ``x_c = L_c p + S e + w + c``, where ``p`` is the tilt that moves
x_c along the axis (``p = (-beta, alpha)`` for (x, y): ``R = Rx(alpha) Ry(beta) Rz(gamma)``
puts the platform at ``(-L sin(beta), L sin(alpha) cos(beta))``; checked on the plant's truth
log), ``e = q_m - q_ref`` the masses' offset from a reference (the model's balancing point) from
the encoders, and ``w`` the model's CoM displacement of the other joints (arm and yaw, at zero
tilt and masses at the reference; `other_com`). ``w`` is not optional in practice: 4 mrad of arm
motion moves the CoM by 0.7 mm, as much as the swing this estimator watches.

Dynamics. The CoM is a nearly free pendulum: the angular momentum about the pivot gives
``M L_c x_c_ddot = -M g x_c - dH_cm/dt`` (``H_cm`` the angular momentum about the CoM), i.e.

    x_c_ddot = -omega^2 x_c + k_m e_ddot,   omega^2 = g / (L_c + delta),

with ``delta = I_cm / (M L_c)`` (16.5 mm on the default platform: the pendulum's equivalent
length exceeds the CoM depth by it) and ``k_m = -Mbar_cm / Mbar_cc`` (-0.0036 x, -0.0069 y) the
masses' only dynamic reach on the swing, both from the model (`PendulumModel`). The arm's own
``dH_cm/dt`` is left to the process noise.

Measurements. The IMU attitude ``p_m = (x_c - S e - w - c) / L_c + n_a`` and gyro
``p_dot_m = (v_c - S e_dot - w_dot) / L_c + n_r``.

Why not the linear regression
-----------------------------
``p_ddot = -a1 p - a2 e_ddot - a3 e - a4`` (a1 = g/L_c, a2 = S/L_c, a3 = g S/L_c^2,
a4 = g c/L_c^2), filtered on both sides by a state-variable filter and solved by least squares,
was tried first on the simulator (``hil simulate``'s plant, the paper's scenario, wire +10 %):
on the exact states it finds L_c within 1 % only once the arm and yaw are still (t > 30 s) and
only with ``w`` as a further regressor; with 1 mrad of attitude noise it gives 13 to 26 m for
an 11 m pendulum. The regressor ``p`` is noisy (errors in variables: the fit is pulled to
``a1 -> 0``), the signal that carries ``a1`` is the CoM swing, 0.15 mrad of tilt here against
1 mrad of noise, and the masses react to that noise (closed loop), so the regressors correlate
with it; delayed-regressor instrumental variables were unstable. The same model as a
state-space one, with the parameters as states (below), has no such bias: the noise is where it
enters, on the measurements.

The estimator
-------------
An extended Kalman filter per axis on ``s = [x_c, v_c, L_c, S, c]`` (Ljung's recursive
prediction-error view of RLS: with no swing states and a linear model it *is* RLS, the
parameters' random walk playing the forgetting factor). Forgetting is a random walk of the
parameters at ``prior_variance / forgetting_time`` per second, applied **only while the motion
excites** (`Identified.excitation` above `excitation_threshold`), and each parameter's variance
is kept at most its prior (bounded covariance). Without excitation ``L_c`` and ``S`` are
not updated at all (they become *consider* states of a Schmidt-Kalman filter: their rows of the
gain are zero, the covariance follows the Joseph form for that gain), since at rest the tilt
only tells ``c / L_c`` and the filter would trade one for the other on noise: at rest the
covariance neither winds up nor shrinks, ``L_c`` and ``S`` do not move, and the rest's
information on ``c`` still counts. (An EKF here and no RLS: see above; the guards are the
ones RLS needs, "no update" and "bounded covariance", both.)
The reported 1-sigma is the filter's, scaled by the innovations' normalized variance (the
residual variance) when that exceeds 1, so a noise figure set too low does not make it
overconfident. Both axes' ``L_c`` estimate the same wire: `Identified.wire_length` is their
inverse-variance mean.

What is identifiable from which motion, and how fast (measured on the simulator, the paper's
scenario, 1 mrad / 2 mrad/s IMU noise, tests/controller/test_identification.py):

- **the arm's move** (known CoM motion ``w``): the tilt's response ``-w / L_c`` gives ``L_c``
  directly; the paper's scenario fixes it within about 1-2 % in the first 30 s,
- **the free swing**: its frequency gives ``L_c + delta`` (slowly: a 1.5 mm CoM swing is 0.15
  mrad of tilt, about a percent per minute of swing under 1 mrad noise),
- **the masses' moves**: the tilt's response ``-S e / L_c`` gives ``S / L_c``, hence ``S``
  (within about 1-2 % after 30 s of the law's own mass motion),
- **rest**: the measured tilt at rest gives ``c`` (the CoM under the pivot), within 0.3 mm.

A wrong arm mass makes ``w`` wrong in proportion and biases ``L_c`` (it is a model error this
estimator does not separate); a gyro bias is not modelled (the attitude bias goes into ``c``).
The IMU latency is matched by delaying the encoder inputs (`delay_samples`).

The filter step of both axes is one function in matrix notation (`_filter_step`) that numba
compiles where it is importable: the 200 Hz loop cannot afford it as numpy. Without numba the
same function runs as numpy (`OnlineIdentifier.compiled` says which); the compile happens at
construction, never in `update`.

Built on: adaptive mass balancing (Kim and Agrawal 2009; Chesi, Gabrielli et al. 2014: the
balance offset from the tilt's response to known mass moves), recursive least squares with
forgetting and its equivalence to Kalman filtering of random-walk parameters (Ljung and
Soderstrom, *Theory and Practice of Recursive Identification*, 1983), persistent excitation and
covariance wind-up (Astrom and Wittenmark, *Adaptive Control*, ch. 2 and 11).
"""

from __future__ import annotations

import functools
import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from controller.com_coordinates import com_coordinates
from controller.dynamics import PlatformDynamics
from controller.errors import GainError
from description.names import NQ, PHI, QM

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

_log = logging.getLogger(__name__)

#: State layout per axis.
_X, _V, _L, _S, _C = range(5)
#: Which roll/pitch entry, with which sign, moves x_c along each world axis: p = (-beta, alpha).
_TILT_INDEX = (1, 0)
_TILT_SIGN = (-1.0, 1.0)


@dataclass(frozen=True)
class PendulumModel:
    """The model's pendulum at an operating point, per world axis (x, y).

    Attributes
    ----------
    com_depth : (2,)
        ``L_c = dx_c/dp`` [m]: CoM depth below the pivot seen by each axis.
    inertia_depth : (2,)
        ``delta = g / omega^2 - L_c`` [m] with ``omega^2`` the tilt frequency, masses held.
    mass_share : (2,)
        ``S = dx_c/dq_m`` [m/m] of each axis's mass.
    coupling : (2,)
        ``k_m = -Mbar_cm / Mbar_cc`` [m/m]: x_c_ddot per mass acceleration.
    gravity
        [m/s^2].
    wire_length
        The model's wire length [m].
    masses : (2,)
        The model's ``mass_x``, ``mass_y`` [kg].
    total_mass
        Everything that hangs [kg].
    """

    com_depth: Vector
    inertia_depth: Vector
    mass_share: Vector
    coupling: Vector
    gravity: float
    wire_length: float
    masses: Vector
    total_mass: float

    @classmethod
    def from_dynamics(cls, dynamics: PlatformDynamics, q: Vector) -> PendulumModel:
        """Linearize `dynamics` at the rest state `q` (12,) (e.g. `equilibrium_state`).

        ``omega^2 = K_pp / M_pp`` per tilt (the gravity stiffness by central differences),
        ``L_c`` and ``S`` from the CoM Jacobian, ``k_m`` from the CoM coordinates.
        """
        q = np.asarray(q, dtype=float)
        M = dynamics.mass_matrix(q)
        Jc = dynamics.com_jacobian(q)
        h = 1e-6
        depth, inertia, share = np.zeros(2), np.zeros(2), np.zeros(2)
        p = dynamics.params
        for ax in range(2):
            j = _TILT_INDEX[ax]
            dq = np.zeros(NQ)
            dq[j] = h
            k_pp = float((dynamics.gravity(q + dq)[j] - dynamics.gravity(q - dq)[j]) / (2 * h))
            depth[ax] = _TILT_SIGN[ax] * float(Jc[ax, j])
            inertia[ax] = p.gravity * float(M[j, j]) / k_pp - depth[ax]
            share[ax] = float(Jc[ax, QM.start + ax])
        cc = com_coordinates(dynamics.compute(q, np.zeros(NQ)), np.zeros(NQ))
        coupling = -np.diag(cc.M_cm) / np.diag(cc.M_cc)
        return cls(
            com_depth=depth,
            inertia_depth=inertia,
            mass_share=share,
            coupling=np.asarray(coupling, dtype=float),
            gravity=float(p.gravity),
            wire_length=float(p.wire_length),
            masses=np.array([p.mass_x, p.mass_y]),
            total_mass=float(p.total_mass),
        )


def other_com(
    dynamics: PlatformDynamics, q: Vector, qdot: Vector, qm_ref: Vector
) -> tuple[Vector, Vector]:
    """The model's CoM displacement ``w`` (2,) [m] and its rate (2,) [m/s] of arm and yaw.

    The world x-y CoM with the tilt zeroed and the masses at `qm_ref` (2,) [m], for joint
    positions `q` and rates `qdot` (12,): ``w = x_c(q0)``, ``w_dot = J_c(q0) qdot0`` with
    ``q0 = q`` but ``phi = 0, q_m = qm_ref`` and ``qdot0 = qdot`` but ``phi_dot = q_m_dot = 0``.
    """
    q0 = np.array(q, dtype=float)
    q0[PHI] = 0.0
    q0[QM] = qm_ref
    v0 = np.array(qdot, dtype=float)
    v0[PHI] = 0.0
    v0[QM] = 0.0
    w = np.asarray(dynamics.com(q0)[:2], dtype=float)
    w_dot = np.asarray(dynamics.com_jacobian(q0)[:2] @ v0, dtype=float)
    return w, w_dot


@dataclass(frozen=True)
class Identified:
    """What `OnlineIdentifier.estimate` returns; every sigma is 1-sigma.

    Attributes
    ----------
    wire_length, wire_length_sigma
        Both axes' CoM depths combined, as the model's wire length plus their change [m].
    com_depth, com_depth_sigma : (2,)
        ``L_c`` per axis [m].
    mass_share, mass_share_sigma : (2,)
        ``S`` per axis [m/m].
    masses, masses_sigma : (2,)
        ``mass_x``, ``mass_y`` [kg] that give ``S`` with the rest of the mass as modelled:
        ``m = S (M - m_model) / (1 - S)``.
    offset, offset_sigma : (2,)
        ``c`` [m]: to be added to the model's CoM.
    com : (2,)
        The CoM now ``x_c`` [m] (world x, y; the filter's state).
    samples
        Updates taken.
    excited
        Updates during which the motion excited (forgetting on).
    excitation
        The motion's RMS speed now [m/s] (`OnlineIdentifier`).
    residual_ratio
        Normalized innovation variance (about 1 when the noise figures are right); the sigmas
        above are scaled by its square root when it exceeds 1.
    """

    wire_length: float
    wire_length_sigma: float
    com_depth: Vector
    com_depth_sigma: Vector
    mass_share: Vector
    mass_share_sigma: Vector
    masses: Vector
    masses_sigma: Vector
    offset: Vector
    offset_sigma: Vector
    com: Vector
    samples: int
    excited: int
    excitation: float
    residual_ratio: float


class OnlineIdentifier:
    """EKF per tilt axis on ``[x_c, v_c, L_c, S, c]`` (module docstring: the model, the filter).

    Parameters
    ----------
    model
        The model's pendulum at the operating point (`PendulumModel.from_dynamics`): the prior
        and ``delta``, ``k_m``.
    sample_period
        Time between updates [s].
    attitude_noise, rate_noise
        IMU white noise per sample, 1-sigma [rad], [rad/s].
    swing_noise
        Spectral density (sqrt) of what the CoM model leaves out (the arm's own angular
        momentum, coupling) [m/s^2/sqrt(Hz)].
    length_sigma, share_sigma, offset_sigma
        Prior 1-sigma of ``L_c`` [m], ``S`` [m/m], ``c`` [m]; each parameter's variance is kept
        at most this squared.
    forgetting_time
        While excited, each parameter's variance grows back to its prior in this time [s]
        without information (the random walk that plays RLS's forgetting factor).
    excitation_threshold
        Forgetting only while `Identified.excitation` exceeds this [m/s].
    excitation_time
        Time constant of the excitation's running mean square [s].
    delay_samples
        The IMU's latency in samples: the encoder inputs are delayed by as many updates.
    compiled
        Run the filter step compiled by numba where numba is importable (`compiled` says
        whether it is); False runs the same function as plain numpy.
    """

    def __init__(
        self,
        model: PendulumModel,
        sample_period: float,
        *,
        attitude_noise: float = 1e-3,
        rate_noise: float = 2e-3,
        swing_noise: float = 1e-3,
        length_sigma: float = 1.0,
        share_sigma: float = 0.05,
        offset_sigma: float = 0.05,
        forgetting_time: float = 300.0,
        excitation_threshold: float = 0.01,
        excitation_time: float = 5.0,
        delay_samples: int = 0,
        compiled: bool = True,
    ) -> None:
        figures = {
            "sample_period": sample_period,
            "attitude_noise": attitude_noise,
            "rate_noise": rate_noise,
            "swing_noise": swing_noise,
            "length_sigma": length_sigma,
            "share_sigma": share_sigma,
            "offset_sigma": offset_sigma,
            "forgetting_time": forgetting_time,
            "excitation_time": excitation_time,
        }
        for name, v in figures.items():
            if not math.isfinite(v) or v <= 0:
                raise GainError(f"identification {name} must be positive and finite, got {v!r}")
        if not math.isfinite(excitation_threshold) or excitation_threshold < 0:
            raise GainError(
                f"identification excitation_threshold must be >= 0, got {excitation_threshold!r}"
            )
        if delay_samples < 0:
            raise GainError(f"identification delay_samples must be >= 0, got {delay_samples!r}")
        self.model = model
        self.dt = float(sample_period)
        self._R = np.diag([attitude_noise**2, rate_noise**2])
        self._prior_var = np.array([length_sigma, share_sigma, offset_sigma]) ** 2
        self._exc_gain = self.dt / excitation_time
        self._delay = int(delay_samples)
        forget = math.sqrt(1.0 + self.dt / forgetting_time)
        self._figures = _Figures(
            R=self._R,
            q_swing=swing_noise**2 * self.dt,
            forget=np.array([1.0, 1.0, forget, forget, forget]),
            prior_var=self._prior_var,
            com_depth=np.array(model.com_depth, dtype=float),
            inertia_depth=np.array(model.inertia_depth, dtype=float),
            coupling=np.array(model.coupling, dtype=float),
            dt=self.dt,
            gravity=float(model.gravity),
            exc_gain=self._exc_gain,
            threshold2=float(excitation_threshold) ** 2,
        )
        self._step: Callable[..., tuple[float, bool, float]] = (
            _step_function() if compiled else _filter_step
        )
        self.compiled = self._step is not _filter_step
        self.reset()
        # the compiled step's first call compiles it (or loads it from numba's cache): here,
        # not in the control loop
        z = np.zeros(2)
        self._step(self.s.copy(), self.P.copy(), z, z, z, z, z, z, z, 0.0, self._figures)

    def reset(self) -> None:
        """Back to the prior; the next update starts the swing states from its measurement."""
        m = self.model
        self.s = np.zeros((2, 5))
        self.s[:, _L] = m.com_depth
        self.s[:, _S] = m.mass_share
        self.P = np.zeros((2, 5, 5))
        for ax in range(2):
            self.P[ax] = np.diag([0.0, 0.0, *self._prior_var])
        self.started = False
        self.samples = 0
        self.excited = 0
        self._ms_speed = 0.0
        self._nis = 1.0  # running mean of the normalized innovation squared, per measurement
        self._inputs: deque[tuple[Vector, ...]] = deque()

    def restart_swing(self) -> None:
        """After a gap in the samples: the next update starts the swing states from its
        measurement again; the parameters ``L_c``, ``S``, ``c`` and their covariance are kept
        (their correlation with the old swing states is dropped)."""
        self.P[:, :_L, :] = 0.0
        self.P[:, :, :_L] = 0.0
        self.started = False
        self._inputs.clear()

    def use_compiled(self) -> bool:
        """Switch to the filter step compiled by numba, where numba is importable; returns
        `compiled`.

        The first call in a process compiles the step (or loads it from numba's cache):
        seconds, so a caller that must not wait calls it where it may (`hil.daemon.identifier`
        does it in a thread of its own). The estimates are the same either way.
        """
        step = _step_function()
        if step is not _filter_step and not self.compiled:
            z = np.zeros(2)
            step(self.s.copy(), self.P.copy(), z, z, z, z, z, z, z, 0.0, self._figures)
            self._step = step
            self.compiled = True
        return self.compiled

    def update(
        self,
        phi: Vector,
        phi_dot: Vector,
        e: Vector,
        e_dot: Vector,
        e_ddot: Vector,
        w: Vector | None = None,
        w_dot: Vector | None = None,
    ) -> None:
        """Take one sample and advance the state by the sample period.

        Parameters
        ----------
        phi, phi_dot : (2,)
            The IMU's roll and pitch (alpha, beta) [rad] and their rates [rad/s].
        e, e_dot, e_ddot : (2,)
            The masses' offset from the reference [m] (encoders), its rate [m/s] and
            acceleration [m/s^2] (the commanded one will do).
        w, w_dot : (2,), optional
            The model's CoM displacement of arm and yaw [m] and its rate [m/s]
            (`other_com`); zero when not given.
        """
        # copies: the delay line keeps them past the caller's next write, and the compiled
        # step is specialized for writable C-contiguous float64 arrays only
        inputs: tuple[Vector, ...] = (
            _vector(e),
            _vector(e_dot),
            _vector(e_ddot),
            np.zeros(2) if w is None else _vector(w),
            np.zeros(2) if w_dot is None else _vector(w_dot),
        )
        if self._delay:
            self._inputs.append(inputs)
            if len(self._inputs) <= self._delay:
                return
            inputs = self._inputs.popleft()
        phi, phi_dot = _vector(phi), _vector(phi_dot)
        if not self.started:
            self._start(phi, phi_dot, *inputs)
        self.samples += 1
        ms_speed, excited, nis = self._step(
            self.s, self.P, phi, phi_dot, *inputs, self._ms_speed, self._figures
        )
        self._ms_speed = float(ms_speed)  # numpy scalars from the plain step: plain floats
        self.excited += bool(excited)
        self._nis += self._exc_gain * (float(nis) - self._nis)

    def _start(
        self,
        phi: Vector,
        phi_dot: Vector,
        e: Vector,
        e_dot: Vector,
        e_ddot: Vector,
        w: Vector,
        w_dot: Vector,
    ) -> None:
        """The swing states from the first measurement, with c = 0."""
        s, P = self.s, self.P
        p = np.array([_TILT_SIGN[ax] * phi[_TILT_INDEX[ax]] for ax in range(2)])
        p_dot = np.array([_TILT_SIGN[ax] * phi_dot[_TILT_INDEX[ax]] for ax in range(2)])
        s[:, _X] = s[:, _L] * p + s[:, _S] * e + w
        s[:, _V] = s[:, _L] * p_dot + s[:, _S] * e_dot + w_dot
        P[:, _X, _X] = s[:, _L] ** 2 * self._R[0, 0] + self._prior_var[2] + 1e-6
        P[:, _V, _V] = s[:, _L] ** 2 * self._R[1, 1] + 1e-6
        self.started = True

    def estimate(self) -> Identified:
        """The estimates now, with their 1-sigma (`Identified`)."""
        m = self.model
        ratio = max(1.0, self._nis)
        sig = np.sqrt(np.diagonal(self.P, axis1=1, axis2=2) * ratio)
        L, S, c = self.s[:, _L].copy(), self.s[:, _S].copy(), self.s[:, _C].copy()
        w = 1.0 / sig[:, _L] ** 2
        change = float(np.sum(w * (L - m.com_depth)) / np.sum(w))
        rest = m.total_mass - m.masses
        masses = S * rest / (1.0 - S)
        return Identified(
            wire_length=m.wire_length + change,
            wire_length_sigma=float(1.0 / np.sqrt(np.sum(w))),
            com_depth=L,
            com_depth_sigma=sig[:, _L].copy(),
            mass_share=S,
            mass_share_sigma=sig[:, _S].copy(),
            masses=masses,
            masses_sigma=rest * sig[:, _S] / (1.0 - S) ** 2,
            offset=c,
            offset_sigma=sig[:, _C].copy(),
            com=self.s[:, _X].copy(),
            samples=self.samples,
            excited=self.excited,
            excitation=math.sqrt(self._ms_speed),
            residual_ratio=float(self._nis),
        )


class _Figures(NamedTuple):
    """What the filter step reads besides the state: the noise figures and the model's pendulum."""

    R: Matrix  # (2, 2) measurement noise covariance [rad^2, (rad/s)^2]
    q_swing: float  # the swing's process noise per sample, on v_c [(m/s)^2]
    forget: Vector  # (5,) the random walk per excited sample, as a scale of the state's sigma
    prior_var: Vector  # (3,) the parameters' prior variances, their upper bounds
    com_depth: Vector  # (2,) the model's L_c [m] (with inertia_depth: delta = I_cm / (M L_c))
    inertia_depth: Vector  # (2,) the model's delta [m]
    coupling: Vector  # (2,) k_m [m/m]
    dt: float  # [s]
    gravity: float  # [m/s^2]
    exc_gain: float  # the excitation's running mean square: gain per sample
    threshold2: float  # excited above this mean square speed [m^2/s^2]


def _vector(x: Vector) -> Vector:
    """`x` as a new writable C-contiguous float64 array."""
    return np.array(x, dtype=np.float64, order="C")


def _filter_step(
    s: Matrix,
    P: NDArray[np.float64],
    phi: Vector,
    phi_dot: Vector,
    e: Vector,
    e_dot: Vector,
    e_ddot: Vector,
    w: Vector,
    w_dot: Vector,
    ms_speed: float,
    f: _Figures,
) -> tuple[float, bool, float]:
    """One update of both axes' filters, in place on ``s`` (2, 5) and ``P`` (2, 5, 5).

    The measurement update at this sample, then the prediction over ``f.dt`` (the module
    docstring: the model, the filter). The inputs are update's (the encoders' already delayed).
    Returns the excitation's new running mean square speed, whether it excites (forgetting
    on, ``L_c`` and ``S`` updated) and the normalized innovation squared per measurement.

    Written for numba's nopython mode as much as for numpy: one function, compiled or not
    (`_step_function`).
    """
    # excitation: the running mean square of the masses', the arm's and the CoM's speeds
    speed2 = 0.0
    for ax in range(2):
        speed2 = max(speed2, e_dot[ax] ** 2 + w_dot[ax] ** 2 + s[ax, _V] ** 2)
    ms_speed += f.exc_gain * (speed2 - ms_speed)
    excited = ms_speed > f.threshold2
    eye = np.eye(5)
    nis = 0.0
    for ax in range(2):
        x, Pa = s[ax], P[ax]
        # measurement update: the tilt and its rate along this axis, p = (-beta, alpha)
        z = np.array(
            [_TILT_SIGN[ax] * phi[_TILT_INDEX[ax]], _TILT_SIGN[ax] * phi_dot[_TILT_INDEX[ax]]]
        )
        L, S = x[_L], x[_S]
        h = np.array(
            [(x[_X] - S * e[ax] - w[ax] - x[_C]) / L, (x[_V] - S * e_dot[ax] - w_dot[ax]) / L]
        )
        H = np.zeros((2, 5))
        H[0, _X] = 1.0 / L
        H[0, _L] = -h[0] / L
        H[0, _S] = -e[ax] / L
        H[0, _C] = -1.0 / L
        H[1, _V] = 1.0 / L
        H[1, _L] = -h[1] / L
        H[1, _S] = -e_dot[ax] / L
        r = z - h
        PHt = Pa @ H.T
        Sinv = np.linalg.inv(H @ PHt + f.R)
        K = PHt @ Sinv
        if excited:
            Pa[:] = Pa - K @ H @ Pa
        else:  # L_c and S held (consider states, Schmidt): the Joseph form for the gain used
            K[_L] = 0.0
            K[_S] = 0.0
            A = eye - K @ H
            Pa[:] = A @ Pa @ A.T + K @ f.R @ K.T
        x += K @ r
        nis += r @ Sinv @ r
        # prediction over the sample period
        xc, v, L = x[_X], x[_V], x[_L]
        delta_depth = f.inertia_depth[ax] * f.com_depth[ax]  # delta L_c, fixed by the model
        leq = L + delta_depth / L
        w2 = f.gravity / leq
        F = eye.copy()
        F[_X, _V] = f.dt
        F[_V, _X] = -w2 * f.dt
        F[_V, _L] = f.gravity * xc * (1.0 - delta_depth / L**2) / leq**2 * f.dt
        # semi-implicit Euler: the rate from the advanced position (a swing's energy neither
        # grows nor decays by the integration); F is the explicit step's Jacobian
        x[_X] = xc + f.dt * v
        x[_V] = v + f.dt * (-w2 * x[_X] + f.coupling[ax] * e_ddot[ax])
        Pa[:] = F @ Pa @ F.T
        Pa[_V, _V] += f.q_swing
        if excited:  # RLS's forgetting, on the parameters only
            Pa *= np.outer(f.forget, f.forget)
        # bounded covariance: no parameter more uncertain than its prior
        bound = np.ones(5)
        bound[2:] = np.sqrt(np.minimum(1.0, f.prior_var / np.maximum(np.diag(Pa)[2:], 1e-300)))
        Pa *= np.outer(bound, bound)
        Pa[:] = 0.5 * (Pa + Pa.T)
    return ms_speed, excited, nis / 4.0


@functools.cache
def _step_function() -> Callable[..., tuple[float, bool, float]]:
    """`_filter_step` compiled by numba, or itself where numba is missing.

    The compiled code is cached on disk (``__pycache__`` beside this file, else the user's
    cache directory, or ``NUMBA_CACHE_DIR``), so that a later process loads it instead of
    compiling it again.
    """
    try:
        import numba
    except ImportError:
        _log.warning("numba is not importable: the identification filter runs as plain numpy")
        return _filter_step
    try:
        step: Callable[..., tuple[float, bool, float]] = numba.njit(cache=True)(_filter_step)
    except RuntimeError as exc:  # no writable cache directory (read-only install and home)
        _log.warning("identification filter: %s; numba compiles it at each start", exc)
        step = numba.njit(cache=False)(_filter_step)
    return step
