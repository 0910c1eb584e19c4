"""The paper's centre-of-mass coordinates: qbar = [x_c, gamma, q_m, q_r], T-bar and M-bar.

With ``qbar_dot = T qdot`` (section 3 of the paper), the first two rows of T are the Jacobian
of the world x-y CoM and the rest is a selection of [gamma, q_m, q_r]:

    T = [[J_phi, J_rest],        T^-1 = [[J_phi^-1, -J_phi^-1 J_rest],
         [0,     I_10  ]]                 [0,        I_10            ]]

and the dynamics in qbar read ``Mbar qbar_ddot + Cbar qbar_dot + gbar = T^-T B u`` with

    Mbar = T^-T M T^-1,
    Cbar qbar_dot = T^-T (C qdot - M T^-1 Tdot qdot),
    gbar = T^-T g.

The block the control laws read, ``Mbar_cm = J_phi^-T (M_phim - M_phiphi J_phi^-1 J_m)``
(rows x_c, columns q_m), is computed from 2 x 2 blocks when the coordinates are built; the
full 12 x 12 matrices only when first read.
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from controller.dynamics import DynamicsTerms
from controller.errors import ModelError
from description.names import NQ, PHI, QM

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

#: A 2 x 2 matrix's entries, row-major, as Python floats.
Entries = tuple[float, float, float, float]

#: Index blocks of qbar.
XC = slice(0, 2)
QBAR_QM = slice(3, 5)


class ComCoordinates:
    """T-bar and the dynamics expressed in qbar at one state (built by `com_coordinates`).

    `M_cm`'s entries (`M_cm_entries`) are computed on construction; the other attributes on
    first read, from the `DynamicsTerms` it was built from, which must not have been
    overwritten by a later `PlatformDynamics.compute` by then (`ModelError` if they were).

    Attributes
    ----------
    T : (12, 12)
        ``qbar_dot = T qdot``.
    T_inv : (12, 12)
        Its inverse.
    Tdot_qdot : (12,)
        ``dT/dt qdot`` = [dJc/dt qdot, 0].
    M_bar : (12, 12)
        Inertia in qbar [kg, ...].
    C_bar_qbar_dot : (12,)
        Coriolis and centrifugal forces in qbar.
    g_bar : (12,)
        Gravity in qbar; ``g_bar[:2]`` vanishes at x_c = 0.
    qbar_dot : (12,)
        ``T qdot``.
    M_cm : (2, 2)
        The x_c - q_m coupling block of M-bar [kg].
    """

    def __init__(self, terms: DynamicsTerms, qdot: Vector, J_phi_inv: Entries) -> None:
        self._terms = terms
        self._stamp = terms.stamp
        self._qdot = qdot
        self._J_phi_inv_entries = J_phi_inv  # row-major
        #: `M_cm`'s entries, row-major, as Python floats [kg] (for laws that work on floats).
        self.M_cm_entries: Entries = _coupling(terms, J_phi_inv)

    @cached_property
    def M_cm(self) -> Matrix:
        """The x_c - q_m coupling block of M-bar (2, 2) [kg] (class docstring)."""
        m00, m01, m10, m11 = self.M_cm_entries
        return np.array([[m00, m01], [m10, m11]])

    def _fresh(self) -> DynamicsTerms:
        if self._terms.stamp != self._stamp:
            raise ModelError("these CoM coordinates' dynamics terms were overwritten since")
        return self._terms

    @cached_property
    def T(self) -> Matrix:
        T = np.zeros((NQ, NQ))
        T[:2] = self._fresh().Jc
        T[2:, 2:] = np.eye(NQ - 2)
        return T

    @cached_property
    def T_inv(self) -> Matrix:
        a00, a01, a10, a11 = self._J_phi_inv_entries
        J_phi_inv = np.array([[a00, a01], [a10, a11]])
        T_inv = np.zeros((NQ, NQ))
        T_inv[:2, :2] = J_phi_inv
        T_inv[:2, 2:] = -J_phi_inv @ self._fresh().Jc[:, 2:]
        T_inv[2:, 2:] = np.eye(NQ - 2)
        return T_inv

    @cached_property
    def Tdot_qdot(self) -> Vector:
        Tdot_qdot = np.zeros(NQ)
        Tdot_qdot[:2] = self._fresh().Jc_dot_qdot
        return Tdot_qdot

    @cached_property
    def M_bar(self) -> Matrix:
        return np.asarray(self.T_inv.T @ self._fresh().M @ self.T_inv)

    @cached_property
    def C_bar_qbar_dot(self) -> Vector:
        terms = self._fresh()
        return np.asarray(
            self.T_inv.T @ (terms.C @ self._qdot - terms.M @ (self.T_inv @ self.Tdot_qdot))
        )

    @cached_property
    def g_bar(self) -> Vector:
        return np.asarray(self.T_inv.T @ self._fresh().g)

    @cached_property
    def qbar_dot(self) -> Vector:
        return np.asarray(self.T @ self._qdot)

    @property
    def M_cc(self) -> Matrix:
        """The x_c block of M-bar, (2, 2) [kg]."""
        return self.M_bar[XC, XC]


def com_coordinates(terms: DynamicsTerms, qdot: Vector) -> ComCoordinates:
    """Express the dynamics `terms` at velocity `qdot` (12,) in the CoM coordinates qbar."""
    return ComCoordinates(terms, np.array(qdot, dtype=np.float64), _j_phi_inverse(terms))


def com_coupling(terms: DynamicsTerms) -> Entries:
    """`ComCoordinates.M_cm_entries` of `terms` alone [kg], without building the coordinates."""
    return _coupling(terms, _j_phi_inverse(terms))


def _j_phi_inverse(terms: DynamicsTerms) -> Entries:
    """J_phi^-1 (row-major floats); `ModelError` when J_phi is singular."""
    (a, b), (c, d) = terms.Jc[:, :2].tolist()
    det = a * d - b * c
    if not math.isfinite(det) or abs(det) < 1e-9:
        raise ModelError("the CoM Jacobian is singular in roll/pitch (platform near horizontal?)")
    return d / det, -b / det, -c / det, a / det


def _coupling(terms: DynamicsTerms, J_phi_inv: Entries) -> Entries:
    """M_cm = A^T (M_phim - M_phiphi A J_m), A = J_phi^-1, on Python floats (2 x 2 blocks)."""
    a00, a01, a10, a11 = J_phi_inv
    (j03, j04), (j13, j14) = terms.Jc[:, QM].tolist()
    (p00, p01, _, m03, m04), (p10, p11, _, m13, m14) = terms.M[PHI, :5].tolist()
    b00, b01 = a00 * j03 + a01 * j13, a00 * j04 + a01 * j14  # A J_m
    b10, b11 = a10 * j03 + a11 * j13, a10 * j04 + a11 * j14
    r00, r01 = m03 - (p00 * b00 + p01 * b10), m04 - (p00 * b01 + p01 * b11)
    r10, r11 = m13 - (p10 * b00 + p11 * b10), m14 - (p10 * b01 + p11 * b11)
    return (
        a00 * r00 + a10 * r10,
        a00 * r01 + a10 * r11,
        a01 * r00 + a11 * r10,
        a01 * r01 + a11 * r11,
    )
