"""Collocated partial feedback linearization of the output y = B^T q = [gamma, q_m, q_r].

The input u = [tau_yaw, tau_m (2), tau_r (7)] that makes ``y_ddot = y_ddot_ref`` is computed
either in the joint coordinates q (section 2.2 of the paper),

    u = (B^T M^-1 B)^-1 (B^T M^-1 (C qdot + g) + y_ddot_ref),

or in the CoM coordinates qbar (section 3),

    u = (B^T T^-1 Mbar^-1 T^-T B)^-1
        (B^T T^-1 (Mbar^-1 (Cbar qbar_dot + gbar) + Tdot qdot) + y_ddot_ref).

Both are the same input; the q form is cheaper and is the one the loop uses. With M split
into the passive (roll, pitch: p) and actuated (a) blocks, ``(B^T M^-1 B)^-1`` is the Schur
complement ``M_aa - M_ap M_pp^-1 M_pa`` and the q form reduces to one 2 x 2 solve:

    qddot_p = -M_pp^-1 (M_pa y_ddot_ref + nle_p),   u = M_ap qddot_p + M_aa y_ddot_ref + nle_a.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from controller.com_coordinates import ComCoordinates
from controller.dynamics import DynamicsTerms
from controller.errors import ModelError
from description.names import ACTUATED, NQ, PHI

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

#: Selection matrix B (12, 10): tau = B u.
B: Matrix = np.vstack([np.zeros((2, NQ - 2)), np.eye(NQ - 2)])


class PflWork:
    """Scratch buffers of `pfl_input`, allocated once per caller (a controller keeps one).

    Also the views of the inertia matrix the PFL reads, kept while `terms.M` is the same array
    (a `PlatformDynamics` fills the same one at every step).
    """

    __slots__ = ("M", "M_ap", "M_xa", "a_p", "w", "w_a")

    def __init__(self) -> None:
        self.w = np.empty(NQ)
        self.w_a = self.w[ACTUATED]
        self.a_p = np.empty(2)
        self.M: Matrix | None = None
        self.M_xa = self.M_ap = np.empty((0, 0))

    def bind(self, M: Matrix) -> None:
        """Take the views of `M` (12, 12): all rows x actuated columns, actuated x passive."""
        self.M, self.M_xa, self.M_ap = M, M[:, ACTUATED], M[ACTUATED, PHI]


def pfl_input(
    terms: DynamicsTerms,
    y_ddot_ref: Vector,
    work: PflWork | None = None,
    nle: Vector | None = None,
) -> Vector:
    """u (10,) from the joint-space form [N, N m]; `y_ddot_ref` is (10,).

    `work` holds the intermediate vectors (a fresh set when None); u itself is a new array.
    `nle` (12,) replaces the model's nonlinear effects ``terms.nle`` (a law that corrects
    the model's gravity passes its own).
    Raises `ModelError` (a `ControllerError`) when the roll-pitch inertia block is singular.
    """
    if work is None:
        work = PflWork()
    M, w, a_p = terms.M, work.w, work.a_p
    if work.M is not M:
        work.bind(M)
    work.M_xa.dot(y_ddot_ref, out=w)
    np.add(w, terms.nle if nle is None else nle, out=w)  # [M_pa y + nle_p, M_aa y + nle_a] (12,)
    m00, m01, m10, m11 = M.item(0, 0), M.item(0, 1), M.item(1, 0), M.item(1, 1)
    w0, w1 = w.item(0), w.item(1)
    det = m00 * m11 - m01 * m10
    if det == 0.0:
        raise ModelError("the PFL's roll-pitch inertia block is singular")
    a_p[0] = (m01 * w1 - m11 * w0) / det  # qddot_p
    a_p[1] = (m10 * w0 - m00 * w1) / det
    u: Vector = work.M_ap.dot(a_p)
    np.add(u, work.w_a, out=u)
    return u


def pfl_input_com(com: ComCoordinates, y_ddot_ref: Vector) -> Vector:
    """u (10,) from the CoM-coordinate form of section 3 [N, N m].

    Raises `ModelError` (a `ControllerError`) when ``Mbar`` or ``B^T T^-1 Mbar^-1 T^-T B`` is
    singular.
    """
    Bt_Tinv = com.T_inv[ACTUATED, :]
    try:
        Mbar_inv = np.linalg.inv(com.M_bar)
        lam = Bt_Tinv @ Mbar_inv @ com.T_inv.T @ B
        rhs = Bt_Tinv @ (Mbar_inv @ (com.C_bar_qbar_dot + com.g_bar) + com.Tdot_qdot) + y_ddot_ref
        return np.asarray(np.linalg.solve(lam, rhs))
    except np.linalg.LinAlgError as exc:
        raise ModelError(f"the PFL's CoM-coordinate inertia is singular ({exc})") from None
