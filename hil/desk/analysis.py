"""Reads a state log against its targets: final errors, settling times, and the paper's verdicts.

The verdicts are judged on the final window of the run (the last `window` seconds):

- *levelled*: |phi| stays below ``PHI_TOL``;
- *CoM under the pivot*: |x_c| stays below ``XC_TOL``;
- *masses settled*: |q_m - q_m*| stays below ``QM_TOL``;
- *masses oscillating*: q_m still swings by more than ``QM_SWING`` peak to peak, and by at
  least ``PERSIST_RATIO`` of its swing in the window before (so it is not dying out);
- *yaw and arm on target*: |gamma - gamma_des|, |q_r - q_r_des| below ``OUTPUT_TOL``.

What the paper reports, per law (section 4):

- ``proposed``: everything converges (levelled, CoM under the pivot, masses settled, outputs).
- ``pfl``: levelled, but the masses keep oscillating.
- ``com-only``: the CoM goes under the pivot, but the platform is not level or the masses are not
  at q_m*.
- ``pfl-pd``: the masses oscillate about q_m* (their mean is near it) without settling.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from description.state_log import RunTargets, StateLog

Vector = NDArray[np.float64]

PHI_TOL = 2e-3  # [rad]
XC_TOL = 5e-3  # [m]
QM_TOL = 2e-3  # [m]
QM_SWING = 4e-3  # [m] peak to peak
QM_MEAN_TOL = 1e-2  # [m]
#: "Keeps oscillating": the swing of the final window is at least this share of the one before.
PERSIST_RATIO = 0.5
OUTPUT_TOL = 5e-3  # [rad] (the wire's 0.01 N m torque step leaves ~3 mrad on the slow joints)

#: Settling bands for the settling times [rad or m].
SETTLE_BANDS = {"xc": 5e-3, "phi": 2e-3, "qm": 2e-3, "gamma": 5e-3, "qr": 5e-3}


@dataclass(frozen=True)
class RunMetrics:
    """Numbers read off one log (final window unless named otherwise).

    All maxima are of absolute values; units rad and m. Settling time is the last time the
    quantity was outside its band (`SETTLE_BANDS`), or None if it never entered it for good.
    `qm_peak` is the largest |q_m| of the whole run per axis (how close the masses came to
    their end stops).
    """

    duration: float
    window: float
    xc_max: float
    phi_max: float
    qm_err_max: float
    qm_mean_err: float
    qm_swing: float
    qm_swing_before: float
    gamma_err_max: float
    qr_err_max: float
    settling: dict[str, float | None]
    qm_final: Vector
    qm_peak: Vector

    @property
    def levelled(self) -> bool:
        return self.phi_max < PHI_TOL

    @property
    def com_centred(self) -> bool:
        return self.xc_max < XC_TOL

    @property
    def masses_settled(self) -> bool:
        return self.qm_err_max < QM_TOL

    @property
    def masses_oscillating(self) -> bool:
        return self.qm_swing > QM_SWING and self.qm_swing >= PERSIST_RATIO * self.qm_swing_before

    @property
    def outputs_on_target(self) -> bool:
        return self.gamma_err_max < OUTPUT_TOL and self.qr_err_max < OUTPUT_TOL


def _errors(log: StateLog, targets: RunTargets) -> dict[str, NDArray[np.float64]]:
    qm = log.stack(["qm_x", "qm_y"])
    qr = log.stack([f"q{i}" for i in range(1, 8)])
    return {
        "xc": np.abs(log.stack(["xc", "yc"])).max(axis=1),
        "phi": np.abs(log.stack(["alpha", "beta"])).max(axis=1),
        "qm": np.abs(qm - targets.qm_star).max(axis=1),
        "gamma": np.abs(log["gamma"] - targets.gamma_des),
        "qr": np.abs(qr - targets.qr_des).max(axis=1),
    }


def settling_time(t: Vector, err: Vector, band: float) -> float | None:
    """Last time `err` was outside `band` [s]; None if it ends outside."""
    outside = np.flatnonzero(err > band)
    if outside.size == 0:
        return float(t[0])
    last = int(outside[-1])
    if last == t.size - 1:
        return None
    return float(t[last + 1])


def analyse(log: StateLog, targets: RunTargets, window: float = 20.0) -> RunMetrics:
    """Metrics of `log` over its last `window` seconds."""
    t = log.t
    if t.size < 2:
        raise ValueError("the log has fewer than two rows")
    window = min(window, float(t[-1] - t[0]) / 2.0)
    sel = t >= t[-1] - window
    before = (t >= t[-1] - 2.0 * window) & ~sel
    err = _errors(log, targets)
    qm = log.stack(["qm_x", "qm_y"])
    qm_w = qm[sel]
    return RunMetrics(
        duration=float(t[-1] - t[0]),
        window=window,
        xc_max=float(err["xc"][sel].max()),
        phi_max=float(err["phi"][sel].max()),
        qm_err_max=float(err["qm"][sel].max()),
        qm_mean_err=float(np.abs(qm_w.mean(axis=0) - targets.qm_star).max()),
        qm_swing=float((qm_w.max(axis=0) - qm_w.min(axis=0)).max()),
        qm_swing_before=float((qm[before].max(axis=0) - qm[before].min(axis=0)).max()),
        gamma_err_max=float(err["gamma"][sel].max()),
        qr_err_max=float(err["qr"][sel].max()),
        settling={k: settling_time(t, err[k], band) for k, band in SETTLE_BANDS.items()},
        qm_final=qm[-1].copy(),
        qm_peak=np.abs(qm).max(axis=0),
    )


@dataclass(frozen=True)
class Verdict:
    """Whether a run shows the behaviour the paper reports for its law."""

    law: str
    expected: str
    observed: str
    matches: bool


EXPECTED = {
    "proposed": "x_c -> 0, q_m -> q_m*, phi -> 0, yaw and arm on target",
    "pfl": "phi -> 0 but the masses keep oscillating",
    "com-only": "x_c -> 0 but phi and q_m do not reach their targets",
    "pfl-pd": "the masses oscillate about q_m* without converging",
}


def verdict(law: str, m: RunMetrics) -> Verdict:
    """Compare `m` with what the paper reports for `law`."""
    facts = []
    facts.append("levelled" if m.levelled else "not level")
    facts.append("CoM under pivot" if m.com_centred else "CoM off the pivot")
    if m.masses_settled:
        facts.append("masses at q_m*")
    elif m.masses_oscillating:
        facts.append("masses oscillating")
    else:
        facts.append("masses off q_m*")
    facts.append("outputs on target" if m.outputs_on_target else "outputs off target")
    observed = ", ".join(facts)
    if law == "proposed":
        ok = m.levelled and m.com_centred and m.masses_settled and m.outputs_on_target
    elif law == "pfl":
        ok = m.levelled and m.masses_oscillating and not m.masses_settled
    elif law == "com-only":
        ok = m.com_centred and not (m.levelled and m.masses_settled)
    elif law == "pfl-pd":
        ok = m.masses_oscillating and not m.masses_settled and m.qm_mean_err < QM_MEAN_TOL
    else:
        raise ValueError(f"unknown law {law!r}")
    return Verdict(law=law, expected=EXPECTED[law], observed=observed, matches=ok)


# ---- the "settled" judgement ------------------------------------------------------------------
#
# Judged on the plant's ground truth. A window is the ``STILL_WINDOW`` seconds that start at a
# sample (the run's trailing window for the last ``STILL_WINDOW``). A run is *settled from T*
# when every window that starts at or after T has
#
# - the mean true tilt within ``SETTLED_TILT`` of level-per-the-IMU, per axis: a law that levels
#   the platform per the IMU leaves the true tilt equal to minus the IMU's bias (`level_tilt`);
#   the mean, because a settled platform still shows the swing the law leaves alone and the
#   plant's own small motions;
# - the true CoM swing small: max |(x_c, y_c)| (Euclidean) below ``SETTLED_XC``;
# - the masses still: each q_m moved less than ``SETTLED_STILL`` peak to peak;
# - yaw and every arm joint on target: the mean error within ``SETTLED_OUTPUT``;
#
# and no mass went beyond ``SETTLED_STROKE`` at any time of the run (a run that did never counts
# as settled). The settling time is the earliest such T; None if the run does not end settled
# (a run shorter than one window never does). It is the time from which the platform stayed
# settled, not that time plus the window it takes to see that it did.
#
# *Unstable* (`judge`): a non-finite state, MuJoCo's divergence reset, |phi| beyond
# ``UNSTABLE_TILT`` at any time, or a tilt envelope still growing at the end (the peak |phi| of
# the last ``STILL_WINDOW`` above ``GROWTH_RATIO`` times that of the window before, and above
# the settled tilt band, so that noise on a settled platform never counts).
# *End-stop contact*: |q_m| within ``END_STOP_MARGIN`` of the rail travel at any logged sample
# (the MJCF's rail is a joint limit at +-travel; the plant reports no contact of its own).

SETTLED_TILT = 1.5e-3  # [rad], the window's mean, from level-per-the-IMU
SETTLED_STILL = 1e-2  # [m] peak to peak over the window
STILL_WINDOW = 10.0  # [s]
SETTLED_OUTPUT = 5e-3  # [rad], the window's mean error
SETTLED_XC = 3e-3  # [m], the window's largest |x_c|
SETTLED_STROKE = 0.78  # [m], |q_m| never beyond (the end stops are at the rail travel, 0.8 m)
UNSTABLE_TILT = 0.35  # [rad] (the daemon's default safety.max_tilt_rad)
GROWTH_RATIO = 1.2
END_STOP_MARGIN = 1e-3  # [m]


def settled_in_words() -> str:
    """The settled definition in one sentence, from its constants (for reports)."""
    return (
        f"a run is settled from T when every {STILL_WINDOW:g} s window from T on has the mean "
        "tilt within "
        f"{SETTLED_TILT * 1e3:g} mrad of level per the IMU, max |x_c| under "
        f"{SETTLED_XC * 1e3:g} mm, the masses still (< {SETTLED_STILL * 1e3:g} mm peak to "
        f"peak), yaw and arm means within {SETTLED_OUTPUT * 1e3:g} mrad of target, and no "
        f"mass went beyond {SETTLED_STROKE:g} m"
    )


def level_tilt(imu_bias: Vector | tuple[float, ...], gamma: float = 0.0) -> Vector:
    """The true tilt (alpha, beta) (2,) [rad] of a platform levelled per a biased IMU.

    The bias (roll, pitch, yaw) (3,) [rad] is a body-frame rotation of the IMU (it reads the
    true attitude times the bias); a platform the IMU reads level at yaw `gamma` [rad] is truly
    tilted by minus the roll/pitch bias turned by the yaw (small angles).
    """
    b = np.asarray(imu_bias, dtype=float)
    c, s = np.cos(gamma), np.sin(gamma)
    return -np.array([c * b[0] - s * b[1], s * b[0] + c * b[1]], dtype=np.float64)


def tilt_allowance(imu_bias: Vector | tuple[float, ...], gamma: float = 0.0) -> Vector:
    """How far from true level (per axis, (2,) [rad]) a biased IMU lets a level platform be."""
    return np.abs(level_tilt(imu_bias, gamma))


def sliding_range(x: Vector, width: int) -> tuple[Vector, Vector]:
    """Max and min of `x` (N,) over each trailing window of `width` samples.

    Returns two (N,) arrays; entry i covers x[i - width + 1 .. i], or x[0 .. i] while i is
    shorter than the window (van Herk / Gil-Werman: two block-wise running maxima, O(N)).
    """
    n = x.size
    w = max(1, min(int(width), n))

    def running_max(v: Vector) -> Vector:
        pad = (-n) % w
        blocks = np.concatenate([v, np.full(pad, -np.inf)]).reshape(-1, w)
        g = np.maximum.accumulate(blocks, axis=1).ravel()
        h = np.maximum.accumulate(blocks[:, ::-1], axis=1)[:, ::-1].ravel()
        out = np.empty(n)
        out[: w - 1] = np.maximum.accumulate(v[: w - 1])
        j = np.arange(n - w + 1)
        out[w - 1 :] = np.maximum(h[j], g[j + w - 1])
        return out

    return running_max(x), -running_max(-x)


@dataclass(frozen=True)
class SettleLimits:
    """What the judgement compares against (from the plant and the configuration).

    Attributes
    ----------
    qm_star_true : (2,)
        The true plant's balancing mass position [m] (NaN where it has none within the rails).
    rail_travel
        The plant's rail travel [m].
    actuator_limits : (10,)
        The plant's actuator limits [N, N m], command order.
    level_tilt : (2,)
        The true tilt that is level per the IMU [rad] (`level_tilt`): the settled band's centre.
    """

    qm_star_true: Vector
    rail_travel: float
    actuator_limits: Vector
    level_tilt: Vector = field(default_factory=lambda: np.zeros(2))

    @property
    def tilt_allowance(self) -> Vector:
        """How far from true level the IMU's bias lets a level platform be, per axis [rad]."""
        return np.asarray(np.abs(np.asarray(self.level_tilt, dtype=float)), dtype=np.float64)


@dataclass(frozen=True)
class Judgement:
    """The settled reading of one run (units rad, m, s; "final" = the last ``STILL_WINDOW``).

    Attributes
    ----------
    settled
        The run ends settled.
    settling_time
        Earliest time from which the run stays settled [s]; None if it ends unsettled.
    unstable
        See the module notes; `unstable_reason` says which rule (empty when stable).
    end_stop
        A mass came within ``END_STOP_MARGIN`` of an end stop.
    qm_peak : (2,)
        Largest |q_m| per axis over the run [m].
    actuator_peak : (10,)
        Largest |u| over the run as a share of each actuator's limit [-] (1 = at the limit).
    final_tilt : (2,)
        Largest |alpha|, |beta| [rad].
    final_xc
        Largest |(x_c, y_c)| [m].
    final_qm_err : (2,)
        Largest |q_m - q_m*_true| per axis [m].
    final_gamma_err, final_qr_err
        Largest yaw error and arm error (over the joints) [rad].
    """

    settled: bool
    settling_time: float | None
    unstable: bool
    unstable_reason: str
    end_stop: bool
    qm_peak: Vector
    actuator_peak: Vector
    final_tilt: Vector
    final_xc: float
    final_qm_err: Vector
    final_gamma_err: float
    final_qr_err: float

    @property
    def at_force_limit(self) -> bool:
        """Some actuator reached its limit."""
        return bool(np.any(self.actuator_peak >= 1.0 - 1e-9))


def _window_mean(x: Vector, width: int) -> Vector:
    """Mean of `x` (N,) over each trailing window of `width` samples (N,) (fewer at the start)."""
    c = np.concatenate([[0.0], np.cumsum(x, dtype=float)])
    i = np.arange(1, x.size + 1)
    lo = np.maximum(i - width, 0)
    return np.asarray((c[i] - c[lo]) / (i - lo), dtype=float)


def settled_mask(
    log: StateLog, targets: RunTargets, level: Vector | None = None
) -> NDArray[np.bool_]:
    """Which samples of `log` (N,) start a settled window (see the module notes).

    `level` (2,) [rad] is the true tilt that is level per the IMU (`level_tilt`; zero without).
    Sample i: the ``STILL_WINDOW`` that starts at i (the run's trailing window for the last
    ``STILL_WINDOW``) holds every band. All False for a run shorter than ``STILL_WINDOW`` and
    for a run whose masses went beyond ``SETTLED_STROKE``.
    """
    t = log.t
    lv = np.zeros(2) if level is None else np.asarray(level, dtype=float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    width = round(STILL_WINDOW / dt) + 1
    if t[-1] - t[0] < STILL_WINDOW - 1e-9:
        return np.zeros(t.size, dtype=bool)
    qm = log.stack(["qm_x", "qm_y"])
    if np.any(np.abs(qm) > SETTLED_STROKE):
        return np.zeros(t.size, dtype=bool)
    # the window starting at i is the trailing window ending at i + width - 1
    ends = np.minimum(np.arange(t.size) + width - 1, t.size - 1)
    ok = np.ones(t.size, dtype=bool)
    for k, name in enumerate(("alpha", "beta")):
        ok &= np.abs(_window_mean(log[name] - lv[k], width)[ends]) < SETTLED_TILT
    xc_hi, _ = sliding_range(np.hypot(log["xc"], log["yc"]), width)
    ok &= xc_hi[ends] < SETTLED_XC
    outputs = [log["gamma"] - targets.gamma_des]
    outputs += [log[f"q{i}"] - targets.qr_des[i - 1] for i in range(1, 8)]
    for err in outputs:
        ok &= np.abs(_window_mean(err, width)[ends]) < SETTLED_OUTPUT
    for k in range(2):
        hi, lo = sliding_range(qm[:, k], width)
        ok &= (hi - lo)[ends] < SETTLED_STILL
    return np.asarray(ok, dtype=bool)


def settling_time_of(t: Vector, settled: NDArray[np.bool_]) -> float | None:
    """Earliest time from which `settled` (N,) holds to the end [s]; None if the end is not."""
    if settled.size == 0 or not settled[-1]:
        return None
    unsettled = np.flatnonzero(~settled)
    return float(t[0] if unsettled.size == 0 else t[int(unsettled[-1]) + 1])


def _instability(log: StateLog, band: float, divergence_warnings: int) -> str:
    """Why the run is unstable, or "" (rules in the module notes)."""
    state = np.column_stack([v for k, v in log.columns.items() if k != "t"])
    if not np.all(np.isfinite(state)):
        return "non-finite state"
    if divergence_warnings:
        return f"the physics diverged ({divergence_warnings} MuJoCo resets)"
    tilt = np.abs(log.stack(["alpha", "beta"])).max(axis=1)
    if tilt.max() > UNSTABLE_TILT:
        return f"tilt {tilt.max():.3f} rad beyond {UNSTABLE_TILT:g} rad"
    t = log.t
    last = t >= t[-1] - STILL_WINDOW
    before = (t >= t[-1] - 2 * STILL_WINDOW) & ~last
    if t[-1] - t[0] >= 2 * STILL_WINDOW and before.any():
        peak, peak_before = float(tilt[last].max()), float(tilt[before].max())
        if peak > band and peak > GROWTH_RATIO * peak_before:
            return f"tilt envelope growing ({peak_before:.2e} -> {peak:.2e} rad)"
    return ""


def judge(
    log: StateLog, targets: RunTargets, limits: SettleLimits, divergence_warnings: int = 0
) -> Judgement:
    """The settled judgement of `log` (the plant's truth) against `targets` and `limits`."""
    t = log.t
    if t.size < 2:
        raise ValueError("the log has fewer than two rows")
    allow = limits.tilt_allowance
    ok = settled_mask(log, targets, limits.level_tilt)
    final = t >= t[-1] - STILL_WINDOW
    qm = log.stack(["qm_x", "qm_y"])
    u = np.abs(log.stack(["u_yaw", "u_mx", "u_my", *(f"u{i}" for i in range(1, 8))]))
    qr = log.stack([f"q{i}" for i in range(1, 8)])
    reason = _instability(log, SETTLED_TILT + float(allow.max()), divergence_warnings)
    with np.errstate(invalid="ignore"):
        qm_peak = np.nanmax(np.abs(qm), axis=0)
        return Judgement(
            settled=bool(ok[-1]),
            settling_time=settling_time_of(t, ok),
            unstable=bool(reason),
            unstable_reason=reason,
            end_stop=bool(np.any(qm_peak >= limits.rail_travel - END_STOP_MARGIN)),
            qm_peak=qm_peak,
            actuator_peak=u.max(axis=0) / np.asarray(limits.actuator_limits, dtype=float),
            final_tilt=np.abs(log.stack(["alpha", "beta"])[final]).max(axis=0),
            final_xc=float(np.hypot(log["xc"], log["yc"])[final].max()),
            final_qm_err=np.abs(qm[final] - limits.qm_star_true).max(axis=0),
            final_gamma_err=float(np.abs(log["gamma"][final] - targets.gamma_des).max()),
            final_qr_err=float(np.abs(qr[final] - targets.qr_des).max()),
        )
