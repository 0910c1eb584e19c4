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

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_bridge.truth_log import StateLog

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
class RunTargets:
    """What the run was driving to."""

    gamma_des: float
    qr_des: Vector
    qm_star: Vector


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
