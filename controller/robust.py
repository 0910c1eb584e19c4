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

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from controller.com_coordinates import com_coordinates
from controller.damping import ControlOutput, DampingController, OutputGains, Targets
from controller.dynamics import PlatformDynamics
from controller.equilibrium import equilibrium_state
from controller.errors import ControllerError, GainError
from controller.estimators import (
    AttitudeObserver,
    BalanceObserver,
    kalman_gain,
    yaw_rotation,
)
from controller.laws import LawInputs, diag_gain
from controller.pfl import B, pfl_input
from controller.rail_guard import RailGuard
from description.names import ACTUATED, NQ, NU, PHI, QM, QR, YAW

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

#: The robust law's gains: the proposed law's five (number or pair), then scalars.
PROPOSED_PART = ("D", "D_c", "K_c", "D_m", "K_m")
SCALAR_GAINS: dict[str, tuple[str, float, float]] = {
    # name: (unit, lower bound (exclusive), upper bound (inclusive))
    "tau_b": ("s", 0.0, 1e4),
    "integral_ratio": ("1", 0.0, 0.99),
    "integral_limit": ("1", 0.0, 1.0),
    "integral_band": ("rad", 0.0, 10.0),
    "est_attitude_noise": ("rad", 0.0, 1.0),
    "est_rate_noise": ("rad/s", 0.0, 10.0),
    "est_accel_noise": ("rad/s^2/sqrt(Hz)", 0.0, 1e3),
    "est_disturbance_rate": ("rad/s^3/sqrt(Hz)", 0.0, 1e3),
    "accel_limit": ("m/s^2", 0.0, 1e3),
    "deadband": ("m", -1e-12, 1.0),
    "shaping": ("1", -1e-12, 1.0),
    "swing_enter": ("m", 0.0, 10.0),
    "swing_exit": ("m", 0.0, 10.0),
    "swing_speed": ("m/s", 0.0, 10.0),
    "swing_omega": ("rad/s", 0.0, 100.0),
}
ROBUST_GAIN_NAMES: tuple[str, ...] = (*PROPOSED_PART, *SCALAR_GAINS)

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
        unknown = sorted(set(gains) - set(ROBUST_GAIN_NAMES))
        if unknown:
            raise GainError(
                f"{where}.{unknown[0]}: not a gain of law 'robust' "
                f"(takes {', '.join(ROBUST_GAIN_NAMES)})"
            )
        missing = [n for n in ROBUST_GAIN_NAMES if n not in gains]
        if missing:
            raise GainError(f"{where}.{missing[0]}: missing, law 'robust' needs it")
        mats = {n: diag_gain(gains[n], f"{where}.{n}") for n in PROPOSED_PART}
        scalars: dict[str, float] = {}
        for n, (unit, lo, hi) in SCALAR_GAINS.items():
            v = gains[n]
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise GainError(f"{where}.{n} must be a number [{unit}], got {str(v)[:80]!r}")
            fv = float(v)
            if not (math.isfinite(fv) and lo < fv <= hi):
                raise GainError(f"{where}.{n} must be in ({lo:g}, {hi:g}] {unit}, got {fv:g}")
            scalars[n] = fv
        if scalars["swing_exit"] >= scalars["swing_enter"]:
            raise GainError(
                f"{where}: swing_exit ({scalars['swing_exit']:g} m) must be below swing_enter "
                f"({scalars['swing_enter']:g} m)"
            )
        return cls(scalars=scalars, **mats)

    def mass_demand(self, M_cm: Matrix, xc: Vector, xc_dot: Vector) -> Vector:
        """The masses' offset from the balancing point the law asks for (2,) [m].

        ``e_d = K_m^-1 Mbar_cm^T (D_c xc_dot + K_c xc)`` for the coupling block `M_cm` (2, 2)
        [kg], the CoM `xc` [m] and its velocity `xc_dot` [m/s] (2,) each: the quasi-static mass
        offset of Theorem 2's law, before the caller keeps it within the stroke.
        """
        return np.asarray(np.linalg.solve(self.K_m, M_cm.T @ (self.D_c @ xc_dot + self.K_c @ xc)))

    def reference(self, e_target: Vector, e: Vector, e_dot: Vector) -> Vector:
        """``qm_ddot_ref = D (K_m (e_d - e) - D_m e_dot)`` (2,) [m/s^2], within accel_limit.

        With `e_target` the unclipped `mass_demand`, this is ``eq:qm_ref_final``:
        ``D (Mbar_cm^T (D_c xc_dot + K_c xc) - D_m qm_dot - K_m (q_m - q_m*))``.
        """
        a = self.D @ (self.K_m @ (e_target - e) - self.D_m @ e_dot)
        lim = self.accel_limit
        return np.asarray(np.clip(a, -lim, lim))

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
        self._last_xc_yaw = np.zeros(2)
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

    def _out_target(self) -> Vector:
        """The yaw and arm targets (8,) [rad] the PD follows now (`shape_at`)."""
        tg = self.targets
        final = np.concatenate([[tg.gamma_des], tg.qr_des])
        if self._shape_from is None or self._shape_t is None:
            return final
        tau = self._shape_t - self._shape_t0
        share = sum(a for a, delay in self._shaper if tau >= delay)
        return np.asarray(self._shape_from + share * (final - self._shape_from))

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
        encoders. Does not change the internal state.
        """
        obs = self.attitude
        if not obs.started:
            obs.start(q[PHI], qdot[PHI])
        qe = np.array(q, dtype=float)
        ve = np.array(qdot, dtype=float)
        qe[PHI] = obs.s[0]
        ve[PHI] = obs.s[1]
        terms = self.dynamics.compute(qe, ve)
        R = yaw_rotation(float(qe[YAW]))
        b_world = R @ self.balance.b
        xc_corr = terms.xc - b_world
        terms.nle[PHI] -= self._K_g @ b_world  # the model, corrected by its CoM error
        qm_star = self.balancing_point()
        law = self.robust
        lo = -self._soft - qm_star
        hi = self._soft - qm_star
        e = qe[QM] - qm_star
        M_cm = com_coordinates(terms, ve).M_cm
        swing = self._swing_mode(R.T @ xc_corr, R.T @ terms.xc_dot)
        if swing:
            # full-stroke oscillation in the phase that takes energy out of the swing
            mid, half = 0.5 * (hi + lo), 0.5 * (hi - lo)
            push = np.tanh(np.sign(np.diag(M_cm)) * (R.T @ terms.xc_dot) / law.swing_speed)
            e_target = mid - half * push
            w = law.swing_omega
            qm_ref = np.clip(
                w * w * (e_target - e) - 2.0 * w * ve[QM], -law.accel_limit, law.accel_limit
            )
            self._last_cut = False
        else:
            demand = law.mass_demand(M_cm, xc_corr, terms.xc_dot)
            demand *= self._deadband_scale(R.T @ xc_corr, R.T @ terms.xc_dot)
            e_target = np.clip(demand, lo, hi)
            self._last_cut = bool(np.any(e_target != demand))
            qm_ref = law.reference(e_target, e, ve[QM])
        self._last_swing = swing
        g = self.gains
        out_target = self._out_target()  # [gamma, q_r] now, shaped
        ref = np.empty(NU)
        ref[0] = -g.D_gamma * ve[YAW] - g.K_gamma * (qe[YAW] - out_target[0])
        if self.rail_guard is not None:
            qm_ref, guarded = self.rail_guard.limit(qe[QM], ve[QM], qm_ref)
            self.rail_guard_counts += guarded
        ref[1:3] = qm_ref
        ref[3:] = -g.D_r * ve[QR] - g.K_r * (qe[QR] - out_target[1:])
        u_raw = pfl_input(terms, ref)  # a singular solve is a ModelError (a ControllerError)
        u_int = -self._lam_out * self._K_i * self.integral
        over = np.abs(u_int) > self._int_torque_limit
        u_int = np.clip(u_int, -self._int_torque_limit, self._int_torque_limit)
        u_raw += u_int
        out = self.output(u_raw, ref, terms)
        u = out.u
        # the internal state's derivative, with the command actually applied
        acc = np.asarray(np.linalg.solve(terms.M, B @ u - terms.nle), dtype=np.float64)
        dz = np.empty(18)
        dz[:6] = obs.derivative(q[PHI], qdot[PHI], acc[PHI]).T.ravel()
        self._last_xc_yaw = R.T @ terms.xc
        dz[6:8] = self.balance.derivative(self._last_xc_yaw)
        err = np.concatenate([[qe[YAW] - out_target[0]], e, qe[QR] - out_target[1:]])
        # conditional integration: only near the target (the transient of a new target is the
        # PD's job), not for the masses while the swing mode moves them on purpose, and not
        # further into a torque limit already reached (anti-windup)
        hold = (np.abs(err) > law.integral_band) | (over & (np.sign(err) == np.sign(self.integral)))
        hold[1:3] |= swing
        dz[8:18] = np.where(hold, 0.0, err)
        self._last_over = bool(np.any(over))
        return out, dz

    def _amplitude(self, xc_yaw: Vector, xc_dot_yaw: Vector) -> Vector:
        """The CoM's swing amplitude per axis, ``sqrt(x_c^2 + (x_c_dot / omega_p)^2)`` [m]."""
        return np.asarray(np.hypot(xc_yaw, xc_dot_yaw / self._omega_p))

    def _deadband_scale(self, xc_yaw: Vector, xc_dot_yaw: Vector) -> float:
        """0 below the deadband's amplitude, 1 above twice it, linear between."""
        band = self.robust.deadband
        if band <= 0 or not self.deadband_active:
            return 1.0
        amp = float(np.max(self._amplitude(xc_yaw, xc_dot_yaw)))
        scale = min(max(amp / band - 1.0, 0.0), 1.0)
        return scale

    def _swing_mode(self, xc_yaw: Vector, xc_dot_yaw: Vector) -> bool:
        """Whether the swing mode is on: hysteresis on the swing amplitude [m] per axis."""
        amp = float(np.max(self._amplitude(xc_yaw, xc_dot_yaw)))
        law = self.robust
        return amp > (law.swing_exit if self._swing else law.swing_enter)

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
        out, dz = self.evaluate(q, qdot)
        if period > 0:
            self.attitude.s += period * dz[:6].reshape(2, 3).T
            self.balance.step(period, self._last_xc_yaw)
            self.integral += period * dz[8:18]
        self.saturation_counts += out.saturated
        self.stroke_limited += self._last_cut
        self.integral_clamped += self._last_over
        self.swing_steps += self._last_swing
        self._swing = self._last_swing
        return out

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
