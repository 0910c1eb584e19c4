"""The paper's scenario for all four laws, and the markdown summary of their outcomes."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from controller.laws import LAW_NAMES
from description.state_log import RunTargets
from hil.config import PAPER_QR_DES, Config
from hil.desk.analysis import EXPECTED, RunMetrics, verdict
from hil.desk.simulate import Scenario, simulate
from hil.progress import Progress

#: Section 2.2 of the paper: gamma_des = 0, q_r^des = [pi/4, pi/2, 0, 0, 0, 0, 0], zero start.
PAPER_SCENARIO = Scenario(duration=90.0, gamma_des=0.0, qr_des=PAPER_QR_DES)


@dataclass(frozen=True)
class LawOutcome:
    """One law's run, as the summary reports it."""

    law: str
    targets: RunTargets
    metrics: RunMetrics
    figure: Path
    log: Path


def _fmt_time(value: float | None) -> str:
    return "never" if value is None else f"{value:.1f}"


def summary_markdown(outcomes: Sequence[LawOutcome], title: str, source: str, base: Path) -> str:
    """The summary table and verdicts for `outcomes`; figure links relative to folder `base`."""
    lines = [f"# {title}", "", source, ""]
    if outcomes:
        tg = outcomes[0].targets
        lines += [
            f"Targets: gamma_des = {tg.gamma_des:g} rad, q_r^des = "
            f"[{', '.join(f'{v:.4f}' for v in tg.qr_des)}] rad, "
            f"q_m* = [{tg.qm_star[0]:.6f}, {tg.qm_star[1]:.6f}] m "
            "(the paper's: [-0.430813, 0.434241] m for its arm).",
            "",
        ]
    w = outcomes[0].metrics.window if outcomes else 0.0
    lines += [
        f"Final errors are the largest absolute values over the last {w:.0f} s; a settling time "
        "is when the quantity last left its band (x_c 5 mm, phi 2 mrad, q_m 2 mm, yaw and arm "
        "5 mrad).",
        "",
        "| law | max abs x_c [m] | max abs phi [rad] | max abs q_m - q_m* [m] | q_m swing [m] | "
        "yaw err [rad] | arm err [rad] | settle x_c [s] | settle phi [s] | settle q_m [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for o in outcomes:
        m = o.metrics
        lines.append(
            f"| {o.law} | {m.xc_max:.2e} | {m.phi_max:.2e} | {m.qm_err_max:.3f} | "
            f"{m.qm_swing:.3f} | {m.gamma_err_max:.1e} | {m.qr_err_max:.1e} | "
            f"{_fmt_time(m.settling['xc'])} | {_fmt_time(m.settling['phi'])} | "
            f"{_fmt_time(m.settling['qm'])} |"
        )
    lines += ["", "| law | the paper reports | observed here | matches |", "|---|---|---|---|"]
    for o in outcomes:
        v = verdict(o.law, o.metrics)
        lines.append(f"| {o.law} | {v.expected} | {v.observed} | {'yes' if v.matches else 'NO'} |")
    links = [f"[{o.law}]({o.figure.relative_to(base).as_posix()})" for o in outcomes]
    lines += ["", "Figures: " + ", ".join(links)]
    return "\n".join(lines) + "\n"


def reproduce(
    cfg: Config,
    out_dir: str | Path,
    scenario: Scenario = PAPER_SCENARIO,
    laws: Sequence[str] = LAW_NAMES,
) -> list[LawOutcome]:
    """Run every law of `laws` on `scenario` into ``out_dir/<law>/`` and write summary.md."""
    out = Path(out_dir)
    outcomes = []
    for law in laws:
        res = simulate(cfg, law, scenario, out / law, progress=Progress(f"reproduce {law}"))
        assert res.figure_path is not None  # simulate draws it by default
        outcomes.append(LawOutcome(law, res.targets, res.metrics, res.figure_path, res.log_path))
    text = summary_markdown(
        outcomes,
        "Reproduction of the paper's simulation (offline, MuJoCo plant)",
        f"Scenario: {scenario.duration:g} s from rest, control at "
        f"{cfg.controller.rate_hz:g} Hz, physics at 1 kHz (RK4). "
        f"Expected behaviours: " + "; ".join(f"{k}: {v}" for k, v in EXPECTED.items()) + ".",
        out,
    )
    (out / "summary.md").write_text(text, encoding="utf-8")
    return outcomes
