"""Rail guard: keeps the masses' reference acceleration from driving them into the end stops.

Not part of the paper (its rails are unbounded). A mass that hits its end stop no longer
follows q_m_ddot_ref, which breaks the PFL and shakes yaw and arm through the coupling. The
guard allows at most the velocity from which a braking deceleration `brake` still stops the
mass at the soft limit ``travel - margin``:

    v_allow(d) = sign(d) sqrt(2 brake |d|),   d = distance to the soft limit,
    qm_ddot_ref <= (v_allow(d_upper) - v) / tau,   qm_ddot_ref >= (-v_allow(d_lower) - v) / tau.

Far from the stops v_allow is large and the guard does nothing; past the soft limit v_allow is
negative and it pulls the mass back. Every engagement is counted by the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Vector = NDArray[np.float64]


@dataclass(frozen=True)
class RailGuard:
    """Parameters of the guard.

    Attributes
    ----------
    travel
        Hard end stops at +-travel [m].
    margin
        Soft limit this far inside the end stops [m].
    brake
        Braking deceleration the guard plans with [m/s^2].
    tau
        Time constant of the velocity correction [s].
    """

    travel: float
    margin: float = 0.05
    brake: float = 1.0
    tau: float = 0.2

    def limit(self, qm: Vector, qm_dot: Vector, a_ref: Vector) -> tuple[Vector, NDArray[np.bool_]]:
        """Return the guarded reference (2,) [m/s^2] and which axes were limited."""
        x0, x1 = qm.tolist()
        v0, v1 = qm_dot.tolist()
        a0, a1 = a_ref.tolist()
        g0, g1, lim0, lim1 = self.limit_xy(x0, x1, v0, v1, a0, a1)
        return np.array([g0, g1]), np.array([lim0, lim1])

    def limit_xy(
        self, x0: float, x1: float, v0: float, v1: float, a0: float, a1: float
    ) -> tuple[float, float, bool, bool]:
        """`limit` on Python floats (two axes: numpy's per-call cost would dominate).

        Positions (x0, x1) [m], velocities (v0, v1) [m/s], references (a0, a1) [m/s^2];
        returns the guarded references and whether each axis was limited.
        """
        g0 = self._axis(x0, v0, a0)
        g1 = self._axis(x1, v1, a1)
        return g0, g1, g0 != a0, g1 != a1

    def _axis(self, x: float, v: float, a: float) -> float:
        soft = self.travel - self.margin
        two_brake, tau = 2.0 * self.brake, self.tau
        d_up = soft - x
        d_lo = x + soft
        v_up = math.copysign(math.sqrt(two_brake * abs(d_up)), d_up)
        v_lo = math.copysign(math.sqrt(two_brake * abs(d_lo)), d_lo)
        return min(max(a, (-v_lo - v) / tau), (v_up - v) / tau)
