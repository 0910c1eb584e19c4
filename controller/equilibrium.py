"""The balancing point q_m*: where the masses cancel the arm's gravity on a level platform."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from controller.dynamics import PlatformDynamics
from controller.errors import EquilibriumError
from description.names import NQ, PHI, QM, QR, YAW

Vector = NDArray[np.float64]


def equilibrium_state(qm: Vector, qr: Vector, gamma: float = 0.0) -> Vector:
    """q (12,) with a level platform (phi = 0), yaw `gamma`, masses `qm` and arm `qr`."""
    q = np.zeros(NQ)
    q[YAW] = gamma
    q[QM] = qm
    q[QR] = qr
    return q


def balancing_mass_position(
    dynamics: PlatformDynamics,
    qr_des: Vector,
    gamma: float = 0.0,
    tol: float = 1e-12,
    max_iter: int = 20,
) -> Vector:
    """Solve ``g_phi(phi=0, gamma, q_m, q_r_des) = 0`` for q_m (2,) [m] by Newton's method.

    At phi = 0 the roll/pitch gravity torque is affine in q_m (the masses slide in the
    platform plane), so Newton ends in one or two steps; the Jacobian is taken by central
    differences because pinocchio gives g itself, not its derivative.

    Raises
    ------
    EquilibriumError
        If the solution lies outside the rails (|q_m| > rail_travel), or does not converge.
    """
    qr = np.asarray(qr_des, dtype=float)
    qm = np.zeros(2)
    h = 1e-4
    for _ in range(max_iter):
        g_phi = dynamics.gravity(equilibrium_state(qm, qr, gamma))[PHI]
        if float(np.max(np.abs(g_phi))) < tol * dynamics.params.total_mass * 1e3:
            break
        J = np.zeros((2, 2))
        for k in range(2):
            step = np.zeros(2)
            step[k] = h
            gp = dynamics.gravity(equilibrium_state(qm + step, qr, gamma))[PHI]
            gm = dynamics.gravity(equilibrium_state(qm - step, qr, gamma))[PHI]
            J[:, k] = (gp - gm) / (2 * h)
        try:
            qm = qm - np.linalg.solve(J, g_phi)
        except np.linalg.LinAlgError:
            raise EquilibriumError("the masses cannot balance this posture (singular)") from None
    else:
        raise EquilibriumError("the balancing mass position did not converge")
    travel = dynamics.params.rail_travel
    if np.any(np.abs(qm) > travel):
        raise EquilibriumError(
            f"the balancing mass position [{qm[0]:.3f}, {qm[1]:.3f}] m lies outside the rails "
            f"(+-{travel:g} m) for this arm posture"
        )
    return qm
