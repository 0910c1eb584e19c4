"""Collocated partial feedback linearization of the output y = B^T q = [gamma, q_m, q_r].

The input u = [tau_yaw, tau_m (2), tau_r (7)] that makes ``y_ddot = y_ddot_ref`` is computed
either in the joint coordinates q (section 2.2 of the paper),

    u = (B^T M^-1 B)^-1 (B^T M^-1 (C qdot + g) + y_ddot_ref),

or in the CoM coordinates qbar (section 3),

    u = (B^T T^-1 Mbar^-1 T^-T B)^-1
        (B^T T^-1 (Mbar^-1 (Cbar qbar_dot + gbar) + Tdot qdot) + y_ddot_ref).

Both are the same input; the q form is cheaper and is the one the loop uses.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from controller.com_coordinates import ComCoordinates
from controller.dynamics import DynamicsTerms
from description.names import ACTUATED, NQ

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

#: Selection matrix B (12, 10): tau = B u.
B: Matrix = np.vstack([np.zeros((2, NQ - 2)), np.eye(NQ - 2)])


def pfl_input(terms: DynamicsTerms, y_ddot_ref: Vector) -> Vector:
    """u (10,) from the joint-space form [N, N m]; `y_ddot_ref` is (10,)."""
    M_inv = np.linalg.inv(terms.M)
    Bt_Minv = M_inv[ACTUATED, :]
    lam = Bt_Minv[:, ACTUATED]  # B^T M^-1 B
    return np.asarray(np.linalg.solve(lam, Bt_Minv @ terms.nle + y_ddot_ref))


def pfl_input_com(com: ComCoordinates, y_ddot_ref: Vector) -> Vector:
    """u (10,) from the CoM-coordinate form of section 3 [N, N m]."""
    Bt_Tinv = com.T_inv[ACTUATED, :]
    Mbar_inv = np.linalg.inv(com.M_bar)
    lam = Bt_Tinv @ Mbar_inv @ com.T_inv.T @ B
    rhs = Bt_Tinv @ (Mbar_inv @ (com.C_bar_qbar_dot + com.g_bar) + com.Tdot_qdot) + y_ddot_ref
    return np.asarray(np.linalg.solve(lam, rhs))
