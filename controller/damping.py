"""The damping controller: PD references for yaw and arm, a mass law, and the collocated PFL.

A pure class in the ros2_control sense: `DampingController.update` gets the time, the period
and the measured state passed in and returns the actuator command; it reads no clock and no
socket, and keeps no state between calls except its targets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controller.com_coordinates import com_coordinates
from controller.dynamics import DynamicsTerms, PlatformDynamics
from controller.equilibrium import balancing_mass_position
from controller.errors import ControllerError, GainError
from controller.gains import DEFAULT_D_GAMMA, DEFAULT_D_R, DEFAULT_K_GAMMA, DEFAULT_K_R
from controller.laws import LawInputs, MassLaw, diag_gain
from controller.pfl import PflWork, pfl_input, pfl_input_com
from controller.rail_guard import RailGuard
from description.names import ACTUATED, NU, QM
from description.params import N_ARM

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


@dataclass(frozen=True)
class OutputGains:
    """PD gains of ``eq:PFL_gamma_ref`` and ``eq:PFL_qr_ref`` (per joint for the arm).

    Attributes
    ----------
    D_gamma [1/s], K_gamma [1/s^2]
        Yaw damping and stiffness.
    D_r (7,) [1/s], K_r (7,) [1/s^2]
        Arm joint damping and stiffness.
    """

    D_gamma: float = DEFAULT_D_GAMMA
    K_gamma: float = DEFAULT_K_GAMMA
    D_r: Vector = field(default_factory=lambda: np.array(DEFAULT_D_R))
    K_r: Vector = field(default_factory=lambda: np.array(DEFAULT_K_R))

    @classmethod
    def from_values(
        cls,
        D_gamma: object,
        K_gamma: object,
        D_r: object,
        K_r: object,
        where: str = "gains",
    ) -> OutputGains:
        """Validate numbers (or 7-lists for the arm), naming the bad one in the error."""
        return cls(
            D_gamma=float(diag_gain(D_gamma, f"{where}.D_gamma", size=1)[0, 0]),
            K_gamma=float(diag_gain(K_gamma, f"{where}.K_gamma", size=1)[0, 0]),
            D_r=np.diag(diag_gain(D_r, f"{where}.D_r", size=N_ARM)).copy(),
            K_r=np.diag(diag_gain(K_r, f"{where}.K_r", size=N_ARM)).copy(),
        )

    def with_arm_omega_at_least(self, omega: float) -> OutputGains:
        """These gains with every arm joint's PD at least critically damped at `omega` [rad/s].

        A joint whose stiffness K_r is below ``omega**2`` gets ``D = 2 omega``, ``K = omega**2``;
        the others keep theirs. Yaw is unchanged.
        """
        slow = self.K_r < omega**2
        return OutputGains(
            D_gamma=self.D_gamma,
            K_gamma=self.K_gamma,
            D_r=np.where(slow, 2.0 * omega, self.D_r),
            K_r=np.where(slow, omega**2, self.K_r),
        )


@dataclass(frozen=True)
class Targets:
    """What the controller drives the platform to.

    Attributes
    ----------
    gamma_des
        Yaw target [rad].
    qr_des : (7,)
        Arm joint targets [rad].
    qm_star : (2,)
        Balancing mass position for `qr_des` [m] (pre-calculated, as in the paper).
    """

    gamma_des: float
    qr_des: Vector
    qm_star: Vector


@dataclass
class ControlOutput:
    """One step's result.

    Attributes
    ----------
    u : (10,)
        Actuator command [tau_yaw, f_mx, f_my, tau_1..7] after clamping [N, N m].
    u_raw : (10,)
        The command before clamping.
    y_ddot_ref : (10,)
        Reference accelerations of [gamma, q_m, q_r].
    xc : (2,)
        World x-y CoM relative to the suspension point [m].
    xc_dot : (2,)
        Its velocity [m/s].
    saturated : (10,) bool
        Which entries were clamped.
    """

    u: Vector
    u_raw: Vector
    y_ddot_ref: Vector
    xc: Vector
    xc_dot: Vector
    saturated: NDArray[np.bool_]


class DampingController:
    """Oscillation damping of the hanging platform by collocated PFL and a mass law.

    Parameters
    ----------
    dynamics
        The controller's model (its parameters may differ from the plant's).
    law
        The reference acceleration of the masses (see `controller.laws`).
    output_gains
        PD gains for yaw and arm.
    targets
        Initial targets; see `set_targets` and `targets_for`.
    limits : (10,), optional
        Actuator limits [N, N m]; the model's limits by default.
    use_com_form
        Compute u in CoM coordinates (section 3) instead of joint coordinates; same result.
    rail_guard
        Keeps the mass references off the end stops (`controller.rail_guard`); None: off.
    """

    def __init__(
        self,
        dynamics: PlatformDynamics,
        law: MassLaw,
        output_gains: OutputGains,
        targets: Targets,
        limits: Vector | None = None,
        use_com_form: bool = False,
        rail_guard: RailGuard | None = None,
    ) -> None:
        self.dynamics = dynamics
        self.law = law
        self.gains = output_gains
        self.targets = targets
        p = dynamics.params
        default_limits = np.array(
            [p.yaw_torque_limit, p.mass_force_limit, p.mass_force_limit, *p.arm_torque_limits]
        )
        self.limits = default_limits if limits is None else np.asarray(limits, dtype=float)
        if self.limits.shape != (NU,) or np.any(self.limits <= 0):
            raise GainError("actuator limits must be 10 positive numbers")
        self.use_com_form = use_com_form
        self.rail_guard = rail_guard
        #: Number of clamped entries per actuator since construction.
        self.saturation_counts = np.zeros(NU, dtype=np.int64)
        #: Number of steps the rail guard limited each mass's reference.
        self.rail_guard_counts = np.zeros(2, dtype=np.int64)
        # per-step work buffers (`pd_reference`, `pfl_input`, `output`)
        self._neg_limits = -self.limits
        self._zeros_u = np.zeros(NU)
        self._no_state = np.zeros(0)
        self._pd_tmp = np.empty(NU)
        self._pfl_work = PflWork()
        self._pd_for: Targets | None = None

    # ---- targets -------------------------------------------------------------------
    def targets_for(self, qr_des: Vector, gamma_des: float) -> Targets:
        """Targets with q_m* solved on the controller's own model (raises on a bad posture)."""
        qr = np.asarray(qr_des, dtype=float)
        if qr.shape != (N_ARM,) or not np.all(np.isfinite(qr)):
            raise ControllerError("qr_des must be 7 finite angles")
        if not np.isfinite(gamma_des):
            raise ControllerError("gamma_des must be finite")
        limits = np.asarray(self.dynamics.params.arm_joint_limits)
        bad = np.flatnonzero(np.abs(qr) > limits)
        if bad.size:
            i = int(bad[0])
            raise ControllerError(
                f"qr_des[{i + 1}] = {qr[i]:.4f} rad is outside the joint limit "
                f"+-{limits[i]:.4f} rad"
            )
        qm_star = balancing_mass_position(self.dynamics, qr, gamma_des)
        return Targets(gamma_des=float(gamma_des), qr_des=qr.copy(), qm_star=qm_star)

    def set_targets(self, targets: Targets) -> None:
        """Switch to new targets (takes effect at the next update)."""
        self.targets = targets

    # ---- the law -------------------------------------------------------------------
    def _pd_terms(self) -> tuple[Vector, Vector, Vector]:
        """PD of yaw and arm on y = [gamma, q_m, q_r] (10,): its target, D and K (mass entries 0).

        Rebuilt when `targets` is replaced (an identity check per step).
        """
        if self._pd_for is not self.targets:
            g, tg = self.gains, self.targets
            self._pd_target = np.concatenate([[tg.gamma_des], np.zeros(2), tg.qr_des])
            self._pd_D = np.concatenate([[g.D_gamma], np.zeros(2), g.D_r])
            self._pd_K = np.concatenate([[g.K_gamma], np.zeros(2), g.K_r])
            self._pd_for = self.targets
        return self._pd_target, self._pd_D, self._pd_K

    def pd_reference(self, y: Vector, y_dot: Vector, target: Vector, out: Vector) -> Vector:
        """``out = -D y_dot - K (y - target)`` (10,) for y = [gamma, q_m, q_r] [rad, m].

        The mass entries come out 0 (their D and K are 0); the caller writes the mass law
        there. Four ufuncs into `out` and one scratch buffer, nothing allocated.
        """
        _, D, K = self._pd_terms()
        tmp = self._pd_tmp
        np.subtract(y, target, out=out)
        np.multiply(out, K, out=out)
        np.multiply(y_dot, D, out=tmp)
        np.add(out, tmp, out=out)
        return np.negative(out, out=out)

    def references(self, q: Vector, qdot: Vector, terms: DynamicsTerms) -> Vector:
        """y_ddot_ref (10,): yaw and arm PD, and the mass law's acceleration.

        The CoM coordinates are built only for a law that reads them (``needs_com``).
        """
        target = self._pd_terms()[0]
        ref = self.pd_reference(q[ACTUATED], qdot[ACTUATED], target, np.empty(NU))
        com = com_coordinates(terms, qdot) if self.law.needs_com else None
        qm_ref = self.law.qm_ddot_ref(LawInputs(q, qdot, self.targets.qm_star, terms, com))
        if self.rail_guard is not None:
            qm_ref, guarded = self.rail_guard.limit(q[QM], qdot[QM], qm_ref)
            np.add(self.rail_guard_counts, guarded, out=self.rail_guard_counts)
        ref[1:3] = qm_ref
        return ref

    def update(self, t: float, period: float, q: Vector, qdot: Vector) -> ControlOutput:
        """The command for state (q, qdot) (12,) each at time `t` [s] with loop `period` [s].

        The law itself is static; `t` and `period` are taken so that the loop, not the law,
        owns time (ros2_control's convention) and so future laws may use them.
        """
        del t, period
        out, _ = self.evaluate(q, qdot)
        np.add(self.saturation_counts, out.saturated, out=self.saturation_counts)
        return out

    # ---- internal state (none here; `controller.robust` has some) -------------------
    def state_vector(self) -> Vector:
        """The controller's internal state z, shape (0,): the paper's laws are static."""
        return np.zeros(0)

    def set_state_vector(self, z: Vector) -> None:
        """Set the internal state (nothing to set for a static law)."""
        if np.asarray(z).size:
            raise ControllerError("a static law has no internal state")

    def evaluate(self, q: Vector, qdot: Vector) -> tuple[ControlOutput, Vector]:
        """The command for (q, qdot) and dz/dt (empty), without counting saturations."""
        terms = self.dynamics.compute(q, qdot)
        y_ddot_ref = self.references(q, qdot, terms)
        if self.use_com_form:
            u_raw = pfl_input_com(com_coordinates(terms, qdot), y_ddot_ref)
        else:
            u_raw = pfl_input(terms, y_ddot_ref, self._pfl_work)
        return self.output(u_raw, y_ddot_ref, terms), self._no_state

    def output(self, u_raw: Vector, y_ddot_ref: Vector, terms: DynamicsTerms) -> ControlOutput:
        """The step's `ControlOutput`: `u_raw` (10,) checked finite and clamped to the limits.

        `u_raw` and `y_ddot_ref` become the output's own arrays (the caller passes fresh ones).
        """
        # 0 * x is 0 for finite x and NaN for inf or NaN: one dot product checks all ten
        if not math.isfinite(u_raw.dot(self._zeros_u)):
            raise ControllerError("the control law produced a non-finite command")
        u = np.maximum(u_raw, self._neg_limits)  # np.clip's result, at 60 % of its cost
        np.minimum(u, self.limits, out=u)
        return ControlOutput(
            u=u,
            u_raw=u_raw,
            y_ddot_ref=y_ddot_ref,
            xc=terms.xc.copy(),
            xc_dot=terms.xc_dot.copy(),
            saturated=u != u_raw,
        )
