"""The robust law: the paper's proposed law made to fly on a platform that is not its model.

Not one of the paper's four laws (those stay exactly as published in `controller.laws`); it is
built on Theorem 2's law, ``eq:qm_ref_final``, and adds what a real platform needs
(docs/control.md, "Flying a real platform"):

1. **Attitude estimate** (`controller.estimators.AttitudeObserver`): the law reads roll, pitch
   and their rates from a Kalman filter on the IMU attitude and gyro, driven by the model's
   acceleration, instead of the raw samples, so that IMU noise does not become mass motion.
2. **Balance offset** (`controller.estimators.BalanceObserver`): the model's CoM error ``b``
   (yaw frame) is estimated from the model's x_c at rest. The law uses ``x_c - R(gamma) b`` in
   place of x_c, the balancing point ``q_m* + G b`` with ``G = (dx_c/dq_m)^-1 R(gamma_des)`` at
   the level target, and takes the model's gravity error ``K_g R b`` out of the PFL's roll and
   pitch gravity. At an equilibrium of the loop ``b`` equals the model's x_c, so
   ``x_c - R b = 0``, the masses sit at ``q_m* + G b`` (their integral) and the model's x_c
   there at phi = 0 equals ``R b`` too: the platform is level per the IMU, and since the true
   CoM is under the pivot at rest, the masses are at the **true** balancing point.
3. **Integral action** on every output (yaw, masses, arm), added as torques and forces
   ``-Lambda_jj K_i,j int(e_j) dt`` (Lambda_jj: the model's effective inertia of output j at the
   target), with ``K_i,j = integral_ratio D_j K_j`` (Routh: the PID of each output is stable for
   ratios < 1; for the masses D_j, K_j are D D_m and D K_m). It removes the sag that a wrong arm
   mass leaves under the PFL, and the mass offset that a wrong rail force (an IMU bias tilts the
   model's rails) would leave. The integral is kept within ``integral_limit`` of each
   actuator's limit; steps that needed it are counted.
4. **The stroke**: the mass reference is written as a target offset from the balancing point,
   ``e_d = K_m^-1 Mbar_cm^T (D_c x_c_dot + K_c x_c)``, ``qm_ddot_ref = D (K_m (e_d - e) - D_m
   e_dot)`` (unclipped, exactly ``eq:qm_ref_final``); e_d is kept within the stroke between the
   balancing point and the rail guard's soft limits, the acceleration within ``accel_limit``.
5. **Swing mode** for large swings (CoM swing amplitude ``sqrt(x_c^2 + (x_c_dot/omega_p)^2)``
   above ``swing_enter``, back below ``swing_exit``): the masses run the whole stroke in the
   phase that takes energy out of the swing through the coupling Mbar_cm,
   ``e_d = mid - half tanh(sign(Mbar_cm) x_c_dot / swing_speed)``, tracked at ``swing_omega``.
6. **Input shaping and deadband**: new yaw and arm targets are reached through a ZVD shaper on
   the model's pendulum period (the move leaves little swing); CoM swings below ``deadband`` are
   not chased (the masses would move 40 times as far).

The observers' and integrators' state is explicit (`state_vector`) and its time derivative is
returned beside the command by `RobustDampingController.evaluate`, so the loop with them can be
linearized (`controller.robust_tuning`).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from controller.damping import ControlOutput, DampingController, OutputGains, Targets
from controller.dynamics import PlatformDynamics
from controller.equilibrium import equilibrium_state
from controller.errors import ControllerError, ModelError
from controller.estimators import (
    AttitudeObserver,
    BalanceObserver,
    kalman_gain,
    yaw_rotation,
)
from controller.gains import LAW_GAIN_NAMES, PROPOSED_PART, ROBUST_LAW, SCALAR_GAINS, check_gains
from controller.laws import LawInputs
from controller.rail_guard import RailGuard
from description.names import ACTUATED, NQ, NU, PHI, QM, QR, YAW

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

#: The robust law's gains (`controller.gains` holds the table, its ranges and defaults).
ROBUST_GAIN_NAMES: tuple[str, ...] = LAW_GAIN_NAMES[ROBUST_LAW]

#: Sample period the estimator's noise figures refer to when the loop gives none [s].
_NOMINAL_SAMPLE = 0.005
#: A gap longer than this between updates restarts the attitude observer [s].
_RESTART_GAP = 0.25


@dataclass(frozen=True)
class RobustLaw:
    """The robust law's mass reference and its gains (`controller.robust`).

    Attributes
    ----------
    D, D_c, K_c, D_m, K_m : (2, 2)
        Theorem 2's gains, in the same places of the same law.
    scalars
        The remaining gains by name (`SCALAR_GAINS` gives units and ranges).
    """

    D: Matrix
    D_c: Matrix
    K_c: Matrix
    D_m: Matrix
    K_m: Matrix
    scalars: Mapping[str, float]
    name: ClassVar[str] = "robust"
    needs_com: ClassVar[bool] = True

    def __getattr__(self, key: str) -> float:
        try:
            return float(self.__dict__["scalars"][key])
        except KeyError:
            raise AttributeError(key) from None

    @classmethod
    def from_gains(cls, gains: Mapping[str, Any], where: str = "gains.robust") -> RobustLaw:
        """Validate `gains` (every name of `ROBUST_GAIN_NAMES`), naming a bad key on error."""
        mats = check_gains(ROBUST_LAW, gains, where)
        scalars = {n: float(gains[n]) for n in SCALAR_GAINS}
        return cls(scalars=scalars, **mats)

    def mass_demand(self, M_cm: Matrix, xc: Vector, xc_dot: Vector) -> Vector:
        """The masses' offset from the balancing point the law asks for (2,) [m].

        ``e_d = K_m^-1 Mbar_cm^T (D_c xc_dot + K_c xc)`` for the coupling block `M_cm` (2, 2)
        [kg], the CoM `xc` [m] and its velocity `xc_dot` [m/s] (2,) each: the quasi-static mass
        offset of Theorem 2's law, before the caller keeps it within the stroke.
        """
        (m00, m01), (m10, m11) = np.asarray(M_cm, dtype=float).tolist()
        x0, x1 = np.asarray(xc, dtype=float).tolist()
        v0, v1 = np.asarray(xc_dot, dtype=float).tolist()
        return np.array(self.mass_demand_xy(m00, m01, m10, m11, x0, x1, v0, v1))

    def mass_demand_xy(
        self,
        m00: float,
        m01: float,
        m10: float,
        m11: float,
        x0: float,
        x1: float,
        v0: float,
        v1: float,
    ) -> tuple[float, float]:
        """`mass_demand` on Python floats: M_cm's entries m_ij, x_c = (x0, x1), its rate (v0, v1).

        The gains are diagonal (`diag_gain`), so ``K_m^-1`` is a division per axis.
        """
        (d_c0, d_c1), (k_c0, k_c1), (k_m0, k_m1) = self._diag_pairs[1:4]
        f0 = d_c0 * v0 + k_c0 * x0
        f1 = d_c1 * v1 + k_c1 * x1
        return (m00 * f0 + m10 * f1) / k_m0, (m01 * f0 + m11 * f1) / k_m1

    def reference(self, e_target: Vector, e: Vector, e_dot: Vector) -> Vector:
        """``qm_ddot_ref = D (K_m (e_d - e) - D_m e_dot)`` (2,) [m/s^2], within accel_limit.

        With `e_target` the unclipped `mass_demand`, this is ``eq:qm_ref_final``:
        ``D (Mbar_cm^T (D_c xc_dot + K_c xc) - D_m qm_dot - K_m (q_m - q_m*))``.
        """
        t0, t1 = np.asarray(e_target, dtype=float).tolist()
        e0, e1 = np.asarray(e, dtype=float).tolist()
        r0, r1 = np.asarray(e_dot, dtype=float).tolist()
        return np.array(self.reference_xy(t0, t1, e0, e1, r0, r1))

    def reference_xy(
        self, t0: float, t1: float, e0: float, e1: float, r0: float, r1: float
    ) -> tuple[float, float]:
        """`reference` on Python floats: e_d = (t0, t1), e = (e0, e1), e_dot = (r0, r1)."""
        (d0, d1), _, _, (k_m0, k_m1), (d_m0, d_m1) = self._diag_pairs
        lim = self._accel_limit
        a0 = d0 * (k_m0 * (t0 - e0) - d_m0 * r0)
        a1 = d1 * (k_m1 * (t1 - e1) - d_m1 * r1)
        return min(max(a0, -lim), lim), min(max(a1, -lim), lim)

    @cached_property
    def _diag_pairs(self) -> tuple[tuple[float, float], ...]:
        """The diagonals of D, D_c, K_c, K_m, D_m as float pairs (the per-step forms read them)."""
        return tuple(
            (float(m[0, 0]), float(m[1, 1]))
            for m in (self.D, self.D_c, self.K_c, self.K_m, self.D_m)
        )

    @cached_property
    def _accel_limit(self) -> float:
        return float(self.scalars["accel_limit"])

    def qm_ddot_ref(self, x: LawInputs) -> Vector:
        """The law without the stroke: exactly ``eq:qm_ref_final`` on the inputs of `x`."""
        assert x.com is not None, "this law needs the CoM coordinates"
        coupling = x.com.M_cm.T @ (self.D_c @ x.terms.xc_dot + self.K_c @ x.terms.xc)
        pd = self.D_m @ x.qdot[QM] + self.K_m @ (x.q[QM] - x.qm_star)
        return np.asarray(self.D @ (coupling - pd))

    def gains(self) -> dict[str, list[float]]:
        out = {n: [float(v) for v in np.diag(getattr(self, n))] for n in PROPOSED_PART}
        out.update({k: [v] for k, v in self.scalars.items()})
        return out


@dataclass
class RobustDiagnostics:
    """What the robust law knows beyond the command (for telemetry and tests).

    Attributes
    ----------
    balance_offset : (2,)
        The CoM error estimate b [m] (yaw frame).
    qm_star : (2,)
        The balancing point the law drives the masses to [m].
    phi_estimate : (2,)
        Estimated roll, pitch [rad].
    disturbance : (2,)
        The attitude observer's acceleration disturbance [rad/s^2].
    swing_mode
        The swing mode is on.
    stroke_limited, swing_steps, integral_clamped, restarts
        Counters: steps where the mass target was cut to the stroke, steps in swing mode,
        steps where the integral torque was limited, attitude observer restarts after a gap.
    """

    balance_offset: Vector
    qm_star: Vector
    phi_estimate: Vector
    disturbance: Vector
    swing_mode: bool
    stroke_limited: int
    swing_steps: int
    integral_clamped: int
    restarts: int


class RobustDampingController(DampingController):
    """The proposed law with estimators, integral action and the stroke (module docstring).

    Same interface as `DampingController`; `update` additionally advances the internal state by
    `period`. Parameters as `DampingController`, with `law` a `RobustLaw` and `sample_period`
    the IMU's sample period the estimator's noise figures refer to [s].
    """

    def __init__(
        self,
        dynamics: PlatformDynamics,
        law: RobustLaw,
        output_gains: OutputGains,
        targets: Targets,
        limits: Vector | None = None,
        rail_guard: RailGuard | None = None,
        sample_period: float = _NOMINAL_SAMPLE,
    ) -> None:
        super().__init__(dynamics, law, output_gains, targets, limits, False, rail_guard)
        self.robust = law
        L = kalman_gain(
            law.est_attitude_noise,
            law.est_rate_noise,
            sample_period,
            law.est_accel_noise,
            law.est_disturbance_rate,
        )
        self.attitude = AttitudeObserver.with_gain(L)
        self.balance = BalanceObserver.create(law.tau_b, limit=dynamics.params.rail_travel)
        g = output_gains
        # PID on every output y = [gamma, q_m, q_r]: D, K of its PD, K_i = ratio D K (Routh)
        self._D_out = np.concatenate([[g.D_gamma], np.diag(law.D @ law.D_m), g.D_r])
        self._K_out = np.concatenate([[g.K_gamma], np.diag(law.D @ law.K_m), g.K_r])
        self._K_i = law.integral_ratio * self._D_out * self._K_out
        self.integral = np.zeros(NU)  # int(e) dt of [gamma, q_m - q_m*, q_r] [rad s, m s]
        self.stroke_limited = 0
        self.integral_clamped = 0
        self.restarts = 0
        self._t_last: float | None = None
        self._last_over = False
        self._last_cut = False
        self._last_xc_yaw = (0.0, 0.0)  # the model's x_c in the yaw frame [m], last evaluate
        self._swing = False
        self._last_swing = False
        self.swing_steps = 0
        self._omega_p = math.sqrt(dynamics.params.gravity / dynamics.params.wire_length)
        #: The deadband applies (`controller.robust_tuning` switches it off to linearize the
        #: law that acts outside it).
        self.deadband_active = True
        # start of the shaped move (yaw and arm, (8,)) and the time now; None before the first
        # update, which starts a move from where yaw and arm are measured
        self._shape_from: Vector | None = None
        self._shape_t: float | None = None
        # per-step work buffers (`evaluate`, `update`)
        self._qe, self._ve, self._rhs = np.empty(NQ), np.empty(NQ), np.empty(NQ)
        # their y = [gamma, q_m, q_r] parts, and that of the model's bias; the views of the
        # terms the step reads as floats: Jc's roll, pitch and mass columns (2, 5), M's roll
        # and pitch rows up to the masses (2, 5) (the terms' arrays are the same at every
        # step, `PlatformDynamics`)
        self._qe_a, self._ve_a, self._rhs_a = (x[ACTUATED] for x in (self._qe, self._ve, self._rhs))
        terms = dynamics.terms
        self._nle_a = terms.nle[ACTUATED]
        self._Jc5, self._M5 = terms.Jc[:, :5], terms.M[PHI, :5]
        # the PFL's views of M (all rows x actuated columns, actuated x passive) and its work
        self._M_xa, self._M_ap = terms.M[:, ACTUATED], terms.M[ACTUATED, PHI]
        self._w, self._a_p = np.empty(NQ), np.empty(2)
        self._w_a = self._w[ACTUATED]
        self._u_int, self._abs_u_int = np.empty(NU), np.empty(NU)
        self._over = np.empty(NU, dtype=bool)
        self._none_saturated = np.zeros(NU, dtype=bool).tobytes()
        self._last_saturated = False
        self._law_diag = law._diag_pairs
        guard = rail_guard
        self._guard = (
            None if guard is None else (guard.travel - guard.margin, 2.0 * guard.brake, guard.tau)
        )
        # the PD of yaw and arm on y: D and -K (mass entries 0: the mass law goes there)
        self._pd_D = np.concatenate([[g.D_gamma], np.zeros(2), g.D_r])
        self._pd_negK = -np.concatenate([[g.K_gamma], np.zeros(2), g.K_r])
        sc = law.scalars
        self._swing_gains = tuple(
            float(sc[k]) for k in ("swing_enter", "swing_exit", "swing_speed", "swing_omega")
        )
        self._accel_limit = float(sc["accel_limit"])
        self._deadband = float(sc["deadband"])
        self._integral_band = float(sc["integral_band"])
        self._last_s: list[list[float]] = [[0.0, 0.0]] * 3  # the attitude state, last evaluate
        self._last_ds: list[float] = [0.0] * 6  # its derivative, axis-major
        # the integral and its derivative that evaluate last read and gave (`update`)
        self._d_int, self._int_step = np.zeros(NU), np.empty(NU)  # d_int/dt, last evaluate
        self._last_db = (0.0, 0.0)
        self._last_b = [0.0, 0.0]  # the balance estimate, last evaluate
        self._s_flat = self.attitude.s.reshape(-1)  # a view: s row by row
        # the PD's targets on y that `_y_targets` last gave (mass entries written per step),
        # and for what: (target, start of the move, share); its scratch, and y's error
        self._y_target, self._tmp8, self._err = np.zeros(NU), np.empty(NU - 2), np.empty(NU)
        self._target_key: tuple[Vector, Vector | None, float] | None = None
        self._prepare_targets()

    # ---- targets -----------------------------------------------------------------------
    def set_targets(self, targets: Targets) -> None:
        """Switch to new targets; yaw and arm move to them through the input shaper."""
        if hasattr(self, "balance"):
            now = self._out_target()
            super().set_targets(targets)
            self._prepare_targets()
            if self._shape_t is not None:
                self._shape_from = now
                self._shape_t0 = self._shape_t
        else:
            super().set_targets(targets)

    def _prepare_targets(self) -> None:
        """The CoM's lever from the masses, and the joints' effective inertia, at the target."""
        tg = self.targets
        q_eq = equilibrium_state(tg.qm_star, tg.qr_des, tg.gamma_des)
        S = self.dynamics.com_jacobian(q_eq)[:2, QM]  # d x_c / d q_m at phi = 0 (world)
        try:
            S_inv = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            raise ControllerError("the masses cannot move the CoM at this target") from None
        self._G = S_inv @ yaw_rotation(tg.gamma_des)
        # K_g = d g_phi / d x_c at the level target [N m / m]: the model's gravity error for a
        # CoM error, which the PFL must not try to correct with the masses
        h = 1e-4
        dg = np.zeros((2, 2))
        for k in range(2):
            step = np.zeros(NQ)
            step[QM.start + k] = h
            dg[:, k] = (
                self.dynamics.gravity(q_eq + step)[PHI] - self.dynamics.gravity(q_eq - step)[PHI]
            ) / (2 * h)
        self._K_g = dg @ S_inv
        M = self.dynamics.mass_matrix(q_eq)
        lam = np.linalg.inv(np.linalg.inv(M)[ACTUATED, ACTUATED])
        self._lam_out = np.diag(lam)  # every output has integral action
        self._int_torque_limit = self.robust.integral_limit * self.limits
        # the per-step forms of the above (`evaluate`)
        self._int_gain = -self._lam_out * self._K_i  # u_int = int_gain * integral
        self._G_pairs = tuple(tuple(r) for r in self._G.tolist())
        self._K_g_pairs = tuple(tuple(r) for r in self._K_g.tolist())
        self._qm_star_pair = tuple(np.asarray(tg.qm_star, dtype=float).tolist())
        self._final_out = np.concatenate([[tg.gamma_des], tg.qr_des])
        soft = self.dynamics.params.rail_travel - (
            self.rail_guard.margin if self.rail_guard is not None else 0.0
        )
        self._soft = soft
        # ZVD input shaper on the yaw and arm targets: three steps of 1/4, 1/2, 1/4 at 0, T/2,
        # T of the model's pendulum period T = 2 pi sqrt(I_phiphi / (M g L_c)); a new target
        # then leaves (almost) no swing at the pendulum frequency, robust to +-15 % error in T
        com_z = float(self.dynamics.com(q_eq)[2])
        p = self.dynamics.params
        omega = math.sqrt(p.total_mass * p.gravity * abs(com_z) / float(M[0, 0]))
        period = 2.0 * math.pi / omega
        self._shaper = (
            ((0.25, 0.0), (0.5, period / 2), (0.25, period))
            if self.robust.shaping > 0
            else ((1.0, 0.0),)
        )
        self._shape_t0 = 0.0
        self._full_share = sum(a for a, _ in self._shaper)
        # the share reached once past each step (the steps' delays ascend): the running sums
        # in sum()'s order, 0 before the first (`_y_targets`)
        self._shape_delays = [delay for _, delay in self._shaper]
        shares: list[float] = [0]
        for a, _ in self._shaper:
            shares.append(shares[-1] + a)
        self._shape_shares = shares

    def _out_target(self) -> Vector:
        """The yaw and arm targets (8,) [rad] the PD follows now (`shape_at`)."""
        final = self._final_out.copy()
        if self._shape_from is None or self._shape_t is None:
            return final
        tau = self._shape_t - self._shape_t0
        share = sum(a for a, delay in self._shaper if tau >= delay)
        return np.asarray(self._shape_from + share * (final - self._shape_from))

    def _y_targets(self) -> Vector:
        """`_out_target` as the PD's targets on y (10,) [rad]: yaw at 0, the arm at 3: (1 and 2
        are the caller's to write).

        The shaper's output changes only at its steps: when the target, the move's start and
        the share reached are those of the last call, its array is returned as it is.
        """
        final, start, last = self._final_out, self._shape_from, self._target_key
        if start is None or self._shape_t is None:
            start, share = None, 1.0
        else:
            # the sum of the steps whose delay tau has reached (`_out_target`)
            tau = self._shape_t - self._shape_t0
            share = (
                self._shape_shares[bisect.bisect_right(self._shape_delays, tau)]
                if tau == tau  # (a NaN reaches no step)
                else 0
            )
        y_target = self._y_target
        if last is not None and last[0] is final and last[1] is start and last[2] == share:
            return y_target
        if start is None:
            shaped = final
        else:  # start + share (final - start), as `_out_target`
            shaped = np.subtract(final, start, out=self._tmp8)
            np.multiply(shaped, share, out=shaped)
            np.add(shaped, start, out=shaped)
        y_target[0] = shaped[0]
        y_target[3:] = shaped[1:]
        self._target_key = (final, start, share)
        return y_target

    def integral_torque(self) -> Vector:
        """The integral action's command now, ``-Lambda K_i int(e) dt`` within its limit (10,)
        [N m, N]: what the law has learned of the model's error (the arm's gravity, a payload,
        a rail force), for a hold that must not forget it (`controller.hold.GravityHold`)."""
        u = self._int_gain * self.integral
        return np.asarray(np.clip(u, -self._int_torque_limit, self._int_torque_limit))

    def balancing_point(self) -> Vector:
        """The balancing mass position the law drives to now, ``q_m* + G b`` (2,) [m]."""
        return np.asarray(self.targets.qm_star + self._G @ self.balance.b)

    # ---- state for linearization ---------------------------------------------------------
    def state_vector(self) -> Vector:
        """z = [attitude state (6, axis-major), b (2), integral (10)], shape (18,)."""
        return np.concatenate([self.attitude.s.T.ravel(), self.balance.b, self.integral])

    def set_state_vector(self, z: Vector) -> None:
        """Set the internal state from `z` (18,) (see `state_vector`)."""
        self.attitude.s[:] = np.asarray(z[:6]).reshape(2, 3).T
        self.attitude.started = True
        self.balance.b[:] = z[6:8]
        self.integral[:] = z[8:18]

    def reset(self) -> None:
        """Restart the attitude observer at the next sample (b and integrals are kept)."""
        self.attitude.reset()
        self._t_last = None

    # ---- the law -----------------------------------------------------------------------
    def evaluate(self, q: Vector, qdot: Vector) -> tuple[ControlOutput, Vector]:
        """The command for measurement (q, qdot) (12,) each, and dz/dt (18,).

        q[PHI] and qdot[PHI] are the IMU's attitude and rates; the rest are the drives'
        encoders. Does not change the internal state (`_command` says how it is worked).
        """
        out = self._command(q, qdot)
        return out, np.array([*self._last_ds, *self._last_db, *self._d_int.tolist()])

    def _command(self, q: Vector, qdot: Vector) -> ControlOutput:
        """`evaluate`'s command; the parts of dz/dt are left in ``_last_ds`` (the attitude
        state's, axis-major), ``_last_db`` (the balance estimate's) and ``_d_int`` (the
        integral's), with the attitude state and the balance estimate read in ``_last_s`` and
        ``_last_b`` and the model's x_c in the yaw frame in ``_last_xc_yaw`` (`update` advances
        the state with them).

        The two-axis quantities (roll/pitch, the masses, x_c, the 2 x 2 blocks) are worked on
        Python floats, the ten outputs in preallocated buffers, each in the order of operations
        of the array code this replaced (`controller.com_coordinates.com_coupling`,
        `controller.pfl.pfl_input`, `controller.rail_guard.RailGuard.limit_xy`,
        `DampingController.output`), so that the numbers are the same to the last bit
        (tests/controller/test_robust.py replays a recorded run).
        """
        obs = self.attitude
        if not obs.started:
            obs.start(q[PHI], qdot[PHI])
        s_rows = obs.s.tolist()
        (p0, p1), (r0, r1), _ = s_rows
        qe, ve = self._qe, self._ve
        qe[:] = q
        ve[:] = qdot
        qe[0], qe[1], ve[0], ve[1] = p0, p1, r0, r1
        terms = self.dynamics.compute(qe, ve)
        ya, va = self._qe_a.tolist(), self._ve_a.tolist()  # y = [gamma, q_m, q_r] and its rate
        gamma, qm0, qm1 = ya[0], ya[1], ya[2]
        vm0, vm1 = va[1], va[2]
        c, s = math.cos(gamma), math.sin(gamma)  # R(gamma), yaw frame to world
        b0, b1 = self._last_b = self.balance.b.tolist()
        bw0, bw1 = c * b0 - s * b1, s * b0 + c * b1  # b in the world
        x0, x1 = terms.xc.tolist()
        v0, v1 = terms.xc_dot.tolist()
        xc0, xc1 = x0 - bw0, x1 - bw1  # x_c corrected by the CoM error
        # the model, corrected by its CoM error: K_g b_world out of the roll/pitch gravity
        (kg00, kg01), (kg10, kg11) = self._K_g_pairs
        nle = terms.nle
        n0 = nle.item(0) - (kg00 * bw0 + kg01 * bw1)
        n1 = nle.item(1) - (kg10 * bw0 + kg11 * bw1)
        nle[0], nle[1] = n0, n1
        (g00, g01), (g10, g11) = self._G_pairs
        s0, s1 = self._qm_star_pair
        qs0, qs1 = s0 + (g00 * b0 + g01 * b1), s1 + (g10 * b0 + g11 * b1)  # balancing point
        soft = self._soft
        lo0, lo1, hi0, hi1 = -soft - qs0, -soft - qs1, soft - qs0, soft - qs1
        e0, e1 = qm0 - qs0, qm1 - qs1
        # M's roll-pitch block and M_cm, as `controller.com_coordinates.com_coupling` (same
        # floats, same order): M_cm = A^T (M_phim - M_phiphi A J_m), A = J_phi^-1
        (ja, jb, _, j03, j04), (jc, jd, _, j13, j14) = self._Jc5.tolist()
        det = ja * jd - jb * jc
        if not math.isfinite(det) or abs(det) < 1e-9:
            raise ModelError(
                "the CoM Jacobian is singular in roll/pitch (platform near horizontal?)"
            )
        a00, a01, a10, a11 = jd / det, -jb / det, -jc / det, ja / det
        (p00, p01, _, m03, m04), (p10, p11, _, m13, m14) = self._M5.tolist()
        b00, b01 = a00 * j03 + a01 * j13, a00 * j04 + a01 * j14  # A J_m
        b10, b11 = a10 * j03 + a11 * j13, a10 * j04 + a11 * j14
        r00, r01 = m03 - (p00 * b00 + p01 * b10), m04 - (p00 * b01 + p01 * b11)
        r10, r11 = m13 - (p10 * b00 + p11 * b10), m14 - (p10 * b01 + p11 * b11)
        m00, m01 = a00 * r00 + a10 * r10, a00 * r01 + a10 * r11
        m10, m11 = a01 * r00 + a11 * r10, a01 * r01 + a11 * r11
        # x_c and its rate in the yaw frame, and the swing amplitude per axis
        y0, y1 = c * xc0 + s * xc1, -s * xc0 + c * xc1
        w0, w1 = c * v0 + s * v1, -s * v0 + c * v1
        om = self._omega_p
        # (min and max of two floats are written out as conditionals, in their own order of
        # comparison, here and below: the builtins cost several times the arithmetic)
        amp0, amp1 = math.hypot(y0, w0 / om), math.hypot(y1, w1 / om)
        amp = amp1 if amp1 > amp0 else amp0  # max(amp0, amp1)
        enter, leave, speed, w = self._swing_gains
        swing = amp > (leave if self._swing else enter)
        if swing:
            # full-stroke oscillation in the phase that takes energy out of the swing
            mid0, mid1, half0, half1 = (
                0.5 * (hi0 + lo0),
                0.5 * (hi1 + lo1),
                0.5 * (hi0 - lo0),
                0.5 * (hi1 - lo1),
            )
            t0 = mid0 - half0 * math.tanh(((m00 > 0) - (m00 < 0)) * w0 / speed)  # sign(m00)
            t1 = mid1 - half1 * math.tanh(((m11 > 0) - (m11 < 0)) * w1 / speed)
            a0 = w * w * (t0 - e0) - 2.0 * w * vm0
            a1 = w * w * (t1 - e1) - 2.0 * w * vm1
            self._last_cut = False
        else:
            # `RobustLaw.mass_demand_xy`, kept within the stroke, then `RobustLaw.reference_xy`
            (dd0, dd1), (dc0, dc1), (kc0, kc1), (km0, km1), (dm0, dm1) = self._law_diag
            f0 = dc0 * v0 + kc0 * xc0
            f1 = dc1 * v1 + kc1 * xc1
            d0, d1 = (m00 * f0 + m10 * f1) / km0, (m01 * f0 + m11 * f1) / km1
            band = self._deadband
            if band > 0 and self.deadband_active:
                scale = amp / band - 1.0
                scale = 0.0 if scale < 0.0 else scale
                scale = 1.0 if scale > 1.0 else scale
                d0, d1 = d0 * scale, d1 * scale
            t0 = lo0 if lo0 > d0 else d0
            t0 = hi0 if hi0 < t0 else t0
            t1 = lo1 if lo1 > d1 else d1
            t1 = hi1 if hi1 < t1 else t1
            self._last_cut = t0 != d0 or t1 != d1
            a0 = dd0 * (km0 * (t0 - e0) - dm0 * vm0)
            a1 = dd1 * (km1 * (t1 - e1) - dm1 * vm1)
        # within accel_limit
        lim = self._accel_limit
        a0 = -lim if -lim > a0 else a0
        a0 = lim if lim < a0 else a0
        a1 = -lim if -lim > a1 else a1
        a1 = lim if lim < a1 else a1
        self._last_swing = swing
        if self._guard is not None:  # `RailGuard.limit_xy`
            g_soft, two_brake, g_tau = self._guard
            d_up, d_lo = g_soft - qm0, qm0 + g_soft
            v_up = math.copysign(math.sqrt(two_brake * abs(d_up)), d_up)
            v_lo = math.copysign(math.sqrt(two_brake * abs(d_lo)), d_lo)
            g0, g_lo, g_hi = a0, (-v_lo - vm0) / g_tau, (v_up - vm0) / g_tau
            g0 = g_lo if g_lo > g0 else g0
            g0 = g_hi if g_hi < g0 else g0
            d_up, d_lo = g_soft - qm1, qm1 + g_soft
            v_up = math.copysign(math.sqrt(two_brake * abs(d_up)), d_up)
            v_lo = math.copysign(math.sqrt(two_brake * abs(d_lo)), d_lo)
            g1, g_lo, g_hi = a1, (-v_lo - vm1) / g_tau, (v_up - vm1) / g_tau
            g1 = g_lo if g_lo > g1 else g1
            g1 = g_hi if g_hi < g1 else g1
            if g0 != a0:
                self.rail_guard_counts[0] += 1
            if g1 != a1:
                self.rail_guard_counts[1] += 1
            a0, a1 = g0, g1
        # y's target now (yaw and arm shaped, the masses' balancing point), its error, the PD
        # of yaw and arm ``-(K (y - target) + D y_dot)`` and the mass reference in the middle
        # (written K' (y - target) - D y_dot with K' = -K: the same numbers, but that an exact
        # zero may come out +0 where it was -0)
        target = self._y_targets()
        target[1], target[2] = qs0, qs1
        err_a = np.subtract(self._qe_a, target, out=self._err)
        ref = np.multiply(err_a, self._pd_negK)
        np.subtract(ref, np.multiply(self._ve_a, self._pd_D, out=self._pd_tmp), out=ref)
        ref[1], ref[2] = a0, a1
        # `controller.pfl.pfl_input`: qddot_p = -M_pp^-1 (M_pa ref + nle_p),
        # u = M_ap qddot_p + M_aa ref + nle_a
        wv = self._w
        self._M_xa.dot(ref, out=wv)
        np.add(wv, nle, out=wv)
        wv0, wv1 = wv.item(0), wv.item(1)
        det = p00 * p11 - p01 * p10
        if det == 0.0:
            raise ModelError("the PFL's roll-pitch inertia block is singular")
        a_p = self._a_p
        a_p[0] = (p01 * wv1 - p11 * wv0) / det
        a_p[1] = (p10 * wv0 - p00 * wv1) / det
        u_raw: Vector = self._M_ap.dot(a_p)
        np.add(u_raw, self._w_a, out=u_raw)
        # integral action, kept within its share of the actuator limits: u_int = int_gain *
        # integral clipped to +-limit, over where |u_int| > limit
        u_int = np.multiply(self._int_gain, self.integral, out=self._u_int)
        over_mask = np.greater(
            np.abs(u_int, out=self._abs_u_int), self._int_torque_limit, out=self._over
        )
        over = over_mask.tobytes() != self._none_saturated
        if over:
            np.maximum(u_int, -self._int_torque_limit, out=u_int)
            np.minimum(u_int, self._int_torque_limit, out=u_int)
        u_raw += u_int
        # `DampingController.output`: clamped to the limits, checked finite
        u = np.maximum(u_raw, self._neg_limits)
        np.minimum(u, self.limits, out=u)
        saturated = u != u_raw
        # (whether any entry was clamped, from the mask's bytes: ndarray.any costs 2 us; a
        # NaN or inf entry is always among them: NaN != NaN, and inf is clamped)
        self._last_saturated = saturated.tobytes() != self._none_saturated
        if self._last_saturated and not math.isfinite(u_raw.dot(self._zeros_u)):
            raise ControllerError("the control law produced a non-finite command")
        out = ControlOutput(u, u_raw, ref, terms.xc.copy(), terms.xc_dot.copy(), saturated)
        # the internal state's derivative, with the command actually applied:
        # M qddot = B u - nle, by the model's tree-sparse Cholesky
        rhs = self._rhs
        np.subtract(u, self._nle_a, out=self._rhs_a)
        rhs[0], rhs[1] = -n0, -n1
        acc = self.dynamics.solve_mass(rhs)
        acc0, acc1 = acc.item(0), acc.item(1)
        self._last_s = s_rows
        self._last_ds = obs.derivative_xy(
            q.item(0), q.item(1), qdot.item(0), qdot.item(1), acc0, acc1, s_rows
        )
        xy0, xy1 = c * x0 + s * x1, -s * x0 + c * x1  # the model's x_c in the yaw frame
        self._last_xc_yaw = (xy0, xy1)
        tau_b = self.balance.tau
        # conditional integration: only near the target (the transient of a new target is the
        # PD's job), not for the masses while the swing mode moves them on purpose, and not
        # further into a torque limit already reached (anti-windup)
        band = self._integral_band
        d_int = self._d_int
        err = err_a.tolist()
        if over or max(err) > band or min(err) < -band:
            integral = self.integral.tolist()
            d_int[:] = [
                0.0 if abs(x) > band or (o and (x > 0) - (x < 0) == (i > 0) - (i < 0)) else x
                for x, o, i in zip(err, over_mask.tolist(), integral, strict=True)
            ]
        else:  # every error within the band, no limit reached: d_int = err
            np.copyto(d_int, err_a)
        if swing:
            d_int[1] = d_int[2] = 0.0
        self._last_over = over
        self._last_db = ((xy0 - b0) / tau_b, (xy1 - b1) / tau_b)
        return out

    def update(self, t: float, period: float, q: Vector, qdot: Vector) -> ControlOutput:
        """The command for measurement (q, qdot) at `t` [s]; advances the state by `period`."""
        if self._t_last is not None and not 0.0 <= t - self._t_last <= _RESTART_GAP:
            self.attitude.reset()
            self.restarts += 1
        self._t_last = t
        if self._shape_from is None:
            self._shape_from = np.concatenate([[q[YAW]], q[QR]])
            self._shape_t0 = t
        self._shape_t = t
        out = self._command(q, qdot)
        if period > 0:
            self._advance(period)
        if self._last_saturated:
            np.add(self.saturation_counts, out.saturated, out=self.saturation_counts)
        if self._last_cut:
            self.stroke_limited += 1
        if self._last_over:
            self.integral_clamped += 1
        if self._last_swing:
            self.swing_steps += 1
        self._swing = self._last_swing
        return out

    def _advance(self, period: float) -> None:
        """Advance the observers and the integrals by `period` [s] with what `_command` left."""
        s = self.attitude.s  # s[k, axis] += period * ds/dt, ds axis-major (evaluate)
        flat = self._s_flat
        if flat.base is not s:  # s was replaced, not written into
            flat = self._s_flat = s.reshape(-1)
        (s00, s01), (s10, s11), (s20, s21) = self._last_s
        d = self._last_ds
        flat[0] = s00 + period * d[0]
        flat[1] = s01 + period * d[3]
        flat[2] = s10 + period * d[1]
        flat[3] = s11 + period * d[4]
        flat[4] = s20 + period * d[2]
        flat[5] = s21 + period * d[5]
        (x0, x1), (b0, b1) = self._last_xc_yaw, self._last_b
        self.balance.step_xy(period, x0, x1, b0, b1)
        # integral += period * d_int (dz[8:])
        integral = self.integral
        np.add(integral, np.multiply(self._d_int, period, out=self._int_step), out=integral)

    def diagnostics(self) -> RobustDiagnostics:
        """The estimates and counters now."""
        return RobustDiagnostics(
            balance_offset=self.balance.b.copy(),
            qm_star=self.balancing_point(),
            phi_estimate=self.attitude.s[0].copy(),
            disturbance=self.attitude.s[2].copy(),
            swing_mode=self._swing,
            stroke_limited=self.stroke_limited,
            swing_steps=self.swing_steps,
            integral_clamped=self.integral_clamped,
            restarts=self.restarts,
        )
