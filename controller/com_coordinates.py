"""The paper's centre-of-mass coordinates: qbar = [x_c, gamma, q_m, q_r], T-bar and M-bar.

With ``qbar_dot = T qdot`` (section 3 of the paper), the first two rows of T are the Jacobian
of the world x-y CoM and the rest is a selection of [gamma, q_m, q_r]:

    T = [[J_phi, J_rest],        T^-1 = [[J_phi^-1, -J_phi^-1 J_rest],
         [0,     I_10  ]]                 [0,        I_10            ]]

and the dynamics in qbar read ``Mbar qbar_ddot + Cbar qbar_dot + gbar = T^-T B u`` with

    Mbar = T^-T M T^-1,
    Cbar qbar_dot = T^-T (C qdot - M T^-1 Tdot qdot),
    gbar = T^-T g.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.dynamics import DynamicsTerms
from controller.errors import ModelError
from description.names import NQ

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

#: Index blocks of qbar.
XC = slice(0, 2)
QBAR_QM = slice(3, 5)


@dataclass(frozen=True)
class ComCoordinates:
    """T-bar and the dynamics expressed in qbar at one state.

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
    """

    T: Matrix
    T_inv: Matrix
    Tdot_qdot: Vector
    M_bar: Matrix
    C_bar_qbar_dot: Vector
    g_bar: Vector
    qbar_dot: Vector

    @property
    def M_cc(self) -> Matrix:
        """The x_c block of M-bar, (2, 2) [kg]."""
        return self.M_bar[XC, XC]

    @property
    def M_cm(self) -> Matrix:
        """The x_c - q_m coupling block of M-bar, (2, 2) [kg]."""
        return self.M_bar[XC, QBAR_QM]


def com_coordinates(terms: DynamicsTerms, qdot: Vector) -> ComCoordinates:
    """Express the dynamics `terms` at velocity `qdot` (12,) in the CoM coordinates qbar."""
    J = terms.Jc
    J_phi = J[:, :2]
    det = float(np.linalg.det(J_phi))
    if not np.isfinite(det) or abs(det) < 1e-9:
        raise ModelError("the CoM Jacobian is singular in roll/pitch (platform near horizontal?)")
    J_phi_inv = np.linalg.inv(J_phi)
    T = np.zeros((NQ, NQ))
    T[:2] = J
    T[2:, 2:] = np.eye(NQ - 2)
    T_inv = np.zeros((NQ, NQ))
    T_inv[:2, :2] = J_phi_inv
    T_inv[:2, 2:] = -J_phi_inv @ J[:, 2:]
    T_inv[2:, 2:] = np.eye(NQ - 2)
    Tdot_qdot = np.zeros(NQ)
    Tdot_qdot[:2] = terms.Jc_dot_qdot
    T_inv_T = T_inv.T
    M_bar = T_inv_T @ terms.M @ T_inv
    C_bar_qbar_dot = T_inv_T @ (terms.C @ qdot - terms.M @ (T_inv @ Tdot_qdot))
    g_bar = T_inv_T @ terms.g
    return ComCoordinates(
        T=T,
        T_inv=T_inv,
        Tdot_qdot=Tdot_qdot,
        M_bar=M_bar,
        C_bar_qbar_dot=C_bar_qbar_dot,
        g_bar=g_bar,
        qbar_dot=T @ qdot,
    )
