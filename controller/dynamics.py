"""Rigid-body dynamics of the platform on pinocchio: M(q), C(q, qdot), g(q) and the CoM terms."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controller.errors import ModelError
from description.mjcf import mjcf_file
from description.names import NQ
from description.params import SystemParams

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


class DynamicsTerms:
    """The terms of ``M(q) qddot + C(q, qdot) qdot + g(q) = tau`` at one state.

    The arrays are owned by the `PlatformDynamics` that filled them (views of its pinocchio
    `Data`) and are overwritten by its next `PlatformDynamics.compute` call; copy them to keep
    them. `C`, `g` and `Jc_dot_qdot` are evaluated on first read after each `compute` (the
    loop's usual laws need none of them), the rest eagerly.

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
    stamp
        Number of `PlatformDynamics.compute` calls that filled these arrays (0: given).
    """

    __slots__ = (
        "Jc",
        "M",
        "_C",
        "_Jc_dot_qdot",
        "_fill",
        "_fill_acc",
        "_g",
        "nle",
        "stamp",
        "xc",
        "xc_dot",
    )

    def __init__(
        self,
        M: Matrix,
        C: Matrix,
        g: Vector,
        nle: Vector,
        xc: Vector,
        xc_dot: Vector,
        Jc: Matrix,
        Jc_dot_qdot: Vector,
    ) -> None:
        self.M = M
        self._C = C
        self._g = g
        self.nle = nle
        self.xc = xc
        self.xc_dot = xc_dot
        self.Jc = Jc
        self._Jc_dot_qdot = Jc_dot_qdot
        self.stamp = 0
        #: Fill `C` and `g`, and `Jc_dot_qdot`, when set (`PlatformDynamics.compute` sets
        #: them; reading clears them).
        self._fill: Callable[[], None] | None = None
        self._fill_acc: Callable[[], None] | None = None

    @property
    def C(self) -> Matrix:
        """Coriolis matrix (12, 12) (class docstring)."""
        if self._fill is not None:
            self._fill()
        return self._C

    @property
    def g(self) -> Vector:
        """Generalized gravity (12,) [N, N m]."""
        if self._fill is not None:
            self._fill()
        return self._g

    @property
    def Jc_dot_qdot(self) -> Vector:
        """``dJc/dt qdot`` (2,) [m/s^2] (class docstring)."""
        if self._fill_acc is not None:
            self._fill_acc()
        return self._Jc_dot_qdot


class PlatformDynamics:
    """The controller's dynamics model of the platform, built from one `SystemParams`.

    pinocchio's split is kept: the `pinocchio.Model` is immutable and shared, the
    `pinocchio.Data` is allocated once here and reused by each `compute` call, whose terms are
    views of it, so the control loop copies nothing and allocates nothing large per cycle.
    `compute` runs only the algorithms its eager terms need (CRBA, RNEA for the bias, the CoM
    pass and its Jacobian); the Coriolis matrix, gravity and the CoM's bias acceleration wait
    until someone reads them and are computed on a second `Data` (`aux`), which the one-off
    helpers (`mass_matrix`, `gravity`, ...) use too, so that none of them overwrites the
    terms of the last `compute`.
    """

    def __init__(self, params: SystemParams) -> None:
        self.params = params
        with mjcf_file(params) as path:
            self.model: pin.Model = pin.buildModelFromMJCF(path)
        if self.model.nq != NQ or self.model.nv != NQ:
            raise ModelError(f"expected a {NQ}-DoF model, pinocchio built nq={self.model.nq}")
        self.model.gravity.linear = np.array([0.0, 0.0, -params.gravity])
        self.data: pin.Data = self.model.createData()
        #: The `Data` of the lazily read terms and the helpers.
        self.aux: pin.Data = self.model.createData()
        self._zero = np.zeros(NQ)
        self._q = np.zeros(NQ)
        self._qdot = np.zeros(NQ)
        self._count = 0
        data = self.data
        # pinocchio keeps these buffers for the life of `data`; numpy views of them see every
        # algorithm's result without a copy
        self.terms = DynamicsTerms(
            M=data.M,
            C=np.zeros((NQ, NQ)),
            g=np.zeros(NQ),
            nle=data.nle,
            xc=data.com[0][:2],
            xc_dot=data.vcom[0][:2],
            Jc=data.Jcom[:2],
            Jc_dot_qdot=np.zeros(2),
        )
        # pinocchio >= 3 fills the whole of data.M in CRBA; older ones the upper triangle only.
        probe = np.linspace(-0.3, 0.3, NQ)
        pin.crba(self.model, self.data, probe)
        self._upper_only = not np.array_equal(self.data.M, self.data.M.T)
        self._lower = np.tri(NQ, k=-1, dtype=bool)
        self._flange = self.model.getFrameId("flange")
        self._platform = self.model.getJointId("yaw")  # the platform turns with its last joint

    def compute(self, q: Vector, qdot: Vector) -> DynamicsTerms:
        """Evaluate every term at (q [rad, m], qdot [rad/s, m/s]), both shape (12,)."""
        model, data, out = self.model, self.data, self.terms
        pin.crba(model, data, q)
        if self._upper_only:
            np.copyto(out.M, out.M.T.copy(), where=self._lower)
        pin.nonLinearEffects(model, data, q, qdot)
        pin.centerOfMass(model, data, q, qdot)  # com and vcom
        pin.jacobianCenterOfMass(model, data, False)
        self._q[:] = q
        self._qdot[:] = qdot
        self._count += 1
        out.stamp = self._count
        out._fill = self._fill_coriolis_and_gravity
        out._fill_acc = self._fill_com_bias_acceleration
        return out

    def solve_mass(self, rhs: Vector) -> Vector:
        """``M^-1 rhs`` (12,) at the last `compute`'s q, by pinocchio's tree-sparse Cholesky.

        ``M = U D U^T`` on the kinematic tree's structure (`pinocchio.cholesky`), O(n) per
        solve instead of a dense 12 x 12 LU; `rhs` (12,) is not modified.
        """
        pin.cholesky.decompose(self.model, self.data)
        return np.asarray(pin.cholesky.solve(self.model, self.data, rhs))

    def _fill_coriolis_and_gravity(self) -> None:
        """C and g of the last `compute` state into its terms."""
        out = self.terms
        out._fill = None
        np.copyto(out._C, pin.computeCoriolisMatrix(self.model, self.aux, self._q, self._qdot))
        np.copyto(out._g, pin.computeGeneralizedGravity(self.model, self.aux, self._q))

    def _fill_com_bias_acceleration(self) -> None:
        """dJc/dt qdot of the last `compute` state into its terms."""
        out = self.terms
        out._fill_acc = None
        pin.centerOfMass(self.model, self.aux, self._q, self._qdot, self._zero)
        np.copyto(out._Jc_dot_qdot, self.aux.acom[0][:2])

    def mass_matrix(self, q: Vector) -> Matrix:
        """M(q), shape (12, 12), as a new array."""
        M = np.array(pin.crba(self.model, self.aux, q), dtype=np.float64)
        return np.asarray(np.triu(M) + np.triu(M, 1).T, dtype=np.float64)

    def gravity(self, q: Vector) -> Vector:
        """g(q), shape (12,), as a new array [N, N m]."""
        return np.array(pin.computeGeneralizedGravity(self.model, self.aux, q))

    def com(self, q: Vector) -> Vector:
        """World position of the centre of mass relative to the suspension point (3,) [m]."""
        return np.array(pin.centerOfMass(self.model, self.aux, q))

    def com_jacobian(self, q: Vector) -> Matrix:
        """Jacobian of the world CoM position with respect to q, shape (3, 12)."""
        return np.array(pin.jacobianCenterOfMass(self.model, self.aux, q))

    def flange(self, q: Vector) -> tuple[Vector, Vector]:
        """The arm's flange at `q` (12,): its offset from the CoM in the platform's frame (3,)
        [m] (what a weight there does to the balance, whatever the tilt) and the vertical row
        of its translational Jacobian in the world (12,) [m/rad, m/m] (what a vertical force
        F_z there does to the generalized forces: ``F_z * row``)."""
        model, aux = self.model, self.aux
        J = pin.computeFrameJacobian(model, aux, q, self._flange, pin.LOCAL_WORLD_ALIGNED)
        pin.updateFramePlacement(model, aux, self._flange)
        p_f = np.array(aux.oMf[self._flange].translation)
        R = aux.oMi[self._platform].rotation
        c = pin.centerOfMass(model, aux, q)
        return np.asarray(R.T @ (p_f - c)), np.array(J[2])

    def forward_dynamics(self, q: Vector, qdot: Vector, tau: Vector) -> Vector:
        """qddot for generalized forces `tau` (12,) by the articulated-body algorithm."""
        return np.array(pin.aba(self.model, self.aux, q, qdot, tau))
