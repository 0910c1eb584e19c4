"""Arm-assisted swing damping: the arm's coupling joints moved in the phase that drains the swing.

Not in the paper, whose masses are its only damper. A large swing (centimetres to decimetres of
CoM) is drained slowly by the masses because they ride at nearly the CoM's own radius; the arm
hangs below the platform, far from it, and moves the swing several times as hard.

The physics
-----------
In the CoM coordinates ``qbar = [x_c, y]`` (y = [gamma, q_m, q_r], `controller.com_coordinates`)
the swing's rows carry no input::

    Mbar_cc x_c_ddot + Mbar_ca y_ddot + (Coriolis) + gbar_c(x_c) = 0,

so the swing's energy ``E = 1/2 x_c_dot^T Mbar_cc x_c_dot + V(x_c)`` changes only through the
actuated accelerations: ``dE/dt = -x_c_dot^T Mbar_ca y_ddot``. Each column of

    Mbar_ca = J_phi^-T (M_phi,a - M_phi,phi J_phi^-1 J_a)                                  (1)

is the swing's angular momentum per unit rate of that joint (``M_phi,a``) less what the joint's
CoM motion ``J_a`` would carry if it swung with the pendulum's own inertia: it vanishes for a
body that translates at the CoM's radius (then x_c is a free pendulum whatever the body does:
the pivot's angular momentum ``M L_c x_c_dot`` sees only the CoM) and grows with how far from
that radius the moving mass sits and how much of it turns. The masses ride 0.1-0.3 m from the
CoM's radius (``Mbar_cm = diag(-0.163, -0.313)`` kg against ``Mbar_cc`` = 45 kg); the arm's
links hang 0.3-1 m below the platform, and joint 2 swings 10 kg of them through their own
rotation: ``Mbar_c,q2 = (0.269, -0.269)`` kg m/rad at the paper's arm target, joint 4
``(0.107, -0.107)``, joint 1 ``(-0.139, -0.139)``. Joints 2 and 4 act along the diagonal swing
a roll = pitch tilt starts; joint 1 acts across it, and turning about the yaw axis loads the
propeller, so it is not used. Joints 3, 5-7 couple 100 times less.

The law
-------
Over one swing period the energy taken out is largest when each joint's acceleration follows
``+ (Mbar_ca^T x_c_dot)_j`` with the largest stroke: a square-wave position target on the side
*opposite* that drive (its fundamental's acceleration is in phase with the drive, so
``dE/dt = -c omega^2 |Mbar_ca^T x_c_dot|^2 < 0``), as the masses' swing mode does:

    d_j   = (Mbar_ca^T v_lead)_j,   v_lead = v cos(omega tau) - omega x sin(omega tau)     (2)
    q_d,j = mid_j - half_j tanh(d_j / (|Mbar_ca,j| v_s))                                    (3)
    a_j   = sat_A(w^2 (q_d,j - q_j - q_dot_j |q_dot_j| / (1.6 A)) - 2 w q_dot_j)            (4)

with (x, v) the narrow-band swing estimate (`controller.estimators.SwingEstimator`) turned into
the world, ``tau`` the lead that centres the joint's transfer on the drive's zero crossing,
``[mid - half, mid + half]`` the stroke ``target +- stroke`` within the joint's limits less a
margin, its half-width ``stroke_ratio`` per metre of swing amplitude up to the whole (the
midpoint as near the target as that leaves room for), ``v_s`` the CoM speed over which the
push saturates, and (4) a near time-optimal approach at up to A rad/s^2 (braking planned at
80 % of it). A joint-limit guard, the rail guard's rule
(`controller.rail_guard`) on the joint's range, keeps each reference from running the joint
into its limit:

    q_ddot <= (sqrt(2 b d_up) - q_dot) / tau_g,   q_ddot >= (-sqrt(2 b d_lo) - q_dot) / tau_g.  (5)

The joints' references blend with the law's own (its PD to the arm target) by a share s that
follows the mode over ``fade`` seconds: ``ref = (1 - s) ref_law + s a``. The mode is on while
the swing amplitude ``max hypot(x, v / omega)`` is above ``enter`` (off below ``exit``), the
operator allows it and no manipulation is under way (the robust law: no shaped yaw or arm move
in progress); off, the arm returns to its target through the law's PD. The torque stays
within the drive's limit through A: the PFL's torque is ``Lambda a + g_r``, and joint 2
carries 59 N m of the arm's weight of its 176 N m.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from controller.dynamics import DynamicsTerms
from controller.estimators import yaw_rotation
from controller.gains import ArmSwingConfig as ArmSwingConfig  # the mode's settings
from description.names import PHI, QR
from description.params import SystemParams

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


def arm_coupling(terms: DynamicsTerms) -> Matrix:
    """``Mbar_cr`` (2, 7) [kg m/rad]: the swing rows of eq. (1) for the arm's columns (world).

    From the model's inertia ``terms.M`` and CoM Jacobian ``terms.Jc`` at the state they were
    computed at: ``J_phi^-T (M_phi,r - M_phi,phi J_phi^-1 J_r)``.
    """
    J_phi = terms.Jc[:, PHI]
    A = np.linalg.inv(J_phi)
    M = terms.M
    return np.asarray(A.T @ (M[PHI, QR] - M[PHI, PHI] @ (A @ terms.Jc[:, QR])))


class ArmSwingDamper:
    """The mode (module docstring): its switch, its share and the joints' references.

    Parameters
    ----------
    params
        The controller's model: the swing's frequency ``sqrt(g / L)`` and the joint limits.
    config
        The mode's settings.

    Attributes
    ----------
    on
        The mode runs (the hysteresis' state).
    share
        Its blend with the law's arm references, 0..1.
    allowed
        The operator allows it (at run time, beside `ArmSwingConfig.enabled`).
    steps, guarded
        Counters: steps with a share above zero; steps in which the joint-limit guard acted.
    """

    def __init__(self, params: SystemParams, config: ArmSwingConfig | None = None) -> None:
        self.config = cfg = config or ArmSwingConfig()
        self.omega_p = math.sqrt(params.gravity / params.wire_length)
        self._idx = np.asarray(cfg.joints, dtype=int)
        self._lim = np.asarray(params.arm_joint_limits, dtype=float)[self._idx] - cfg.limit_margin
        self._stroke = np.asarray(cfg.stroke, dtype=float)
        self._A = np.asarray(cfg.accel_limit, dtype=float)
        c, s = math.cos(self.omega_p * cfg.lead), math.sin(self.omega_p * cfg.lead)
        self._lead = (c, s)
        self.on = False
        self.share = 0.0
        self.allowed = True
        self.steps = 0
        self.guarded = 0
        self._last_guarded = False

    def amplitude(self, h: Matrix) -> float:
        """The swing's largest amplitude over both axes ``max hypot(x, v / omega)`` [m].

        `h` (2, 2): the swing estimate, row 0 the CoM position [m], row 1 its velocity [m/s].
        """
        return float(np.max(np.hypot(h[0], h[1] / self.omega_p)))

    def stroke(self, target: Vector, amplitude: float = math.inf) -> tuple[Vector, Vector]:
        """Midpoint and half-width (k,) each [rad] of the coupling joints' stroke around
        `target` (7,), within their limits less the margin, for a swing of `amplitude` [m].

        The half-width is ``stroke_ratio`` per metre of swing up to the whole stroke, and the
        midpoint as near the target as that leaves room for: a large swing takes the whole
        range, a small one swings the joints about their targets, so that the mode ends with
        the arm where the law's PD holds it (its return then excites no new swing).
        """
        t = np.asarray(target, dtype=float)[self._idx]
        lo = np.maximum(t - self._stroke, -self._lim)
        hi = np.minimum(t + self._stroke, self._lim)
        hi = np.maximum(hi, lo)  # a target outside the margin: no stroke
        half = np.minimum(0.5 * (hi - lo), self.config.stroke_ratio * amplitude)
        return np.clip(t, lo + half, hi - half), half

    def reference(
        self,
        law_ref: Vector,
        q_r: Vector,
        q_r_dot: Vector,
        target: Vector,
        h: Matrix,
        gamma: float,
        coupling: Matrix,
    ) -> Vector:
        """The arm's reference accelerations (7,) [rad/s^2]: the law's, blended with eq. (4).

        Parameters
        ----------
        law_ref : (7,)
            The law's own arm references (its PD to the target) [rad/s^2].
        q_r, q_r_dot : (7,)
            The arm's joint angles [rad] and rates [rad/s].
        target : (7,)
            The arm's target [rad].
        h : (2, 2)
            The swing estimate in the yaw frame: row 0 the CoM position [m], row 1 its
            velocity [m/s] (`SwingEstimator.h`).
        gamma
            Yaw [rad] (the estimate's frame to the world's).
        coupling : (2, 7)
            ``Mbar_cr`` in the world [kg m/rad] (`arm_coupling`).

        Does not change the state (`advance` does). Returns a new array, `law_ref` itself
        (copied) while the share is zero.
        """
        out = np.array(law_ref, dtype=float)
        self._last_guarded = False
        if self.share <= 0.0:
            return out
        cfg = self.config
        R = yaw_rotation(gamma)
        x, v = R @ h[0], R @ h[1]
        c, s = self._lead
        v_lead = v * c - self.omega_p * x * s  # eq. (2)
        C = np.asarray(coupling)[:, self._idx]
        drive = C.T @ v_lead
        scale = np.maximum(np.hypot(C[0], C[1]), 1e-9) * cfg.speed
        mid, half = self.stroke(target, self.amplitude(h))
        q_d = mid - half * np.tanh(drive / scale)  # eq. (3)
        q = np.asarray(q_r, dtype=float)[self._idx]
        qd = np.asarray(q_r_dot, dtype=float)[self._idx]
        w, A = cfg.omega, self._A
        a = w * w * (q_d - q - qd * np.abs(qd) / (1.6 * A)) - 2.0 * w * qd  # eq. (4)
        a = np.clip(a, -A, A)
        # eq. (5): the braking distance to each limit bounds the speed the reference may ask
        d_up, d_lo = self._lim - q, q + self._lim
        v_up = np.sign(d_up) * np.sqrt(2.0 * cfg.brake * np.abs(d_up))
        v_lo = np.sign(d_lo) * np.sqrt(2.0 * cfg.brake * np.abs(d_lo))
        tau_g = cfg.guard_tau
        guarded = np.minimum(np.maximum(a, (-v_lo - qd) / tau_g), (v_up - qd) / tau_g)
        self._last_guarded = bool(np.any(guarded != a))
        sh = self.share
        out[self._idx] = (1.0 - sh) * out[self._idx] + sh * guarded
        return out

    def advance(self, period: float, h: Matrix, manipulating: bool = False) -> None:
        """Advance the switch and the share by `period` [s] for the swing estimate `h` (2, 2).

        The mode runs while the swing is above `enter` (until it falls below `exit`), the
        config and the operator allow it and `manipulating` is False.
        """
        cfg = self.config
        amp = self.amplitude(h)
        may = cfg.enabled and self.allowed and not manipulating
        self.on = may and amp > (cfg.exit if self.on else cfg.enter)
        self.steps += self.share > 0.0
        self.guarded += self._last_guarded
        sh = self.share + period * (float(self.on) - self.share) / cfg.fade
        # the blend ends exactly: below 0.1 % the law's own reference takes the joints alone
        self.share = 0.0 if (not self.on and sh < 1e-3) else min(max(sh, 0.0), 1.0)

    def reset(self) -> None:
        """Stop the mode at once (the share drops to zero)."""
        self.on = False
        self.share = 0.0
