"""Rigid-body dynamics of the platform on pinocchio: M(q), C(q, qdot), g(q) and the CoM terms."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controller.errors import ModelError
from description.mjcf import mjcf_file
from description.names import JOINTS, NQ
from description.params import SystemParams

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


@dataclass
class DynamicsTerms:
    """The terms of ``M(q) qddot + C(q, qdot) qdot + g(q) = tau`` at one state.

    The arrays are owned by the `PlatformDynamics` that filled them and are overwritten by its
    next `PlatformDynamics.compute` call; copy them to keep them.

    Attributes
    ----------
    M : (12, 12)
        Joint-space inertia matrix [kg, kg m, kg m^2].
    C : (12, 12)
        Coriolis matrix, with ``C qdot`` the Coriolis and centrifugal forces (pinocchio's
        Christoffel-consistent choice, so ``Mdot - 2 C`` is skew).
    g : (12,)
        Generalized gravity [N, N m].
    nle : (12,)
        ``C qdot + g`` [N, N m].
    xc : (2,)
        World x-y position of the whole system's centre of mass relative to the suspension
        point [m] (the paper's x_c).
    xc_dot : (2,)
        Its velocity [m/s].
    Jc : (2, 12)
        Jacobian of `xc` with respect to q.
    Jc_dot_qdot : (2,)
        ``dJc/dt qdot`` [m/s^2]: the CoM acceleration at zero joint acceleration.
    """

    M: Matrix
    C: Matrix
    g: Vector
    nle: Vector
    xc: Vector
    xc_dot: Vector
    Jc: Matrix
    Jc_dot_qdot: Vector


class PlatformDynamics:
    """The controller's dynamics model of the platform, built from one `SystemParams`.

    pinocchio's split is kept: the `pinocchio.Model` is immutable and shared, the
    `pinocchio.Data` and every output array are allocated once here and reused by each
    `compute` call, so the control loop allocates nothing large per cycle.
    """

    def __init__(self, params: SystemParams) -> None:
        self.params = params
        with mjcf_file(params) as path:
            self.model: pin.Model = pin.buildModelFromMJCF(path)
        if self.model.nq != NQ or self.model.nv != NQ:
            raise ModelError(f"expected a {NQ}-DoF model, pinocchio built nq={self.model.nq}")
        self.model.gravity.linear = np.array([0.0, 0.0, -params.gravity])
        self.data: pin.Data = self.model.createData()
        self._zero = np.zeros(NQ)
        self.terms = DynamicsTerms(
            M=np.zeros((NQ, NQ)),
            C=np.zeros((NQ, NQ)),
            g=np.zeros(NQ),
            nle=np.zeros(NQ),
            xc=np.zeros(2),
            xc_dot=np.zeros(2),
            Jc=np.zeros((2, NQ)),
            Jc_dot_qdot=np.zeros(2),
        )

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the coordinates in q, in order."""
        return JOINTS

    def compute(self, q: Vector, qdot: Vector) -> DynamicsTerms:
        """Evaluate every term at (q [rad, m], qdot [rad/s, m/s]), both shape (12,)."""
        model, data, out = self.model, self.data, self.terms
        pin.computeAllTerms(model, data, q, qdot)  # M (upper), nle, Jcom, com, vcom
        out.M[:] = data.M
        iu = np.triu_indices(NQ, 1)
        out.M[(iu[1], iu[0])] = out.M[iu]
        out.nle[:] = data.nle
        out.Jc[:] = data.Jcom[:2]
        out.xc[:] = data.com[0][:2]
        out.xc_dot[:] = data.vcom[0][:2]
        out.C[:] = pin.computeCoriolisMatrix(model, data, q, qdot)
        out.g[:] = pin.computeGeneralizedGravity(model, data, q)
        pin.centerOfMass(model, data, q, qdot, self._zero)
        out.Jc_dot_qdot[:] = data.acom[0][:2]
        return out

    def mass_matrix(self, q: Vector) -> Matrix:
        """M(q), shape (12, 12), as a new array."""
        M = np.array(pin.crba(self.model, self.data, q), dtype=np.float64)
        return np.asarray(np.triu(M) + np.triu(M, 1).T, dtype=np.float64)

    def gravity(self, q: Vector) -> Vector:
        """g(q), shape (12,), as a new array [N, N m]."""
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, q))

    def com(self, q: Vector) -> Vector:
        """World position of the centre of mass relative to the suspension point (3,) [m]."""
        return np.array(pin.centerOfMass(self.model, self.data, q))

    def com_jacobian(self, q: Vector) -> Matrix:
        """Jacobian of the world CoM position with respect to q, shape (3, 12)."""
        return np.array(pin.jacobianCenterOfMass(self.model, self.data, q))

    def forward_dynamics(self, q: Vector, qdot: Vector, tau: Vector) -> Vector:
        """qddot for generalized forces `tau` (12,) by the articulated-body algorithm."""
        return np.array(pin.aba(self.model, self.data, q, qdot, tau))
