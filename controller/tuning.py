"""Gain design from the closed loop linearized at the equilibrium (the documented procedure).

The closed loop is the controller's own model driven by the controller: state x = (q, qdot)
(24,), ``xdot = (qdot, FD(q, qdot, B u(q, qdot)))``. Its Jacobian at the equilibrium (level
platform, masses at q_m*, arm and yaw at their targets, at rest) is taken by central
differences; the slowest decay rate is ``-max Re(eig)`` [1/s].

Procedure (what `hil tune` runs, and where the defaults in ``config/example.toml`` come from):

1. Yaw and arm: critically damped PD, ``K = w^2``, ``D = 2 w``; ``w = 1`` rad/s for yaw and for
   joints 1 and 2, which carry the arm's weight out (the arm reaches its target in about 6 s,
   which keeps the masses' transient 0.2 m off the end stops), ``w = 5`` rad/s for joints 3-7
   (held stiff, so that the command's torque resolution leaves them no dead band).
2. ``pfl`` (and the ``pfl`` term of ``pfl-pd``): place the roll/pitch poles of
   ``M_phiphi phi_ddot + D_phi phi_dot + K_phi phi = 0`` at natural frequency ``w_phi`` and
   damping ``zeta_phi`` using the model's M_phiphi at the equilibrium.
3. ``proposed``: maximize the slowest decay rate over (D, D_c, K_c, D_m, K_m) by Nelder-Mead on
   their logarithms from a fixed start, with the theorem's time-scale separation imposed as
   ``min(D_c, K_c) >= separation * max(D_m, K_m)``; ties on the flat top of that landscape are
   broken towards a smaller ``D K_c`` (the gain from an attitude error to a mass acceleration,
   which sets how much IMU noise reaches the drives).
4. ``pfl-pd`` reuses the proposed law's D_m, K_m and ``com-only`` its ``D D_c`` and ``D K_c``, so
   that each variation differs from the proposed law only by what the paper changes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.damping import DampingController, OutputGains, Targets
from controller.dynamics import PlatformDynamics
from controller.equilibrium import equilibrium_state
from controller.errors import ControllerError
from controller.gains import ARM_OMEGA, YAW_OMEGA, pd_for
from controller.laws import MassLaw
from controller.pfl import B
from controller.registry import make_law
from description.names import NQ, PHI

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

PROPOSED_GAINS = ("D", "D_c", "K_c", "D_m", "K_m")


def closed_loop_matrix(controller: DampingController, h: float = 1e-6) -> Matrix:
    """A (24, 24): the closed loop linearized at the controller's target equilibrium."""
    tg = controller.targets
    q_eq = equilibrium_state(tg.qm_star, tg.qr_des, tg.gamma_des)
    x_eq = np.concatenate([q_eq, np.zeros(NQ)])
    dyn = controller.dynamics

    def f(x: Vector) -> Vector:
        q, v = x[:NQ], x[NQ:]
        u = controller.update(0.0, 0.0, q, v).u_raw
        return np.concatenate([v, dyn.forward_dynamics(q, v, B @ u)])

    n = 2 * NQ
    A = np.zeros((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        A[:, i] = (f(x_eq + e) - f(x_eq - e)) / (2 * h)
    return A


def decay_rate(A: Matrix) -> float:
    """Slowest exponential decay rate ``-max Re(eig(A))`` [1/s]; <= 0 means not stable."""
    return float(-np.max(np.linalg.eigvals(A).real))


def slowest_modes(A: Matrix, count: int = 4) -> NDArray[np.complex128]:
    """The `count` eigenvalues of A with the largest real part."""
    ev = np.asarray(np.linalg.eigvals(A), dtype=np.complex128)
    return ev[np.argsort(-ev.real)][:count]


def default_output_gains(
    omega_gamma: float = YAW_OMEGA,
    omega_r: tuple[float, ...] = ARM_OMEGA,
) -> OutputGains:
    """Step 1: critically damped yaw and arm, per joint."""
    dg, kg = pd_for(omega_gamma)
    pairs = [pd_for(w) for w in omega_r]
    return OutputGains(
        D_gamma=dg,
        K_gamma=kg,
        D_r=np.array([d for d, _ in pairs]),
        K_r=np.array([k for _, k in pairs]),
    )


def phi_pole_placement(
    dynamics: PlatformDynamics, targets: Targets, omega: float = 1.0, zeta: float = 0.7
) -> dict[str, list[float]]:
    """Step 2: D_phi, K_phi [N m s, N m] from the model's M_phiphi at the equilibrium."""
    q_eq = equilibrium_state(targets.qm_star, targets.qr_des, targets.gamma_des)
    m_phi = np.diag(dynamics.mass_matrix(q_eq)[PHI, PHI])
    return {
        "D_phi": [float(2.0 * zeta * omega * m) for m in m_phi],
        "K_phi": [float(omega**2 * m) for m in m_phi],
    }


@dataclass(frozen=True)
class TuneResult:
    """Outcome of `tune_proposed`.

    Attributes
    ----------
    gains
        The five gains of the proposed law (scalars, the same on both axes).
    rate
        Slowest decay rate of the linearized closed loop [1/s].
    evaluations
        Closed-loop linearizations the search used.
    """

    gains: dict[str, float]
    rate: float
    evaluations: int


def tune_proposed(
    dynamics: PlatformDynamics,
    targets: Targets,
    output_gains: OutputGains,
    separation: float = 10.0,
    start: tuple[float, ...] = (2.0, 100.0, 4e3, 4.0, 2.0),
    max_evaluations: int = 600,
    noise_weight: float = 0.01,
    progress: Callable[[int, float], None] | None = None,
) -> TuneResult:
    """Step 3: maximize the slowest decay of the proposed law (see the module docstring)."""
    from scipy.optimize import minimize

    if separation < 1:
        raise ControllerError("separation must be >= 1")
    count = 0
    best = (-np.inf, np.log(np.asarray(start)))

    def rate_of(logg: Vector) -> float:
        gains = dict(zip(PROPOSED_GAINS, np.exp(logg), strict=True))
        law = make_law("proposed", {k: float(v) for k, v in gains.items()})
        ctrl = DampingController(dynamics, law, output_gains, targets)
        return decay_rate(closed_loop_matrix(ctrl))

    def objective(logg: Vector) -> float:
        nonlocal count, best
        count += 1
        g = dict(zip(PROPOSED_GAINS, np.exp(logg), strict=True))
        gap = np.log(separation * max(g["D_m"], g["K_m"])) - np.log(min(g["D_c"], g["K_c"]))
        penalty = 10.0 * max(0.0, float(gap) + 1e-6)
        try:
            rate = rate_of(logg) if penalty == 0.0 else 0.0
        except ControllerError:
            rate = 0.0
        if penalty == 0.0 and rate > best[0]:
            best = (rate, logg.copy())
        if progress is not None:
            progress(count, max(best[0], 0.0))
        return -rate + penalty + noise_weight * float(logg[0] + logg[2])

    x0 = np.log(np.asarray(start, dtype=float))
    res = minimize(
        objective,
        x0,
        method="Nelder-Mead",
        options={"maxfev": max_evaluations, "xatol": 1e-3, "fatol": 1e-6},
    )
    logg = res.x
    g = dict(zip(PROPOSED_GAINS, np.exp(logg), strict=True))
    feasible = min(g["D_c"], g["K_c"]) >= separation * max(g["D_m"], g["K_m"]) * (1 - 1e-9)
    if not feasible:
        logg = best[1]
    gains = {k: float(v) for k, v in zip(PROPOSED_GAINS, np.exp(logg), strict=True)}
    return TuneResult(gains=gains, rate=rate_of(logg), evaluations=count)


def linearized_rate(
    dynamics: PlatformDynamics, law: MassLaw, output_gains: OutputGains, targets: Targets
) -> float:
    """Slowest decay rate [1/s] of `law` linearized at `targets`' equilibrium."""
    return decay_rate(closed_loop_matrix(DampingController(dynamics, law, output_gains, targets)))
