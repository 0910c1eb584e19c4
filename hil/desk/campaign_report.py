"""The report of ``hil campaign``: summary statistics, ``campaign.md``, ``campaign.csv``, ``.png``.

Percentiles are over all runs; a run that ends unsettled has an infinite settling time (so the
p90 reads "not settled" once more than a tenth of the runs are), and a missing value (a failed
run) is left out of the other columns' statistics.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.desk.analysis import settled_in_words
from hil.desk.campaign_run import COLUMNS, Row


@dataclass(frozen=True)
class CampaignInfo:
    """What was run: shown at the head of ``campaign.md``.

    Attributes
    ----------
    law
        The controller's law.
    runs, duration, seed
        Number of runs, simulated time of each [s], campaign seed.
    settle_by
        A run counts as settled when it settles no later than this [s].
    initial_roll, initial_pitch
        Initial tilt of every run [rad].
    engine
        Where it ran (process pool or Dask scheduler), in words.
    wall_time
        Wall-clock time of the whole campaign [s].
    bounds
        The ranges used, ``{key: (lo, hi)}`` (hil.desk.campaign_bounds).
    rail_travel
        The plant's nominal rail travel [m].
    command
        The command line that reproduces it.
    """

    law: str
    runs: int
    duration: float
    seed: int
    settle_by: float
    initial_roll: float
    initial_pitch: float
    engine: str
    wall_time: float
    bounds: Mapping[str, tuple[float, float]]
    rail_travel: float
    command: str


def _values(rows: Sequence[Row], key: str) -> NDArray[np.float64]:
    return np.array([float(r[key]) for r in rows if r.get(key) is not None], dtype=float)


def settling_times(rows: Sequence[Row]) -> NDArray[np.float64]:
    """Settling time of each run [s], inf where it ends unsettled (N,)."""
    return np.array(
        [math.inf if r["settling_time"] is None else float(r["settling_time"]) for r in rows]
    )


def percentiles(values: NDArray[np.float64]) -> tuple[float, float, float]:
    """(median, p90, max) of `values`; NaNs where there are none."""
    if values.size == 0:
        return (math.nan, math.nan, math.nan)
    med, p90 = np.percentile(values, [50, 90], method="higher")
    return float(med), float(p90), float(values.max())


@dataclass(frozen=True)
class CampaignSummary:
    """The campaign's figures (counts, and (median, p90, max) triples in SI units)."""

    runs: int
    settled_in_time: int
    failed: int
    unstable: int
    end_stop: int
    at_force_limit: int
    settling_time: tuple[float, float, float]
    qm_peak: tuple[float, float, float]
    final_tilt: tuple[float, float, float]
    final_qm_err: tuple[float, float, float]
    final_qr_err: tuple[float, float, float]
    final_gamma_err: tuple[float, float, float]
    final_xc: tuple[float, float, float]

    @property
    def settled_share(self) -> float:
        """Share of runs settled in time [-]."""
        return self.settled_in_time / self.runs if self.runs else math.nan


def summarize(rows: Sequence[Row], settle_by: float) -> CampaignSummary:
    """The figures of `rows` (one per run); `settle_by` [s] as in `CampaignInfo`."""
    ts = settling_times(rows)
    peak = np.array(
        [
            max(float(r["qm_peak_x"]), float(r["qm_peak_y"]))
            for r in rows
            if r["qm_peak_x"] is not None and r["qm_peak_y"] is not None
        ]
    )
    forces = ("mass_force_peak", "yaw_torque_peak", "arm_torque_peak")
    return CampaignSummary(
        runs=len(rows),
        settled_in_time=int(np.sum(ts <= settle_by + 1e-9)),
        failed=sum(bool(r["error"]) for r in rows),
        unstable=sum(bool(r["unstable"]) for r in rows),
        end_stop=sum(bool(r["end_stop"]) for r in rows),
        at_force_limit=sum(
            any(r[k] is not None and float(r[k]) >= 1.0 - 1e-9 for k in forces) for r in rows
        ),
        settling_time=percentiles(ts),
        qm_peak=percentiles(peak),
        final_tilt=percentiles(_values(rows, "final_tilt")),
        final_qm_err=percentiles(_values(rows, "final_qm_err")),
        final_qr_err=percentiles(_values(rows, "final_qr_err")),
        final_gamma_err=percentiles(_values(rows, "final_gamma_err")),
        final_xc=percentiles(_values(rows, "final_xc")),
    )


def _triple(values: tuple[float, float, float], scale: float, unit: str, digits: int = 2) -> str:
    def one(v: float) -> str:
        if math.isinf(v):
            return "not settled"
        if math.isnan(v):
            return "-"
        return f"{v * scale:.{digits}f} {unit}"

    return " / ".join(one(v) for v in values)


def markdown(info: CampaignInfo, s: CampaignSummary, rows: Sequence[Row]) -> str:
    """The text of ``campaign.md``."""
    pct = 100.0 * s.settled_share if s.runs else math.nan
    lines = [
        f"# Campaign: {info.runs} perturbed plants, law `{info.law}`",
        "",
        f"`{info.command}`",
        "",
        f"{info.duration:g} s per run from roll {info.initial_roll:g} rad, pitch "
        f"{info.initial_pitch:g} rad; seed {info.seed}; {info.engine}; wall time "
        f"{info.wall_time:.1f} s. Settled: {settled_in_words()}, all on the plant's truth "
        '(docs/control.md, the settled definition). "Final" = the largest value over the '
        "last 10 s.",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| runs | {s.runs} |",
        f"| settled within {info.settle_by:g} s | {s.settled_in_time} ({pct:.1f} %) |",
        f"| unstable | {s.unstable} |",
        f"| failed (the run raised; see below) | {s.failed} |",
        f"| end-stop contacts | {s.end_stop} |",
        f"| runs with an actuator at its limit | {s.at_force_limit} |",
        f"| settling time, median / p90 / max | {_triple(s.settling_time, 1.0, 's', 1)} |",
        f"| peak mass travel max \\|q_m\\|, median / p90 / max | {_triple(s.qm_peak, 1.0, 'm', 3)} "
        f"(rails +-{info.rail_travel:g} m) |",
        f"| final tilt max(\\|alpha\\|, \\|beta\\|) | {_triple(s.final_tilt, 1e3, 'mrad')} |",
        f"| final \\|q_m - q_m*_true\\| | {_triple(s.final_qm_err, 1e3, 'mm')} |",
        f"| final arm error max \\|q_r - q_r_des\\| | {_triple(s.final_qr_err, 1e3, 'mrad')} |",
        f"| final yaw error | {_triple(s.final_gamma_err, 1e3, 'mrad')} |",
        f"| final \\|x_c\\| | {_triple(s.final_xc, 1e3, 'mm')} |",
        "",
    ]
    late = [
        r
        for r in rows
        if r["settling_time"] is None or float(r["settling_time"]) > info.settle_by + 1e-9
    ]
    if late:
        lines += [
            f"Runs not settled within {info.settle_by:g} s ({len(late)}; parameters in "
            "campaign.csv):",
            "",
            "| run | why | final tilt [mrad] | final q_m err [mm] | final arm err [mrad] |",
            "|---|---|---|---|---|",
        ]
        for r in late[:50]:
            if r["error"]:
                why = f"failed: {r['error']}"
            elif r["unstable"]:
                why = f"unstable: {r['unstable_reason']}"
            elif r["settling_time"] is not None:
                why = f"settled at {float(r['settling_time']):.1f} s"
            else:
                why = "ends unsettled" + (", end-stop contact" if r["end_stop"] else "")
            lines.append(
                f"| {r['index']} | {why} | {_fmt(r['final_tilt'], 1e3)} | "
                f"{_fmt(r['final_qm_err'], 1e3)} | {_fmt(r['final_qr_err'], 1e3)} |"
            )
        if len(late) > 50:
            lines.append(f"| ... | {len(late) - 50} more | | | |")
        lines.append("")
    lines += ["Bounds (factors multiply the plant's value, offsets add to it):", ""]
    lines += ["| parameter | range |", "|---|---|"]
    lines += [f"| {k} | [{lo:g}, {hi:g}] |" for k, (lo, hi) in info.bounds.items()]
    return "\n".join(lines) + "\n"


def _fmt(v: Any, scale: float) -> str:
    return "-" if v is None else f"{float(v) * scale:.2f}"


def write_csv(rows: Sequence[Row], path: Path) -> Path:
    """``campaign.csv``: one row per run, columns `hil.desk.campaign_run.COLUMNS` (empty = none)."""
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(COLUMNS)
        for r in rows:
            writer.writerow(["" if r[c] is None else _cell(r[c]) for c in COLUMNS])
    return path


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def plot_campaign(info: CampaignInfo, rows: Sequence[Row], path: Path) -> Path:
    """``campaign.png``: settling times, peak mass travel, final tilt and mass/arm errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(2, 2, figsize=(10.0, 7.5))
    ts = settling_times(rows)
    ax = axes[0, 0]
    done = ts[np.isfinite(ts)]
    if done.size:
        ax.hist(done, bins=20, range=(0.0, info.duration), color="C0")
    else:
        ax.text(0.5, 0.5, "no run settled", transform=ax.transAxes, ha="center")
    ax.set_xlim(0.0, info.duration)
    ax.axvline(info.settle_by, color="k", ls="--", lw=0.8)
    ax.set_title(f"settling time ({int(np.sum(~np.isfinite(ts)))} of {len(rows)} not settled)")
    ax.set_xlabel("settling time [s]")
    ax.set_ylabel("runs")
    ax = axes[0, 1]
    for key, label, color in (("qm_peak_x", "$m_x$", "C0"), ("qm_peak_y", "$m_y$", "C1")):
        ax.hist(_values(rows, key), bins=20, alpha=0.6, label=label, color=color)
    ax.axvline(info.rail_travel, color="k", ls="--", lw=0.8, label="end stop")
    ax.set_title("peak mass travel")
    ax.set_xlabel("max $|q_m|$ [m]")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    ax.hist(_values(rows, "final_tilt") * 1e3, bins=20, color="C2")
    ax.axvline(1.0, color="k", ls="--", lw=0.8)
    ax.set_title("final tilt (last 10 s)")
    ax.set_xlabel(r"max $|\phi|$ [mrad]")
    ax.set_ylabel("runs")
    ax = axes[1, 1]
    ax.hist(
        _values(rows, "final_qm_err") * 1e3,
        bins=20,
        alpha=0.6,
        color="C3",
        label="$|q_m - q_m^*|$ [mm]",
    )
    ax.hist(
        _values(rows, "final_qr_err") * 1e3,
        bins=20,
        alpha=0.6,
        color="C4",
        label="arm error [mrad]",
    )
    ax.set_title("final errors (last 10 s)")
    ax.legend(fontsize=8)
    for ax in axes.ravel():
        ax.grid(True, lw=0.3)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    fig.suptitle(f"campaign: {len(rows)} plants, law {info.law}, {info.duration:g} s")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_report(info: CampaignInfo, rows: Sequence[Row], out: Path) -> CampaignSummary:
    """Write ``campaign.md``, ``campaign.csv`` and ``campaign.png`` into `out`."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(rows, info.settle_by)
    (out / "campaign.md").write_text(markdown(info, summary, rows), encoding="utf-8")
    write_csv(rows, out / "campaign.csv")
    plot_campaign(info, rows, out / "campaign.png")
    return summary
