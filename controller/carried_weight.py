"""Disturbance observers on the joints, and the weight the arm's reveals: pull and CoM shift.

Not in the paper, whose model is exact. A payload picked up at the flange does two things the
robust law's model lacks: it pulls the arm down, and it moves the whole system's CoM towards
the flange. The second cannot be undone at once by anything on the platform: internal forces
(the masses, the arm) do not move the CoM of the system they belong to, so a weight ``m``
joining at the lever ``r`` from the CoM starts a swing of ``m r / (M + m)``; what the law can
do is hold the arm, find the new balancing point at once and damp that swing from its start.

The observer
------------
With ``a_pfl`` the arm's joint accelerations that the model gives for the PFL's part of the
command (saturation included, the integral torques of the other outputs left out: their
coupling into the arm balances real torques the model does not see)::

    xi_dot = a_pfl + d_hat,     d_hat = (q_r_dot - xi) / tau                              (1)

so that ``d_hat_dot = (d - d_hat) / tau`` for the arm's true extra acceleration d: a
first-order estimate from the encoders' rates alone, without differentiating them. The law
subtracts ``d_hat`` from the arm's reference acceleration. The same observer runs on the
masses' rails (``q_m_dot`` for ``q_r_dot``): the pull a payload exerts on them through the
coupling, and any rail force the model lacks, is taken out of their reference the same way.

The weight
----------
A vertical force F_z at the flange accelerates the arm by ``k F_z``, ``k = (M^-1 J_z^T)_r``
(``J_z`` the flange's vertical Jacobian row). Its least-squares fit to ``d_hat`` is the weight,
its mass ``m = -(k . d_hat) / (|k|^2 g)``, and the CoM shift in the yaw frame::

    s = m r_xy / (M + m)                                                                   (2)

with r the flange's offset from the CoM in the platform's frame with the masses at the
balancing point (neither a tilt nor the masses' own strokes change it). The balancing point
follows ``-G s`` through a critically damped filter at ``omega`` (`ShiftFollower`: position,
rate and acceleration, the acceleration fed forward), so that the masses move at once but
without a step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controller.dynamics import PlatformDynamics
from description.names import QR

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

#: Below this ``|k|^2`` [(1/(kg m))^2] the arm's joints do not feel a weight at the flange.
WEIGHT_OBSERVABLE = 1e-8


@dataclass
class DisturbanceObserver:
    """Eq. (1) per actuated joint: the arm's seven, or the masses' two on their rails.

    Attributes
    ----------
    tau
        Time constant [s] (> 0).
    xi : (n,)
        The observer's state [rad/s or m/s].
    started
        `xi` has been set from a measurement (`start`).
    """

    tau: float
    xi: Vector = field(default_factory=lambda: np.zeros(7))
    started: bool = False

    @classmethod
    def for_joints(cls, tau: float, n: int) -> DisturbanceObserver:
        """An observer of time constant `tau` [s] on `n` joints."""
        return cls(tau, np.zeros(n))

    def start(self, rates: Vector) -> None:
        """Start from the joints' rates `rates` (n,): no disturbance known yet."""
        self.xi[:] = rates
        self.started = True

    def estimate(self, rates: Vector) -> Vector:
        """``d_hat`` (n,) [rad/s^2 or m/s^2] for the joints' rates `rates` (n,)."""
        return np.asarray((rates - self.xi) / self.tau)

    @staticmethod
    def derivative(a_pfl: Vector, d_hat: Vector) -> Vector:
        """``xi_dot`` (n,) for the model's joint accelerations under the PFL's command
        `a_pfl` (n,) and the estimate `d_hat` (n,)."""
        return np.asarray(a_pfl + d_hat)


def carried_weight(
    dynamics: PlatformDynamics, q_balance: Vector, d_hat: Vector
) -> tuple[float, Vector]:
    """The weight the arm's disturbance `d_hat` (7,) [rad/s^2] reveals: its mass [kg] and the
    CoM shift (2,) [m] in the yaw frame, eq. (2).

    `q_balance` (12,): the state with the masses at the balancing point (the lever's pose).
    Uses the inertia of `dynamics`' last `compute` (its ``M^-1``). Zero where the pose hides
    the weight from the joints (the flange's vertical motion needs no joint) and for a weight
    that would leave no mass at all.
    """
    r, J_z = dynamics.flange(q_balance)
    k = dynamics.solve_mass(J_z)[QR]
    kk = float(k @ k)
    if kk < WEIGHT_OBSERVABLE:
        return 0.0, np.zeros(2)
    prm = dynamics.params
    m = -float(k @ d_hat) / kk / prm.gravity
    total = prm.total_mass + m
    if total <= 0.0:
        return m, np.zeros(2)
    return m, np.asarray(m * r[:2] / total)


@dataclass
class ShiftFollower:
    """A critically damped filter that the balancing point's share of the weight follows.

    Attributes
    ----------
    omega
        Its natural frequency [rad/s].
    z : (2, 2)
        Row 0 its position, row 1 its rate, per mass [m, m/s].
    """

    omega: float
    z: Matrix = field(default_factory=lambda: np.zeros((2, 2)))

    def acceleration(self, target: Vector) -> Vector:
        """Its acceleration (2,) [m/s^2] towards `target` (2,) [m]."""
        w = self.omega
        return np.asarray(w * w * (target - self.z[0]) - 2.0 * w * self.z[1])
