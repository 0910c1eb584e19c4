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
        """Return the guarded reference (2,) [m/s^2] and which axes were limited.

        Per axis on Python floats (two axes: numpy's per-call cost would dominate).
        """
        soft = self.travel - self.margin
        two_brake, tau = 2.0 * self.brake, self.tau
        guarded = [0.0, 0.0]
        limited = [False, False]
        for i, (x, v, a) in enumerate(
            zip(qm.tolist(), qm_dot.tolist(), a_ref.tolist(), strict=True)
        ):
            d_up = soft - x
            d_lo = x + soft
            v_up = math.copysign(math.sqrt(two_brake * abs(d_up)), d_up)
            v_lo = math.copysign(math.sqrt(two_brake * abs(d_lo)), d_lo)
            a_max = (v_up - v) / tau
            a_min = (-v_lo - v) / tau
            g = min(max(a, a_min), a_max)
            guarded[i] = g
            limited[i] = g != a
        return np.array(guarded), np.array(limited)
