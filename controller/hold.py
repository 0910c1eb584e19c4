"""A gravity-compensated hold of yaw, masses and arm at captured positions (the controlled stop).

A pure class like `controller.damping.DampingController`: no clock, no I/O. The reference
acceleration of the actuated coordinates y = [gamma, q_m, q_r] is a critically damped PD on
the held positions,

    y_ddot_ref = -D y_dot - K (y - y_hold),

and the collocated PFL (`controller.pfl.pfl_input`) turns it into u with the model's inertia
and its bias C qdot + g, so the arm and the masses stay where they were captured instead of
falling. The model's gravity is not the platform's: a law that has learned the difference (the
robust law's integral action and arm observer, `RobustDampingController.learned_torque`)
hands it over at `capture`, and the hold adds it to every command, so a heavier arm or a
payload does not sag by its weight over the hold's stiffness (K = 25 /s^2 through an effective
inertia of a few kg m^2 is only tens of N m per rad). When the platform's attitude is not
fresh (a lost IMU) the last good attitude is used for the model terms, the platform rates are
taken as zero, and the yaw propeller is left at zero torque (yaw is measured by the IMU only).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from controller.dynamics import PlatformDynamics
from controller.errors import ControllerError
from controller.pfl import pfl_input
from description.names import ACTUATED, NU, QP

Vector = NDArray[np.float64]


class GravityHold:
    """Holds the actuated coordinates at the positions of the last good state.

    Parameters
    ----------
    dynamics
        The controller's model.
    limits : (10,)
        Actuator limits [N, N m]; the command is clamped to them.
    stiffness
        K of the hold [1/s^2] (the same for every coordinate: the PFL has removed the
        inertia).
    damping
        D of the hold [1/s]; 2 sqrt(K) is critical damping.
    """

    def __init__(
        self,
        dynamics: PlatformDynamics,
        limits: Vector,
        stiffness: float = 25.0,
        damping: float = 10.0,
    ) -> None:
        if not (stiffness > 0 and damping > 0):
            raise ControllerError("hold stiffness and damping must be positive")
        self.dynamics = dynamics
        self.limits = np.asarray(limits, dtype=float)
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self._y_hold: Vector | None = None
        self._qp_good = np.zeros(3)
        self._feedforward = np.zeros(NU)

    @property
    def holding(self) -> bool:
        """Whether positions have been captured."""
        return self._y_hold is not None

    @property
    def target(self) -> Vector | None:
        """The held [gamma, q_m, q_r] (10,) [rad, m], or None before `capture`."""
        return None if self._y_hold is None else self._y_hold.copy()

    @property
    def feedforward(self) -> Vector:
        """The command added to the PFL's (10,) [N m, N] (`capture`)."""
        return self._feedforward.copy()

    def capture(self, q: Vector, feedforward: Vector | None = None) -> None:
        """Hold at the actuated positions of `q` (12,) [rad, m], from now on.

        Parameters
        ----------
        q : (12,)
            The state whose actuated positions are held [rad, m].
        feedforward : (10,), optional
            Added to the command for as long as the hold lasts [N m, N]: what the law had
            learned of the model's error when the hold began (the robust law's
            `learned_torque`: a heavier arm, a payload). Without it the hold compensates the
            model's gravity alone, and the arm sags by the error over the hold's stiffness.
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (12,) or not np.all(np.isfinite(q)):
            raise ControllerError("hold: q must be 12 finite numbers")
        ff = np.zeros(NU) if feedforward is None else np.asarray(feedforward, dtype=float)
        if ff.shape != (NU,) or not np.all(np.isfinite(ff)):
            raise ControllerError("hold: the feedforward must be 10 finite numbers")
        self._y_hold = q[ACTUATED].copy()
        self._qp_good = q[QP].copy()
        self._feedforward = ff.copy()

    def release(self) -> None:
        """Forget the held positions and the feedforward."""
        self._y_hold = None
        self._feedforward = np.zeros(NU)

    def update(self, q: Vector, qdot: Vector, attitude_fresh: bool = True) -> Vector:
        """The holding command u (10,) [N, N m] at state (q, qdot) (12,) each.

        With `attitude_fresh` False, q's and qdot's platform entries are not trusted: the
        last good attitude (the one of `capture` or of the last fresh call) stands in for
        them, the platform rates are zero, and the yaw torque is zero.
        """
        if self._y_hold is None:
            raise ControllerError("hold: capture positions first")
        q = np.array(q, dtype=float)
        qdot = np.array(qdot, dtype=float)
        if attitude_fresh:
            self._qp_good = q[QP].copy()
        else:
            q[QP] = self._qp_good
            qdot[QP] = 0.0
        terms = self.dynamics.compute(q, qdot)
        y, ydot = q[ACTUATED], qdot[ACTUATED]
        ref = -self.damping * ydot - self.stiffness * (y - self._y_hold)
        if not attitude_fresh:
            ref[0] = 0.0
        u = pfl_input(terms, ref) + self._feedforward
        if not attitude_fresh:
            u[0] = 0.0
        if u.shape != (NU,) or not np.all(np.isfinite(u)):
            raise ControllerError("hold: non-finite command")
        return np.asarray(np.clip(u, -self.limits, self.limits))
