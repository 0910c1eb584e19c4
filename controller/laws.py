"""The paper's four reference accelerations for the moving masses, selectable by name.

Each law maps the state to ``qm_ddot_ref`` (2,) [m/s^2]; the collocated PFL (`controller.pfl`)
then makes the masses follow it. Names and equations (labels of the paper's source):

``pfl``       motivating example, ``eq:ddot_q_m_ref_mot_ex``:
              M_phim^-1 (D_phi phi_dot + K_phi phi - C_phim qm_dot - g_phi)
``com-only``  Remark 1, ``eq:qm_ref_only_com``:
              Mbar_cm^T (D_c xc_dot + K_c x_c)
``pfl-pd``    Remark 2, ``eq:qddot_m_ref_variation``:
              the ``pfl`` term - D_m qm_dot - K_m (q_m - q_m*)
``proposed``  Theorem 2, ``eq:qm_ref_final``:
              D (Mbar_cm^T (D_c xc_dot + K_c x_c) - D_m qm_dot - K_m (q_m - q_m*))

Gains are diagonal (2, 2) matrices, given as a number (the same on both axes) or two numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

from controller.com_coordinates import ComCoordinates
from controller.dynamics import DynamicsTerms
from controller.gains import LAW_NAMES as LAW_NAMES
from controller.gains import diag_gain as diag_gain
from description.names import PHI, QM

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


@dataclass(frozen=True)
class LawInputs:
    """What a mass law may read at one control step.

    Attributes
    ----------
    q, qdot : (12,)
        State [rad, m], [rad/s, m/s].
    qm_star : (2,)
        The balancing mass position for the current arm target [m].
    terms
        Dynamics in joint coordinates.
    com
        Dynamics in CoM coordinates, or None for laws with ``needs_com = False``.
    """

    q: Vector
    qdot: Vector
    qm_star: Vector
    terms: DynamicsTerms
    com: ComCoordinates | None


class MassLaw(Protocol):
    """A reference acceleration law for the moving masses."""

    name: ClassVar[str]
    needs_com: ClassVar[bool]

    def qm_ddot_ref(self, x: LawInputs) -> Vector:
        """The reference acceleration of the masses (2,) [m/s^2]."""
        ...

    def gains(self) -> dict[str, list[float]]:
        """The gains as plain lists, for logs and telemetry."""
        ...


def _pfl_term(x: LawInputs, D_phi: Matrix, K_phi: Matrix) -> Vector:
    M, C, g = x.terms.M, x.terms.C, x.terms.g
    M_phim = M[PHI, QM]
    rhs = D_phi @ x.qdot[PHI] + K_phi @ x.q[PHI] - C[PHI, QM] @ x.qdot[QM] - g[PHI]
    return np.asarray(np.linalg.solve(M_phim, rhs))


def _com_term(x: LawInputs, D_c: Matrix, K_c: Matrix) -> Vector:
    assert x.com is not None, "this law needs the CoM coordinates"
    return np.asarray(x.com.M_cm.T @ (D_c @ x.terms.xc_dot + K_c @ x.terms.xc))


def _entries(m: Matrix) -> tuple[float, float, float, float]:
    """A 2 x 2 matrix's entries, row-major, as Python floats."""
    (a, b), (c, d) = np.asarray(m, dtype=float).tolist()
    return a, b, c, d


def _mv(m: tuple[float, float, float, float], v0: float, v1: float) -> tuple[float, float]:
    """A 2 x 2 matrix (row-major entries) times (v0, v1), on Python floats."""
    return m[0] * v0 + m[1] * v1, m[2] * v0 + m[3] * v1


def _diag_list(m: Matrix) -> list[float]:
    return [float(v) for v in np.diag(m)]


@dataclass(frozen=True)
class PflLaw:
    """Motivating example: levels the platform, leaves the masses swinging."""

    D_phi: Matrix
    K_phi: Matrix
    name: ClassVar[str] = "pfl"
    needs_com: ClassVar[bool] = False

    def qm_ddot_ref(self, x: LawInputs) -> Vector:
        return _pfl_term(x, self.D_phi, self.K_phi)

    def gains(self) -> dict[str, list[float]]:
        return {"D_phi": _diag_list(self.D_phi), "K_phi": _diag_list(self.K_phi)}


@dataclass(frozen=True)
class ComOnlyLaw:
    """Remark 1: drives x_c to zero, but phi and q_m drift."""

    D_c: Matrix
    K_c: Matrix
    name: ClassVar[str] = "com-only"
    needs_com: ClassVar[bool] = True

    def qm_ddot_ref(self, x: LawInputs) -> Vector:
        return _com_term(x, self.D_c, self.K_c)

    def gains(self) -> dict[str, list[float]]:
        return {"D_c": _diag_list(self.D_c), "K_c": _diag_list(self.K_c)}


@dataclass(frozen=True)
class PflPdLaw:
    """Remark 2: the motivating example plus a PD on q_m; its equilibrium is not unique."""

    D_phi: Matrix
    K_phi: Matrix
    D_m: Matrix
    K_m: Matrix
    name: ClassVar[str] = "pfl-pd"
    needs_com: ClassVar[bool] = False

    def qm_ddot_ref(self, x: LawInputs) -> Vector:
        pd = self.D_m @ x.qdot[QM] + self.K_m @ (x.q[QM] - x.qm_star)
        return _pfl_term(x, self.D_phi, self.K_phi) - pd

    def gains(self) -> dict[str, list[float]]:
        return {
            "D_phi": _diag_list(self.D_phi),
            "K_phi": _diag_list(self.K_phi),
            "D_m": _diag_list(self.D_m),
            "K_m": _diag_list(self.K_m),
        }


@dataclass(frozen=True)
class ProposedLaw:
    """Theorem 2: x_c -> 0 and q_m -> q_m*, hence phi -> 0."""

    D: Matrix
    D_c: Matrix
    K_c: Matrix
    D_m: Matrix
    K_m: Matrix
    name: ClassVar[str] = "proposed"
    needs_com: ClassVar[bool] = True

    def qm_ddot_ref(self, x: LawInputs) -> Vector:
        """``eq:qm_ref_final`` on Python floats (2 x 2 gains, two axes: numpy's per-call cost
        would be most of the step)."""
        assert x.com is not None, "this law needs the CoM coordinates"
        D, D_c, K_c, D_m, K_m = self._entries
        m00, m01, m10, m11 = x.com.M_cm_entries
        xc0, xc1 = x.terms.xc.tolist()
        xd0, xd1 = x.terms.xc_dot.tolist()
        f0, f1 = _mv(D_c, xd0, xd1)
        g0, g1 = _mv(K_c, xc0, xc1)
        f0, f1 = f0 + g0, f1 + g1
        c0, c1 = m00 * f0 + m10 * f1, m01 * f0 + m11 * f1  # Mbar_cm^T (D_c xc_dot + K_c xc)
        q, qdot, star = x.q, x.qdot, x.qm_star
        p0, p1 = _mv(D_m, qdot.item(3), qdot.item(4))
        k0, k1 = _mv(K_m, q.item(3) - star.item(0), q.item(4) - star.item(1))
        return np.array(_mv(D, c0 - (p0 + k0), c1 - (p1 + k1)))

    @cached_property
    def _entries(self) -> tuple[tuple[float, float, float, float], ...]:
        """D, D_c, K_c, D_m, K_m row-major as Python floats."""
        return tuple(_entries(m) for m in (self.D, self.D_c, self.K_c, self.D_m, self.K_m))

    def gains(self) -> dict[str, list[float]]:
        return {
            "D": _diag_list(self.D),
            "D_c": _diag_list(self.D_c),
            "K_c": _diag_list(self.K_c),
            "D_m": _diag_list(self.D_m),
            "K_m": _diag_list(self.K_m),
        }
