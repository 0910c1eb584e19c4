"""Robust analysis and gain design: the loop with its estimators, linearized over plants.

The loop analysed is the *true* plant (its own `PlatformDynamics`, whose parameters differ from
the controller's model) closed by the robust controller with its internal state z (observers and
integrators, `controller.robust`), and the IMU's latency as a first-order Padé approximation
per measured channel (roll, pitch and their rates):

    X = [q (12), qdot (12), z (18), p (4)],
    X_dot = [qdot, FD_plant(q, qdot, B u), dz/dt, 2/T (y - p)],
    u, dz/dt = controller(y_delayed = 2 p - y, encoders),

where y = [phi, phi_dot] + the IMU bias. Its equilibrium is found by Newton's method from the
expected one (level per the IMU, masses at the plant's balancing point, outputs on target) and
its Jacobian there, by central differences, is the linearization; ``-max Re(eig)`` is the
decay rate [1/s] (<= 0: not stable). The IMU attitude noise enters as an input to y; the RMS
mass motion it causes is the steady-state output of the Lyapunov equation.

`tune_robust` maximizes the worst decay rate over a set of plants (the corners of the
uncertainty box, one parameter at a time, plus the latency), with a bound on the mass jitter per
milliradian of IMU noise, by Nelder-Mead on the logarithms of the gains.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from msgspec.structs import replace
from numpy.typing import NDArray

from controller.damping import DampingController
from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position, equilibrium_state
from controller.errors import ControllerError
from controller.pfl import B
from controller.robust import RobustDampingController
from description.names import NQ, PHI, QM
from description.params import SystemParams

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

NP = 4


@dataclass(frozen=True)
class PlantCase:
    """One plant of the uncertainty set.

    Attributes
    ----------
    name
        Label, e.g. ``"wire_length-10%"``.
    params
        The plant's true parameters.
    latency
        IMU latency [s] (0: none).
    imu_bias : (2,)
        Constant roll/pitch bias of the IMU [rad].
    """

    name: str
    params: SystemParams
    latency: float = 0.0
    imu_bias: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class LoopAnalysis:
    """The linearized loop of one plant.

    Attributes
    ----------
    case
        The plant.
    A : (n, n)
        Jacobian at the equilibrium.
    x_eq : (n,)
        The equilibrium.
    rate
        Slowest decay rate [1/s]; <= 0 means not stable.
    eigenvalues
        The eigenvalues, slowest first.
    mass_jitter_per_mrad
        RMS mass motion [m] per 1 mrad (1 sigma) of white attitude noise at the sample period.
    tilt_jitter_per_mrad
        RMS true tilt [rad] per 1 mrad of attitude noise.
    """

    case: PlantCase
    A: Matrix
    x_eq: Vector
    rate: float
    eigenvalues: NDArray[np.complex128]
    mass_jitter_per_mrad: float
    tilt_jitter_per_mrad: float
    note: str = ""


def _loop_function(
    ctrl: DampingController, plant: PlatformDynamics, case: PlantCase
) -> Callable[[Vector, Vector], Vector]:
    """f(X, n): the loop's derivative with attitude noise n (2,) added to the measurement."""
    T = case.latency
    nz = ctrl.state_vector().size
    bias = np.asarray(case.imu_bias, dtype=float)

    def f(X: Vector, n: Vector) -> Vector:
        q, v = X[:NQ], X[NQ : 2 * NQ]
        z = X[2 * NQ : 2 * NQ + nz]
        y = np.concatenate([q[PHI] + bias + n, v[PHI]])
        if T > 0:
            p = X[2 * NQ + nz :]
            y_d = 2.0 * p - y
            dp = (2.0 / T) * (y - p)
        else:
            y_d = y
            dp = np.zeros(0)
        qm, vm = q.copy(), v.copy()
        qm[PHI] = y_d[:2]
        vm[PHI] = y_d[2:]
        ctrl.set_state_vector(z)
        out, dz = ctrl.evaluate(qm, vm)
        acc = plant.forward_dynamics(q, v, B @ out.u_raw)
        return np.concatenate([v, acc, dz, dp])

    return f


def _expected_state(
    ctrl: DampingController, plant: PlatformDynamics, q0: Vector, sweeps: int = 4
) -> Vector:
    """The controller state z expected at the plant's rest at `q0` (Newton's start).

    b is the model's x_c there, the observer's disturbance cancels the model's acceleration, and
    the integrals supply the torques that the plant's gravity needs beyond the PFL's.
    """
    from controller.estimators import yaw_rotation

    if not isinstance(ctrl, RobustDampingController):
        return np.zeros(0)
    zeros = np.zeros(NQ)
    z = np.zeros(ctrl.state_vector().size)
    z[0], z[3] = q0[0], q0[1]
    ctrl.set_state_vector(z)
    terms = ctrl.dynamics.compute(q0, zeros)
    z[6:8] = yaw_rotation(float(q0[2])).T @ terms.xc
    g_true = plant.gravity(q0)[2:]
    k = ctrl._lam_out * ctrl._K_i
    for _ in range(sweeps):
        ctrl.set_state_vector(z)
        out, dz = ctrl.evaluate(q0, zeros)
        z[2] += dz[1]  # d absorbs the model's roll acceleration
        z[5] += dz[4]
        missing = g_true - out.u_raw
        has = k > 0
        z[8:18][has] -= missing[has] / k[has]
        if ctrl.arm_observer is not None:
            # the arm's disturbance observer supplies the arm's share instead: its estimate
            # (q_r_dot - xi) / tau at rest is -missing / Lambda
            z[22:29] += ctrl.arm_observer.tau * missing[3:] / ctrl._lam_out[3:]
        if ctrl.mass_observer is not None:
            z[33:35] += ctrl.mass_observer.tau * missing[1:3] / ctrl._lam_out[1:3]
    return z


def _jacobian(f: Callable[[Vector], Vector], x: Vector, h: Vector) -> Matrix:
    n = x.size
    J = np.zeros((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h[i]
        J[:, i] = (f(x + e) - f(x - e)) / (2 * h[i])
    return J


def analyse_loop(
    ctrl: DampingController,
    case: PlantCase,
    sample_period: float = 0.005,
    newton_steps: int = 6,
) -> LoopAnalysis:
    """Linearize the loop of `ctrl` on plant `case` at its equilibrium (module docstring)."""
    plant = PlatformDynamics(case.params)
    tg = ctrl.targets
    try:
        qm_true = balancing_mass_position(plant, tg.qr_des, tg.gamma_des)
    except ControllerError:
        qm_true = tg.qm_star
    q0 = equilibrium_state(qm_true, tg.qr_des, tg.gamma_des)
    q0[PHI] = -np.asarray(case.imu_bias)
    saved = ctrl.state_vector()
    if isinstance(ctrl, RobustDampingController):
        ctrl.deadband_active = False  # linearize the law that acts outside the deadband
    np_ = NP if case.latency > 0 else 0
    f_n = _loop_function(ctrl, plant, case)
    zero2 = np.zeros(2)

    def f(x: Vector) -> Vector:
        return f_n(x, zero2)

    try:
        z0 = _expected_state(ctrl, plant, q0)
        y0 = np.concatenate([q0[PHI] + np.asarray(case.imu_bias), np.zeros(2)])
        X = np.concatenate([q0, np.zeros(NQ), z0, y0[:np_]])
        h = np.full(X.size, 1e-6)
        norm = float(np.max(np.abs(f(X))))
        for _ in range(newton_steps):
            if norm < 1e-9:
                break
            J = _jacobian(f, X, h)
            step = np.linalg.lstsq(J, f(X), rcond=None)[0]
            lam = 1.0
            while lam > 1e-3:  # backtracking: accept the first step that reduces the residual
                trial = X - lam * step
                n_trial = float(np.max(np.abs(f(trial))))
                if n_trial < norm:
                    X, norm = trial, n_trial
                    break
                lam *= 0.5
            else:
                break
        if norm > 1e-6:
            # e.g. a mass pinned at the rail guard: no rest within the rails to linearize at
            return LoopAnalysis(
                case=case,
                A=np.zeros((0, 0)),
                x_eq=X,
                rate=-np.inf,
                eigenvalues=np.zeros(0, dtype=np.complex128),
                mass_jitter_per_mrad=np.inf,
                tilt_jitter_per_mrad=np.inf,
                note=f"no equilibrium within the rails (residual {norm:.3g})",
            )
        A = _jacobian(f, X, h)
        Bn = np.zeros((X.size, 2))
        for k in range(2):
            e = np.zeros(2)
            e[k] = 1e-6
            Bn[:, k] = (f_n(X, e) - f_n(X, -e)) / 2e-6
    finally:
        ctrl.set_state_vector(saved)
        if isinstance(ctrl, RobustDampingController):
            ctrl.deadband_active = True
    # a state that neither changes nor acts (an integral switched off) is not in the loop
    live = np.any(A != 0.0, axis=0) | np.any(A != 0.0, axis=1)
    A, Bn = A[np.ix_(live, live)], Bn[live]
    ev = np.asarray(np.linalg.eigvals(A), dtype=np.complex128)
    ev = ev[np.argsort(-ev.real)]
    rate = float(-ev[0].real)
    mass_j, tilt_j = np.inf, np.inf
    if rate > 0:
        from scipy.linalg import solve_continuous_lyapunov

        # white noise of sigma per sample -> spectral density sigma^2 * sample_period
        W = Bn @ Bn.T * (1e-3**2 * sample_period)
        P = solve_continuous_lyapunov(A, -W)
        mass_j = float(np.sqrt(np.max(np.diag(P)[QM])))
        tilt_j = float(np.sqrt(np.max(np.diag(P)[PHI])))
    return LoopAnalysis(
        case=case,
        A=A,
        x_eq=X,
        rate=rate,
        eigenvalues=ev,
        mass_jitter_per_mrad=mass_j,
        tilt_jitter_per_mrad=tilt_j,
    )


#: The uncertainty box: relative for masses and lengths, absolute [m] for positions.
RELATIVE_PARAMS = ("wire_length", "platform_mass", "mass_x", "mass_y", "arm_link_masses")
ABSOLUTE_PARAMS = ("rail_height_x", "rail_height_y", "arm_mount_depth")


@dataclass(frozen=True)
class UncertaintySet:
    """Bounds of the plants a gain set must hold over.

    Attributes
    ----------
    relative
        +- fraction for each of `RELATIVE_PARAMS` (arm: every link scaled together).
    absolute
        +- metres for each of `ABSOLUTE_PARAMS`.
    latency
        Largest IMU latency [s].
    wire
        The wire length's own bounds (lower, upper) as fractions of the model's (``(-0.1,
        0.0)``: 10 % shorter up to the model's); None: +- `relative` like the other lengths.
        A gain schedule's entry narrows the wire alone, to what the identifier has measured
        (`controller.gain_schedule`).
    """

    relative: float = 0.10
    absolute: float = 0.01
    latency: float = 0.02
    names: Sequence[str] = field(default=RELATIVE_PARAMS + ABSOLUTE_PARAMS)
    wire: tuple[float, float] | None = None

    def wire_bound(self, sign: float) -> float:
        """The wire's relative bound on side `sign` (+-1)."""
        if self.wire is None:
            return sign * self.relative
        return self.wire[1] if sign > 0 else self.wire[0]

    def describe(self) -> str:
        """One line: the bounds."""
        wire = (
            ""
            if self.wire is None
            else f"wire {self.wire[0] * 100:+g} % to {self.wire[1] * 100:+g} %, "
        )
        return (
            f"{wire}lengths and masses +-{self.relative * 100:g} %, rail heights and arm mount "
            f"+-{self.absolute * 100:g} cm, IMU latency up to {self.latency * 1e3:g} ms"
        )

    def corners(self, model: SystemParams) -> list[PlantCase]:
        """The nominal plant with the latency, each parameter at each bound alone, and the two
        combined corners (`combined`) with the latency."""
        cases = [PlantCase("nominal", model), PlantCase("latency", model, self.latency)]
        for name in self.names:
            for sign in (-1.0, 1.0):
                cases.append(
                    PlantCase(_label(name, sign, self), perturbed(model, name, sign, self))
                )
        for sign in (1.0, -1.0):
            cases.append(
                PlantCase(
                    f"combined{'+' if sign > 0 else '-'}", self.combined(model, sign), self.latency
                )
            )
        return cases

    def com_depth_margin(self, model: SystemParams, q: Vector) -> float:
        """How far the box's parameters other than the wire can move the CoM's depth at the
        configuration `q` (12,), summed over them, as a fraction of the model's wire: what the
        identified CoM depth cannot tell from a change of the wire
        (`controller.gain_schedule`)."""
        depth = float(PlatformDynamics(model).com(q)[2])
        total = 0.0
        for name in self.names:
            if name == "wire_length":
                continue
            total += max(
                abs(float(PlatformDynamics(perturbed(model, name, s, self)).com(q)[2]) - depth)
                for s in (-1.0, 1.0)
            )
        return total / model.wire_length

    def identifier_bias(self, model: SystemParams) -> float:
        """The largest relative error of the identified wire the box's masses can cause.

        The identifier (`controller.identification`) reads the CoM depth from the tilt's
        response to the arm's known CoM motion ``w`` of the *model*; a plant whose arm carries a
        share ``k = (m_arm / M)_plant / (m_arm / M)_model`` of that motion shows a depth of
        ``L_c / k``. Over the box (every link of the arm scaled together, the platform and the
        masses each within `relative`), ``k`` is smallest with a light arm and a heavy rest and
        largest the other way; returns ``max(1 / k_min - 1, 1 - 1 / k_max)``. Measured against
        the identifier on single-parameter plants (docs/control.md, "The gain schedule"), it
        predicts the error within 1.1 % of the wire and never below it.
        """
        arm = sum(model.arm_link_masses)
        rest = model.total_mass - arm
        r = self.relative

        def share(f_arm: float, f_rest: float) -> float:
            return (
                f_arm
                * model.total_mass
                / (f_arm * arm + rest + (f_rest - 1.0) * (rest - 2.0 * model.gimbal_mass))
            )

        k_min, k_max = share(1.0 - r, 1.0 + r), share(1.0 + r, 1.0 - r)
        return max(1.0 / k_min - 1.0, 1.0 - 1.0 / k_max)

    def combined(self, model: SystemParams, sign: float) -> SystemParams:
        """Every mass and length at its bound at once, in the direction that moves the masses'
        share of the CoM against the wire (sign +1: shorter wire, lighter platform and arm,
        heavier masses; -1: the opposite): the corners where the model's CoM estimate is
        most wrong about the masses' own motion (docs/control.md)."""
        f = self.relative * sign
        return replace(
            model,
            wire_length=model.wire_length * (1 + self.wire_bound(-sign)),
            platform_mass=model.platform_mass * (1 - f),
            mass_x=model.mass_x * (1 + f),
            mass_y=model.mass_y * (1 + f),
            arm_link_masses=tuple(m * (1 - f) for m in model.arm_link_masses),
        )


def _label(name: str, sign: float, box: UncertaintySet) -> str:
    if name == "wire_length":
        return f"{name}{box.wire_bound(sign) * 100:+.0f}%"
    if name in RELATIVE_PARAMS:
        return f"{name}{sign * box.relative * 100:+.0f}%"
    return f"{name}{sign * box.absolute * 100:+.0f}cm"


def perturbed(model: SystemParams, name: str, sign: float, box: UncertaintySet) -> SystemParams:
    """`model` with parameter `name` moved to its bound on side `sign` (+-1)."""
    value = getattr(model, name)
    new: object
    if name in RELATIVE_PARAMS:
        factor = 1.0 + (box.wire_bound(sign) if name == "wire_length" else sign * box.relative)
        new = tuple(v * factor for v in value) if isinstance(value, tuple) else value * factor
    else:
        new = value + sign * box.absolute
    changes: dict[str, Any] = {name: new}
    return replace(model, **changes)


@dataclass(frozen=True)
class RobustReport:
    """The analysis of one gain set over a set of plants."""

    gains: Mapping[str, Any]
    analyses: tuple[LoopAnalysis, ...]

    @property
    def worst(self) -> LoopAnalysis:
        return min(self.analyses, key=lambda a: a.rate)

    @property
    def worst_rate(self) -> float:
        return self.worst.rate

    @property
    def worst_jitter(self) -> float:
        return max(a.mass_jitter_per_mrad for a in self.analyses)


def analyse_over(
    build: Callable[[Mapping[str, Any]], DampingController],
    gains: Mapping[str, Any],
    cases: Sequence[PlantCase],
    sample_period: float = 0.005,
) -> RobustReport:
    """Analyse the controller `build(gains)` on every plant of `cases`."""
    ctrl = build(gains)
    return RobustReport(
        gains=dict(gains),
        analyses=tuple(analyse_loop(ctrl, c, sample_period) for c in cases),
    )


def _split(name: str) -> tuple[str, int | None]:
    """``"D_c:x"`` -> ("D_c", 0); ``"D"`` -> ("D", None)."""
    if ":" in name:
        base, axis = name.split(":", 1)
        return base, {"x": 0, "y": 1}[axis]
    return name, None


def values_of(gains: Mapping[str, Any], names: Sequence[str]) -> list[float]:
    """The values of `names` in `gains`; ``"K:x"``/``"K:y"`` pick one axis of a gain."""
    out = []
    for name in names:
        base, axis = _split(name)
        v = gains[base]
        if axis is None:
            out.append(float(np.max(v)))
        else:
            out.append(float(v[axis]) if isinstance(v, list | tuple) else float(v))
    return out


def with_values(
    gains: Mapping[str, Any], names: Sequence[str], values: Sequence[float]
) -> dict[str, Any]:
    """A copy of `gains` with `names` set to `values` (per-axis names make pairs)."""
    g: dict[str, Any] = dict(gains)
    for name, value in zip(names, values, strict=True):
        base, axis = _split(name)
        if axis is None:
            g[base] = float(value)
        else:
            old = g[base]
            pair = list(old) if isinstance(old, list | tuple) else [float(old), float(old)]
            pair[axis] = float(value)
            g[base] = pair
    return g


@dataclass(frozen=True)
class RobustTuneResult:
    """Outcome of `tune_robust`."""

    gains: dict[str, Any]
    report: RobustReport
    evaluations: int


def tune_robust(
    build: Callable[[Mapping[str, Any]], DampingController],
    start: Mapping[str, Any],
    tuned: Sequence[str],
    cases: Sequence[PlantCase],
    max_jitter: float = 0.01,
    separation: float = 10.0,
    max_evaluations: int = 200,
    sample_period: float = 0.005,
    progress: Callable[[int, float], None] | None = None,
) -> RobustTuneResult:
    """Maximize the worst decay rate over `cases` by the gains named in `tuned`.

    Parameters
    ----------
    build
        Makes the controller for a full gain mapping.
    start
        Every gain of the robust law; `tuned` ones are the search's start.
    tuned
        Names of the gains to search over (on their logarithms).
    cases
        The plants (`UncertaintySet.corners`).
    max_jitter
        Bound on the RMS mass motion per mrad of IMU attitude noise [m], over the plants.
    separation
        Theorem 2's time-scale separation, ``min(D_c, K_c) >= separation max(D_m, K_m)``.
    """
    from scipy.optimize import minimize

    count = 0
    best: tuple[float, dict[str, Any]] = (-np.inf, dict(start))

    def gains_of(logg: Vector) -> dict[str, Any]:
        return with_values(start, tuned, [float(v) for v in np.exp(logg)])

    def objective(logg: Vector) -> float:
        nonlocal count, best
        count += 1
        g = gains_of(logg)
        slow = max(np.max(g["D_m"]), np.max(g["K_m"]))
        fast = min(np.min(g["D_c"]), np.min(g["K_c"]))
        gap = np.log(separation * slow) - np.log(fast)
        penalty = 10.0 * max(0.0, float(gap))
        try:
            rep = analyse_over(build, g, cases, sample_period)
            rate, jitter = rep.worst_rate, rep.worst_jitter
        except (ControllerError, np.linalg.LinAlgError, ValueError):
            rate, jitter = -1.0, np.inf
        # unstable: the rate itself guides the search back; stable: the jitter bound counts
        jitter_pen = (
            0.1 * max(0.0, float(np.log(jitter / max_jitter))) if np.isfinite(jitter) else 0.0
        )
        score = rate - penalty - jitter_pen
        if penalty == 0.0 and jitter <= max_jitter and rate > best[0]:
            best = (rate, g)
        if progress is not None:
            progress(count, max(best[0], 0.0))
        return -score

    x0 = np.log(np.asarray(values_of(start, tuned), dtype=float))
    minimize(
        objective,
        x0,
        method="Nelder-Mead",
        options={"maxfev": max_evaluations, "xatol": 1e-3, "fatol": 1e-5},
    )
    gains = best[1]
    return RobustTuneResult(
        gains=gains,
        report=analyse_over(build, gains, cases, sample_period),
        evaluations=count,
    )
