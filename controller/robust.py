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
   ``x_c - R b = 0``, the masses sit at ``q_m* + G b`` (their observer, 3b) and the model's x_c
   there at phi = 0 equals ``R b`` too: the platform is level per the IMU, and since the true
   CoM is under the pivot at rest, the masses are at the **true** balancing point.
3. **Integral action** on yaw (and on the masses and the arm while their disturbance observers
   are off), added as torques and forces
   ``-Lambda_jj K_i,j int(e_j) dt`` (Lambda_jj: the model's effective inertia of output j at the
   target), with ``K_i,j = integral_ratio D_j K_j`` (Routh: the PID of each output is stable for
   ratios < 1; for the masses D_j, K_j are D D_m and D K_m). It removes the sag that a wrong arm
   mass leaves under the PFL, and the mass offset that a wrong rail force (an IMU bias tilts the
   model's rails) would leave. The integral is kept within ``integral_limit`` of each
   actuator's limit; steps that needed it are counted.
3a. **The arm's disturbance observer** (``arm_dob_tau`` > 0; `controller.carried_weight`): what
   the arm accelerates beyond the model's prediction for the command applied (a payload, a
   wrong link mass), estimated from the encoders' rates and subtracted from the arm's reference
   acceleration. It replaces the arm's integral (one integrator per joint, so the loop's rest
   is unique). The same estimate read as a vertical force at the flange is the weight the arm
   carries: its CoM shift enters the CoM error at once, the balancing point follows through a
   critically damped filter at ``payload_omega``, and the swing estimates take the shift as the
   swing it starts (a weight joining the system moves its CoM off the pivot, and no internal
   force can move it back).
3b. **The masses' disturbance observer** (``mass_dob_tau`` > 0): the same estimate on the
   rails, subtracted from the masses' reference acceleration ahead of the rail guard. What the
   masses accelerate beyond the model (a payload's pull through the coupling, a rail force the
   model gets wrong under an IMU bias, friction) is taken out within a fraction of a second
   instead of through the masses' integral, which it replaces. It matters where the swing mode
   ends: its stiff tracking hides such a force, and the linear law's soft ``K_m`` would then
   let it push the masses off the balancing point for the integral to take back slowly.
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
7. **Arm-assisted swing damping** (`controller.arm_damping`), for swings of centimetres and
   more: the arm's coupling joints run their stroke in the phase that drains the swing while no
   move is under way, and return to the target through the PD when it is small again.

The observers' and integrators' state is explicit (`state_vector`) and its time derivative is
returned beside the command by `RobustDampingController.evaluate`, so the loop with them can be
linearized (`controller.robust_tuning`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from controller.arm_damping import ArmSwingConfig, ArmSwingDamper, arm_coupling
from controller.carried_weight import DisturbanceObserver, ShiftFollower, carried_weight
from controller.com_coordinates import com_coupling
from controller.damping import ControlOutput, DampingController, OutputGains, Targets
from controller.dynamics import PlatformDynamics
from controller.equilibrium import equilibrium_state
from controller.errors import ControllerError
from controller.estimators import (
    AttitudeObserver,
    BalanceObserver,
    SwingEstimator,
    kalman_gain,
    yaw_rotation,
)
from controller.gain_schedule import CARRIED_LIMIT, GainSchedule
from controller.gains import LAW_GAIN_NAMES, PROPOSED_PART, ROBUST_LAW, SCALAR_GAINS, check_gains
from controller.laws import LawInputs
from controller.pfl import pfl_input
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
#: The deadband's thresholds are at least this many of the swing estimate's noise sigmas.
_FLOOR_SIGMAS = 4.0
#: The switches' swing estimate has this share of the coupling term's bandwidth.
_GATE_BAND = 1.0 / 3.0
#: The coupling term fades in and out over this time constant at the deadband [s].
_FADE = 0.5
#: The smooth step's duration without input shaping [s].
_UNSHAPED_STEP = 2.0
#: The masses' entries of y = [gamma, q_m, q_r].
_QM_Y = slice(1, 3)
#: The arm's entries of y.
_ARM_Y = slice(3, NU)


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
        # K_m is diagonal (`controller.gains.diag_gain`): its inverse is a division per axis
        return np.asarray(M_cm.T @ (self.D_c @ xc_dot + self.K_c @ xc) / self._K_m_diag)

    def reference(self, e_target: Vector, e: Vector, e_dot: Vector) -> Vector:
        """``qm_ddot_ref = D (K_m (e_d - e) - D_m e_dot)`` (2,) [m/s^2], within accel_limit.

        With `e_target` the unclipped `mass_demand`, this is ``eq:qm_ref_final``:
        ``D (Mbar_cm^T (D_c xc_dot + K_c xc) - D_m qm_dot - K_m (q_m - q_m*))``.
        """
        a = self.D @ (self.K_m @ (e_target - e) - self.D_m @ e_dot)
        return np.clip(a, -self.accel_limit, self.accel_limit)

    @cached_property
    def _K_m_diag(self) -> Vector:
        return np.asarray(np.diag(self.K_m), dtype=float)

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
    swing_amplitude : (2,)
        The CoM swing's amplitude per yaw-frame axis, narrow-band (`SwingEstimator`) [m].
    swing_floor : (2,)
        That estimate's own noise, 1 sigma [m].
    damping
        The coupling term acts (the swing is above the deadband).
    swing_mode
        The swing mode is on.
    stroke_limited, swing_steps, integral_clamped, restarts
        Counters: steps where the mass target was cut to the stroke, steps in swing mode,
        steps where the integral torque was limited, attitude observer restarts after a gap.
    arm_swing, arm_swing_share, arm_swing_allowed
        The arm-assisted mode is on, its blend with the law's arm references (0..1), and
        whether the config and the operator allow it (`controller.arm_damping`).
    arm_swing_steps, arm_swing_guarded
        Counters: steps with the arm's share above zero; steps its joint-limit guard acted.
    carried_mass
        The weight the arm carries beyond the model, as a mass at the flange [kg] (the arm's
        disturbance observer; 0 while it is off or the pose hides it).
    schedule_entry, schedule_switches
        The gain schedule's flown entry (-1: the box's gains, or no schedule) and how often it
        changed (`controller.gain_schedule`).
    """

    balance_offset: Vector
    qm_star: Vector
    phi_estimate: Vector
    disturbance: Vector
    swing_amplitude: Vector
    swing_floor: Vector
    damping: bool
    swing_mode: bool
    stroke_limited: int
    swing_steps: int
    integral_clamped: int
    restarts: int
    arm_swing: bool = False
    arm_swing_share: float = 0.0
    arm_swing_allowed: bool = False
    arm_swing_steps: int = 0
    arm_swing_guarded: int = 0
    carried_mass: float = 0.0
    schedule_entry: int = -1
    schedule_switches: int = 0


@dataclass
class _Step:
    """What `RobustDampingController._command` worked out, for `update` to advance the state."""

    ds: Matrix  # the attitude state's derivative (3, 2)
    db: Vector  # the balance estimate's (2,)
    d_int: Vector  # the integral's (10,)
    d_xi: Vector  # the arm's disturbance observer's (7,) [rad/s^2]
    d_xm: Vector  # the masses' (2,) [m/s^2]
    d_pay: Matrix  # the weight's balancing-point filter's (2, 2) [m/s, m/s^2]
    shift_yaw: Vector  # the weight's CoM shift in the yaw frame (2,) [m]
    xc_model_yaw: Vector  # the model's CoM in the yaw frame (2,) [m]
    xc_yaw: Vector  # the law's CoM in the yaw frame (2,) [m]
    vc_yaw: Vector  # and its velocity (2,) [m/s]
    swing: bool
    cut: bool
    over: bool
    saturated: bool


class RobustDampingController(DampingController):
    """The proposed law with estimators, integral action and the stroke (module docstring).

    Same interface as `DampingController`; `update` additionally advances the internal state by
    `period`. Parameters as `DampingController`, with `law` a `RobustLaw` and `sample_period`
    the IMU's sample period the estimator's noise figures refer to [s], and `arm_swing` the
    arm-assisted mode's settings (None: the mode is not built), and `schedule` the gain
    schedule on the identified wire (None: the law's gains throughout; `identified` feeds it).
    """

    _int_gain: Vector  # the integral's effort per unit of it (`_prepare_targets`)

    def __init__(
        self,
        dynamics: PlatformDynamics,
        law: RobustLaw,
        output_gains: OutputGains,
        targets: Targets,
        limits: Vector | None = None,
        rail_guard: RailGuard | None = None,
        sample_period: float = _NOMINAL_SAMPLE,
        arm_swing: ArmSwingConfig | None = None,
        schedule: GainSchedule | None = None,
    ) -> None:
        # The shaper's reference leaves little swing to excite, so the arm can follow it
        # stiffly: a wrong gravity model then sags the arm (and swings the platform) less.
        output_gains = output_gains.with_arm_omega_at_least(law.arm_omega)
        super().__init__(dynamics, law, output_gains, targets, limits, False, rail_guard)
        self.robust = law
        self.sample_period = sample_period
        L = kalman_gain(
            law.est_attitude_noise,
            law.est_rate_noise,
            sample_period,
            law.est_accel_noise,
            law.est_disturbance_rate,
        )
        self.attitude = AttitudeObserver.with_gain(L)
        self.balance = BalanceObserver.create(law.tau_b, limit=dynamics.params.rail_travel)
        p = dynamics.params
        self._omega_p = math.sqrt(p.gravity / p.wire_length)
        self.swing_estimate = SwingEstimator(omega=self._omega_p, k=law.swing_filter)
        #: The same estimate in a narrower band, for the switches alone (it is not in the loop
        #: the coupling term closes, so its lag costs no stability margin)
        self.swing_gate = SwingEstimator(omega=self._omega_p, k=law.swing_filter * _GATE_BAND)
        #: The arm-assisted swing mode (None: not built, the arm follows its PD alone)
        self.arm_swing = ArmSwingDamper(p, arm_swing) if arm_swing is not None else None
        #: The arm's disturbance observer (None: off, the arm's integral learns instead); with
        #: it, the weight it reveals moves the balancing point (`controller.carried_weight`)
        self.arm_observer = (
            DisturbanceObserver.for_joints(float(law.arm_dob_tau), 7)
            if law.arm_dob_tau > 0
            else None
        )
        #: The masses' disturbance observer (None: off, the masses' integral learns instead)
        self.mass_observer = (
            DisturbanceObserver.for_joints(float(law.mass_dob_tau), 2)
            if law.mass_dob_tau > 0
            else None
        )
        self._set_output_pid(law)
        self.schedule = schedule
        #: the weight's share of the balancing point, filtered
        self.shift_follower = ShiftFollower(float(law.payload_omega))
        self._carried = 0.0  # the weight's mass [kg] (diagnostics)
        self._u_dob = np.zeros(NU)  # the torques it added to the last command [N, N m]
        self._no_bias = np.zeros(NQ)
        self._shift_last = np.zeros(2)  # the weight's CoM shift the estimates have taken [m]
        self._shift_held = np.zeros(2)  # the weight's CoM shift, held while the arm moves [m]
        self.integral = np.zeros(NU)  # int(e) dt of [gamma, q_m - q_m*, q_r] [rad s, m s]
        self.stroke_limited = 0
        self.integral_clamped = 0
        self.restarts = 0
        self.swing_steps = 0
        self._t_last: float | None = None
        self._swing = False  # the swing mode is on
        self._damping = False  # the coupling term acts (above the deadband)
        self._fade = 0.0  # its share, following `_damping` over `_FADE` seconds
        self._last: _Step | None = None
        self._last_guarded = np.zeros(2, dtype=bool)  # the rail guard acted, per mass
        #: The deadband applies (`controller.robust_tuning` switches it off to linearize the
        #: law that acts outside it).
        self.deadband_active = True
        # start of the shaped move (yaw and arm, (8,)) and the time now; None before the first
        # update, which starts a move from where yaw and arm are measured
        self._shape_from: Vector | None = None
        self._shape_t: float | None = None
        self._shape_t0 = 0.0
        self._prepare_targets()

    def _set_output_pid(self, law: RobustLaw) -> None:
        """PID on every output y = [gamma, q_m, q_r]: D, K of its PD, K_i = ratio D K (Routh);
        the arm's and the masses' integral is their observer where that runs."""
        g = self.gains
        self._D_out = np.concatenate([[g.D_gamma], np.diag(law.D @ law.D_m), g.D_r])
        self._K_out = np.concatenate([[g.K_gamma], np.diag(law.D @ law.K_m), g.K_r])
        self._K_i = law.integral_ratio * self._D_out * self._K_out
        if self.arm_observer is not None:
            self._K_i[_ARM_Y] = 0.0
        if self.mass_observer is not None:
            self._K_i[_QM_Y] = 0.0

    # ---- the gain schedule ---------------------------------------------------------------
    def use_gains(self, gains: Mapping[str, Any]) -> None:
        """Fly the robust law with `gains` (every name of the law) from now on, bumpless: each
        integral is rescaled so that its effort does not jump when its gain changes."""
        law = RobustLaw.from_gains(gains)
        before = self._int_gain.copy()
        self.robust = self.law = law
        self._set_output_pid(law)
        self._int_gain = -self._lam_out * self._K_i
        moved = (before != 0.0) & (self._int_gain != 0.0)
        self.integral[moved] *= before[moved] / self._int_gain[moved]

    @property
    def carrying(self) -> bool:
        """The arm carries a weight the model lacks (beyond `CARRIED_LIMIT`)."""
        return abs(self._carried) > CARRIED_LIMIT

    def identified(self, t: float, wire: float, sigma: float) -> bool:
        """Take an estimate of the wire length `wire` and its 1-sigma `sigma` [m] at time `t`
        [s] (`controller.identification.Identified`); True when the schedule changed the gains
        (`controller.gain_schedule`; nothing without a schedule). While the arm carries a
        weight the estimate is not taken and the box's gains fly."""
        s = self.schedule
        if s is None:
            return False
        changed = s.release() if self.carrying else s.follow(t, wire, sigma)
        if changed:
            self.use_gains(s.gains())
        return changed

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
        #: q_m* + G b is the balancing point for the CoM error b (yaw frame)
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
        self._int_gain = -self._lam_out * self._K_i  # the integral's effort per unit of it
        self._final_out = np.concatenate([[tg.gamma_des], tg.qr_des])
        self._soft = self.dynamics.params.rail_travel - (
            self.rail_guard.margin if self.rail_guard is not None else 0.0
        )
        # ZVD input shaper on the yaw and arm targets: three smooth steps of 1/4, 1/2, 1/4 of
        # the move starting at 0, T/2, T of the model's pendulum period
        # T = 2 pi sqrt(I_phiphi / (M g L_c)); a new target then leaves (almost) no swing at the
        # pendulum frequency, robust to +-15 % error in T. Each step is a quintic of T/2: the
        # PD follows a reference with its rate and acceleration fed forward, so that a move
        # asks for no step in torque (no saturation, no overshoot, no push on the other joints)
        com_z = float(self.dynamics.com(q_eq)[2])
        p = self.dynamics.params
        omega = math.sqrt(p.total_mass * p.gravity * abs(com_z) / float(M[0, 0]))
        period = 2.0 * math.pi / omega
        self._shaper = (
            ((0.25, 0.0), (0.5, period / 2), (0.25, period))
            if self.robust.shaping > 0
            else ((1.0, 0.0),)
        )
        self._step_time = period / 2 if self.robust.shaping > 0 else _UNSHAPED_STEP

    def _out_target(self) -> Vector:
        """The yaw and arm targets (8,) [rad] the PD follows now (`_shaped_target`)."""
        return self._shaped_target()[0]

    def _shaped_target(self) -> tuple[Vector, Vector, Vector]:
        """The shaped yaw and arm reference now: position, rate, acceleration (8,) each.

        ``y_d = start + (final - start) sum_i a_i s((tau - t_i) / T_s)`` with the shaper's
        shares a_i and delays t_i, and the quintic smooth step
        ``s(u) = 10 u^3 - 15 u^4 + 6 u^5`` on [0, 1] of duration T_s [rad, rad/s, rad/s^2].
        """
        final = self._final_out
        zero = np.zeros_like(final)
        if self._shape_from is None or self._shape_t is None:
            return final.copy(), zero, zero.copy()
        tau = self._shape_t - self._shape_t0
        Ts = self._step_time
        share = rate = accel = 0.0
        for a, delay in self._shaper:
            u = min(max((tau - delay) / Ts, 0.0), 1.0)
            share += a * (10 * u**3 - 15 * u**4 + 6 * u**5)
            rate += a * (30 * u**2 - 60 * u**3 + 30 * u**4) / Ts
            accel += a * (60 * u - 180 * u**2 + 120 * u**3) / Ts**2
        move = final - self._shape_from
        return self._shape_from + share * move, rate * move, accel * move

    def balancing_point(self) -> Vector:
        """The balancing mass position the law drives to now, ``q_m* + G b`` (2,) [m], with
        the carried weight's share as the masses follow it."""
        pz = self.shift_follower.z[0]
        return np.asarray(self.targets.qm_star + self._G @ self.balance.b + pz)

    # ---- state for linearization ---------------------------------------------------------
    def state_vector(self) -> Vector:
        """z = [attitude state (6, axis-major), b (2), integral (10), swing estimate (4,
        x then v), the arm's disturbance observer xi (7), the weight's balancing-point filter
        (4, position then rate), the masses' disturbance observer xi (2)], shape (35,)."""
        return np.concatenate(
            [
                self.attitude.s.T.ravel(),
                self.balance.b,
                self.integral,
                self.swing_estimate.h.ravel(),
                self._observer_xi(self.arm_observer, 7),
                self.shift_follower.z.ravel(),
                self._observer_xi(self.mass_observer, 2),
            ]
        )

    def set_state_vector(self, z: Vector) -> None:
        """Set the internal state from `z` (35,) (see `state_vector`)."""
        self.attitude.s[:] = np.asarray(z[:6]).reshape(2, 3).T
        self.attitude.started = True
        self.balance.b[:] = z[6:8]
        self.integral[:] = z[8:18]
        self.swing_estimate.h[:] = np.asarray(z[18:22]).reshape(2, 2)
        if self.arm_observer is not None:
            self.arm_observer.xi[:] = z[22:29]
            self.arm_observer.started = True
        self.shift_follower.z[:] = np.asarray(z[29:33]).reshape(2, 2)
        if self.mass_observer is not None:
            self.mass_observer.xi[:] = z[33:35]
            self.mass_observer.started = True

    def reset(self) -> None:
        """Restart the attitude observer and the disturbance observers at the next sample
        (b and integrals are kept)."""
        self.attitude.reset()
        self._restart_observers()
        self._t_last = None

    # ---- the law -----------------------------------------------------------------------
    def evaluate(self, q: Vector, qdot: Vector) -> tuple[ControlOutput, Vector]:
        """The command for measurement (q, qdot) (12,) each, and dz/dt (35,).

        q[PHI] and qdot[PHI] are the IMU's attitude and rates; the rest are the drives'
        encoders. Does not change the internal state.
        """
        out, step = self._command(q, qdot)
        dh = self.swing_estimate.derivative(step.xc_yaw, step.vc_yaw)
        return out, np.concatenate(
            [
                step.ds.T.ravel(),
                step.db,
                step.d_int,
                dh.ravel(),
                step.d_xi,
                step.d_pay.ravel(),
                step.d_xm,
            ]
        )

    def learned_torque(self) -> Vector:
        """What the law has learned that the model's gravity and the PD lack, as forces and
        torques now (10,) [N, N m] (the arm's and a payload's weight error, the rails' tilt
        under an IMU bias).

        The integral action ``-Lambda_jj K_i,j int(e_j) dt`` per output, kept within
        ``integral_limit`` of each actuator's limit, and on the arm and the masses, while their
        disturbance observers run, the torques and forces their last estimates asked of the PFL
        (the PFL's command for the acceleration ``-d_hat``, with the model's coupling between
        the joints).
        """
        u_int = self._int_gain * self.integral
        u = np.clip(u_int, -self._int_torque_limit, self._int_torque_limit)
        return np.asarray(u + self._u_dob)

    @staticmethod
    def _observer_xi(obs: DisturbanceObserver | None, n: int) -> Vector:
        """A disturbance observer's state (n,) (zeros while it is off)."""
        return obs.xi if obs is not None else np.zeros(n)

    @staticmethod
    def _observer_estimate(obs: DisturbanceObserver | None, rates: Vector) -> Vector:
        """A disturbance observer's estimate for the joints' `rates` (zeros while it is off)."""
        return obs.estimate(rates) if obs is not None else np.zeros(rates.shape)

    def _start_observers(self, qdot: Vector) -> None:
        """Start the disturbance observers not started yet from the rates `qdot` (12,)."""
        for obs, joints in ((self.arm_observer, QR), (self.mass_observer, QM)):
            if obs is not None and not obs.started:
                obs.start(qdot[joints])

    def _restart_observers(self) -> None:
        """Start the disturbance observers again from the next sample's rates."""
        for obs in (self.arm_observer, self.mass_observer):
            if obs is not None:
                obs.started = False

    def arm_disturbance(self, q_r_dot: Vector) -> Vector:
        """The arm's disturbance observer's estimate (7,) [rad/s^2] for the arm's joint rates
        `q_r_dot` (7,) [rad/s] (zeros while it is off)."""
        return self._observer_estimate(self.arm_observer, q_r_dot)

    def _weight_shift(self, q: Vector, d_hat: Vector, qm_star: Vector) -> Vector:
        """The CoM shift in the yaw frame (2,) [m] of the weight the arm's disturbance `d_hat`
        (7,) [rad/s^2] reveals (`controller.carried_weight`), the masses at the balancing
        point `qm_star` (2,) [m]; zero while the observer is off.

        A weight is what the arm needs to hold its pose: while the arm is moved on purpose (a
        shaped move, the arm-assisted swing mode) the estimate holds its last value, since the
        model's inertia errors then look like weight.
        """
        if self.arm_observer is None:
            return np.zeros(2)
        moving = self.move_progress()[1] > 0.0
        if moving or (self.arm_swing is not None and self.arm_swing.share > 0.0):
            return self._shift_held
        q_b = q.copy()
        q_b[QM] = qm_star
        self._carried, self._shift_held = carried_weight(self.dynamics, q_b, d_hat)
        return self._shift_held

    def _mass_reference(
        self, e: Vector, e_dot: Vector, M_cm: Matrix, xc: Vector, xc_dot: Vector
    ) -> tuple[Vector, bool]:
        """The masses' reference acceleration (2,) [m/s^2] and whether the stroke cut it.

        `e`, `e_dot`: the masses' offset from the balancing point and its rate (2,) [m, m/s];
        `M_cm` (2, 2) [kg]; `xc`, `xc_dot`: the law's CoM and its velocity, world (2,) each.
        In the swing mode the masses run the stroke in the phase that takes energy out of the
        swing, read off the narrow-band estimate; otherwise Theorem 2's law on the offset,
        its demand kept within the stroke and faded out below the deadband.
        """
        law = self.robust
        qm_star = self._qm_star_now
        lo, hi = -self._soft - qm_star, self._soft - qm_star
        if self._swing_now:
            # a stroke in proportion to the swing (the whole stroke for a large one), about the
            # balancing point as far as the rails allow: the masses' own motion then corrupts
            # the model's CoM estimate by a share of the swing that does not grow as it decays
            half = np.minimum(0.5 * (hi - lo), law.swing_ratio * self._amp_now)
            centre = np.clip(0.0, lo + half, hi - half)
            v_yaw = self.swing_estimate.h[1]
            e_d = centre - half * np.tanh(np.sign(np.diag(M_cm)) * v_yaw / law.swing_speed)
            w = law.swing_omega
            a = w * w * (e_d - e) - 2.0 * w * e_dot
            return np.clip(a, -law.accel_limit, law.accel_limit), False
        # the swing as the narrow-band estimate sees it, in the world: noise outside the band
        # around the swing's frequency does not reach the masses
        R = yaw_rotation(self._gamma_now)
        xc_swing, xc_dot_swing = R @ self.swing_estimate.h[0], R @ self.swing_estimate.h[1]
        demand = law.mass_demand(M_cm, xc_swing, xc_dot_swing)
        if self.deadband_active and law.deadband > 0:
            demand = demand * self._fade
        e_d = np.clip(demand, lo, hi)
        return law.reference(e_d, e, e_dot), bool(np.any(e_d != demand))

    def _command(self, q: Vector, qdot: Vector) -> tuple[ControlOutput, _Step]:
        """`evaluate`'s command and the state's derivatives (`_Step`)."""
        obs = self.attitude
        if not obs.started:
            obs.start(q[PHI], qdot[PHI])
        # the model at the estimated attitude and the encoders' joints
        qe, ve = q.copy(), qdot.copy()
        qe[PHI], ve[PHI] = obs.s[0], obs.s[1]
        terms = self.dynamics.compute(qe, ve)
        self._gamma_now = float(qe[YAW])
        R = yaw_rotation(self._gamma_now)
        # what the arm carries beyond the model, from its disturbance observer: the CoM shift
        # of that weight is known at once, the balance estimate learns the rest
        d_hat = self.arm_disturbance(qdot[QR])
        # the masses follow the weight's share of the balancing point through a critically
        # damped filter (its acceleration fed forward): at once, but without a step
        follow = self.shift_follower
        pz, pz_dot = follow.z
        qm_star = self._qm_star_now = self.targets.qm_star + self._G @ self.balance.b + pz
        shift = self._weight_shift(qe, d_hat, qm_star)
        b = self.balance.b - shift
        b_world = R @ b
        # the model, corrected by its CoM error: x_c - R b, and K_g R b out of the roll/pitch
        # gravity (the PFL must not fight a tilt the model only imagines)
        xc = terms.xc - b_world
        xc_dot = terms.xc_dot.copy()
        nle = terms.nle.copy()
        nle[PHI] -= self._K_g @ b_world
        pz_ddot = follow.acceleration(-self._G @ shift)
        e, e_dot = qe[QM] - qm_star, ve[QM] - pz_dot
        M_cm = np.array(com_coupling(terms)).reshape(2, 2)
        # the switches read the narrow-band swing estimate: the swing mode, with hysteresis
        amp = self._amp_now = float(np.hypot(*self.swing_gate.amplitude()))
        law = self.robust
        self._swing_now = amp > (law.swing_exit if self._swing else law.swing_enter)
        qm_ref, cut = self._mass_reference(e, e_dot, M_cm, xc, xc_dot)
        # the masses' disturbance observer (module notes, 3b) takes what the model lacks out
        dm_hat = self._observer_estimate(self.mass_observer, qdot[QM])
        qm_ref = qm_ref + pz_ddot - dm_hat
        # masses' integral as acceleration (so the rail guard sees it), yaw and arm's as effort
        u_int = self._int_gain * self.integral
        over_mask = np.abs(u_int) > self._int_torque_limit
        u_int = np.clip(u_int, -self._int_torque_limit, self._int_torque_limit)
        qm_ref = qm_ref + u_int[_QM_Y] / self._lam_out[_QM_Y]
        u_int[_QM_Y] = 0.0
        self._last_guarded = np.zeros(2, dtype=bool)
        if self.rail_guard is not None:
            qm_ref, self._last_guarded = self.rail_guard.limit(qe[QM], ve[QM], qm_ref)
        # y = [gamma, q_m, q_r]: yaw and arm follow their shaped reference (its acceleration
        # fed forward, the PD on the error), the masses their law
        target, target_rate, ff = (np.zeros(NU) for _ in range(3))
        shaped, shaped_rate, shaped_accel = self._shaped_target()
        target[0], target[3:] = shaped[0], shaped[1:]
        target[_QM_Y] = qm_star
        target_rate[0], target_rate[3:] = shaped_rate[0], shaped_rate[1:]
        ff[0], ff[3:] = shaped_accel[0], shaped_accel[1:]
        y, y_dot = qe[ACTUATED], ve[ACTUATED]
        ref = ff - self._pd_D_full * (y_dot - target_rate) - self._pd_K_full * (y - target)
        ref[_QM_Y] = qm_ref
        arm = self.arm_swing
        if arm is not None and arm.share > 0.0:
            ref[_ARM_Y] = arm.reference(
                ref[_ARM_Y],
                qe[QR],
                ve[QR],
                self._final_out[1:],
                self.swing_estimate.h,
                self._gamma_now,
                arm_coupling(terms),
            )
        # the arm's disturbance observer (module notes, 3a) takes what the model lacks out
        ref[_ARM_Y] -= d_hat
        # the collocated PFL on the corrected model, plus the yaw and arm integral
        u_raw = pfl_input(terms, ref, self._pfl_work, nle) + u_int
        if self.arm_observer is not None or self.mass_observer is not None:
            # the observers' share of that command, for a hold to keep (`learned_torque`)
            r_dob = np.zeros(NU)
            r_dob[_ARM_Y] = -d_hat
            r_dob[_QM_Y] = -dm_hat
            self._u_dob = pfl_input(terms, r_dob, self._pfl_work, self._no_bias)
        out = self.output(u_raw, ref, terms)
        # the internal state's derivative, with the command actually applied: M qddot = B u - nle
        rhs = -nle
        rhs[ACTUATED] += out.u
        acc = self.dynamics.solve_mass(rhs)
        ds = obs.derivative(q[PHI], qdot[PHI], acc[PHI])
        d_xi, d_xm = np.zeros_like(d_hat), np.zeros_like(dm_hat)
        if self.arm_observer is not None or self.mass_observer is not None:
            # against the acceleration that the PFL's own part of the command gives: the
            # integral torques of yaw reach the arm and the masses through the model's
            # coupling, and a real yaw disturbance they balance does not (else the joints would
            # settle off target)
            rhs_pfl = rhs.copy()
            rhs_pfl[ACTUATED] -= u_int
            a_pfl = self.dynamics.solve_mass(rhs_pfl)
            if self.arm_observer is not None:
                d_xi = self.arm_observer.derivative(a_pfl[QR], d_hat)
            if self.mass_observer is not None:
                d_xm = self.mass_observer.derivative(a_pfl[QM], dm_hat)
        xc_model_yaw = R.T @ terms.xc + shift
        db = self.balance.derivative(xc_model_yaw)
        # conditional integration: not far from the target, not for the masses while the swing
        # mode moves them on purpose, and not further into a torque limit already reached
        # (anti-windup); a shaped move keeps its error small (the reference's rate and
        # acceleration are fed forward), so the integral goes on learning the model's error
        # through it and a move does not wind it up
        err = y - target
        band = law.integral_band
        winding = over_mask & (np.sign(err) == np.sign(self.integral))
        d_int = np.where((np.abs(err) > band) | winding, 0.0, err)
        if self._swing_now or self.mass_observer is not None:
            # the masses are moved on purpose, or their observer is their integral
            d_int[_QM_Y] = 0.0
        if (arm is not None and arm.share > 0.0) or self.arm_observer is not None:
            # the arm is moved off its target on purpose, or its observer is its integral
            d_int[_ARM_Y] = 0.0
        step = _Step(
            ds=ds,
            db=db,
            d_int=d_int,
            d_xi=d_xi,
            d_xm=d_xm,
            d_pay=np.stack([pz_dot, pz_ddot]),
            xc_model_yaw=xc_model_yaw,
            xc_yaw=R.T @ xc,
            shift_yaw=shift,
            vc_yaw=R.T @ xc_dot,
            swing=self._swing_now,
            cut=cut,
            over=bool(np.any(over_mask)),
            saturated=bool(np.any(out.saturated)),
        )
        return out, step

    @cached_property
    def _pd_D_full(self) -> Vector:
        g = self.gains
        return np.concatenate([[g.D_gamma], np.zeros(2), g.D_r])

    @cached_property
    def _pd_K_full(self) -> Vector:
        g = self.gains
        return np.concatenate([[g.K_gamma], np.zeros(2), g.K_r])

    def update(self, t: float, period: float, q: Vector, qdot: Vector) -> ControlOutput:
        """The command for measurement (q, qdot) at `t` [s]; advances the state by `period`."""
        if self._t_last is not None and not 0.0 <= t - self._t_last <= _RESTART_GAP:
            self.attitude.reset()
            self._restart_observers()
            self.restarts += 1
        self._start_observers(qdot)
        self._t_last = t
        if self._shape_from is None:
            self._shape_from = np.concatenate([[q[YAW]], q[QR]])
            self._shape_t0 = t
        self._shape_t = t
        out, step = self._command(q, qdot)
        if period > 0:
            self._advance(period, step)
        np.add(self.saturation_counts, out.saturated, out=self.saturation_counts)
        np.add(self.rail_guard_counts, self._last_guarded, out=self.rail_guard_counts)
        self.stroke_limited += step.cut
        self.integral_clamped += step.over
        self.swing_steps += step.swing
        self._swing = step.swing
        self._last = step
        return out

    def _advance(self, period: float, step: _Step) -> None:
        """Advance the observers, the integrals and the switches by `period` [s]."""
        self.attitude.s += period * step.ds
        self.balance.step(period, step.xc_model_yaw)
        self.integral += period * step.d_int
        if self.arm_observer is not None:
            self.arm_observer.xi += period * step.d_xi
        self.shift_follower.z += period * step.d_pay
        if self.mass_observer is not None:
            self.mass_observer.xi += period * step.d_xm
        # the weight's CoM shift is a swing of its size at once (internal forces cannot move the
        # CoM back): the estimates take its change directly instead of through their band
        jump = step.shift_yaw - self._shift_last
        self._shift_last = step.shift_yaw
        self.swing_estimate.h[0] += jump
        self.swing_gate.h[0] += jump
        self.swing_estimate.step(period, step.xc_yaw, step.vc_yaw)
        sw = self.swing_gate
        sw.step(period, step.xc_yaw, step.vc_yaw)
        # the deadband, with hysteresis over the estimate's noise floor
        law = self.robust
        # the swing's size in the plane, as the settled definition judges the CoM
        amp = float(np.hypot(*sw.amplitude()))
        floor = float(np.hypot(*sw.floor(self.sample_period)))
        enter = max(law.deadband, _FLOOR_SIGMAS * floor)
        # the band between them is as wide as the estimate's noise too: a swing left alone just
        # under the exit is not taken back over the entry by the noise alone
        leave = max(min(law.deadband_exit, enter - _FLOOR_SIGMAS * floor), _FLOOR_SIGMAS * floor)
        self._damping = amp > (leave if self._damping else enter)
        self._fade += period * (float(self._damping) - self._fade) / _FADE
        self._fade = min(max(self._fade, 0.0), 1.0)
        if self.arm_swing is not None:
            # a yaw or arm move under way is manipulation: the arm is not taken from it
            moving = self.move_progress()[1] > 0.0
            self.arm_swing.advance(period, self.swing_estimate.h, moving)

    def diagnostics(self) -> RobustDiagnostics:
        """The estimates and counters now."""
        return RobustDiagnostics(
            balance_offset=self.balance.b.copy(),
            qm_star=self.balancing_point(),
            phi_estimate=self.attitude.s[0].copy(),
            disturbance=self.attitude.s[2].copy(),
            swing_amplitude=self.swing_gate.amplitude(),
            swing_floor=self.swing_gate.floor(self.sample_period),
            damping=self._damping,
            swing_mode=self._swing,
            stroke_limited=self.stroke_limited,
            swing_steps=self.swing_steps,
            integral_clamped=self.integral_clamped,
            restarts=self.restarts,
            carried_mass=self._carried,
            schedule_entry=-1
            if self.schedule is None or self.schedule.active is None
            else self.schedule.active,
            schedule_switches=0 if self.schedule is None else self.schedule.switches,
            **self._arm_swing_diagnostics(),
        )

    def _arm_swing_diagnostics(self) -> dict[str, Any]:
        arm = self.arm_swing
        if arm is None:
            return {}
        return {
            "arm_swing": arm.on,
            "arm_swing_share": arm.share,
            "arm_swing_allowed": arm.config.enabled and arm.allowed,
            "arm_swing_steps": arm.steps,
            "arm_swing_guarded": arm.guarded,
        }

    def move_progress(self) -> tuple[float, float]:
        """How far the shaped yaw and arm move has come: its share done (0..1) and the time
        left until the shaped reference reaches the targets [s] ((1, 0) before the first
        update and after the move)."""
        if self._shape_from is None or self._shape_t is None:
            return 1.0, 0.0
        tau = self._shape_t - self._shape_t0
        Ts = self._step_time
        share = 0.0
        for a, delay in self._shaper:
            u = min(max((tau - delay) / Ts, 0.0), 1.0)
            share += a * (10 * u**3 - 15 * u**4 + 6 * u**5)
        end = max(delay for _, delay in self._shaper) + Ts
        return min(max(share, 0.0), 1.0), max(end - tau, 0.0)
