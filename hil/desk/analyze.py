"""`hil analyze` and `hil tune --law robust`: the loop over the uncertainty set, and its design.

Both build the configured controller and linearize its loop on the plants of an uncertainty box
(`controller.robust_tuning`): the nominal plant, the nominal plant with the largest IMU latency,
and each parameter at each of its bounds alone. `analyze` prints, per plant, the slowest decay
rate, the slowest eigenvalue and the RMS mass and tilt motion per milliradian of IMU attitude
noise, and with ``--out`` writes ``analysis.md`` and ``eigenvalues.png`` (nominal and worst
plant). `tune --law robust` searches the robust law's gains for the best worst-case decay under
the noise bound and prints them as TOML, with the margins as comments.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hil.errors import UsageError

#: The robust law's gains that `hil tune --law robust` searches over.
TUNED_GAINS = ("D", "D_c:x", "D_c:y", "K_c", "D_m", "K_m")


def _box(args: argparse.Namespace) -> Any:
    from controller.robust_tuning import UncertaintySet

    for name in ("relative", "absolute", "latency"):
        v = getattr(args, name)
        if not (math.isfinite(v) and 0 <= v < (0.5 if name == "relative" else 1.0)):
            raise UsageError(f"--{name} = {v!r} is out of range")
    wire = None
    if args.wire is not None:
        lo, hi = args.wire
        if not (math.isfinite(lo) and math.isfinite(hi) and -0.5 < lo <= hi < 0.5):
            raise UsageError(f"--wire {lo!r} {hi!r}: want -0.5 < LO <= HI < 0.5")
        wire = (lo, hi)
    return UncertaintySet(
        relative=args.relative, absolute=args.absolute, latency=args.latency, wire=wire
    )


def _builder(cfg: Any, law: str) -> Any:
    from hil.config import Config
    from hil.daemon.factory import build_controller

    assert isinstance(cfg, Config)

    def build(gains: Mapping[str, float]) -> Any:
        merged = dict(cfg.law_gains)
        merged[law] = dict(gains)
        from msgspec.structs import replace

        return build_controller(replace(cfg, law_gains=merged), law)

    return build


def _table(report: Any) -> list[str]:
    rows = [
        "| plant | decay rate [1/s] | slowest eigenvalue | mass RMS per mrad noise [mm] | "
        "tilt RMS per mrad noise [mrad] |",
        "|---|---|---|---|---|",
    ]
    for a in report.analyses:
        if a.note:
            rows.append(f"| {a.case.name} | not stable | {a.note} | - | - |")
            continue
        ev = a.eigenvalues[0]
        rows.append(
            f"| {a.case.name} | {a.rate:+.4f} | {ev.real:+.4f}{ev.imag:+.4f}j | "
            f"{a.mass_jitter_per_mrad * 1e3:.2f} | {a.tilt_jitter_per_mrad * 1e3:.3f} |"
        )
    w = report.worst
    rows.append("")
    rows.append(
        f"worst plant: {w.case.name}, decay rate {w.rate:+.4f} 1/s "
        f"({'stable' if w.rate > 0 else 'NOT STABLE'}{': ' + w.note if w.note else ''}); "
        "largest mass RMS per mrad of IMU noise "
        f"{report.worst_jitter * 1e3:.2f} mm"
    )
    return rows


def _plot(report: Any, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nominal = report.analyses[0]
    worst = report.worst if report.worst.eigenvalues.size else nominal
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, lim in zip(axes, (None, 1.5), strict=True):
        for a, style in ((nominal, "o"), (worst, "x")):
            ev = a.eigenvalues
            ax.plot(ev.real, ev.imag, style, label=f"{a.case.name} ({a.rate:+.4f} 1/s)", ms=5)
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_xlabel("Re [1/s]")
        ax.set_ylabel("Im [rad/s]")
        ax.grid(True, alpha=0.3)
        if lim is not None:
            ax.set_xlim(-lim, 0.2 * lim)
            ax.set_ylim(-lim, lim)
            ax.set_title("near the imaginary axis")
        else:
            ax.set_title("closed-loop eigenvalues")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cmd_analyze(args: argparse.Namespace) -> int:
    """`hil analyze`: the linearized loop on each plant of the box."""
    from controller.robust_tuning import analyse_over
    from hil.config import load_config
    from hil.daemon.factory import build_controller

    cfg = load_config(args.config)
    law = args.law or cfg.controller.law
    from controller.errors import UnknownLawError
    from controller.registry import check_law_name

    try:
        check_law_name(law)
    except UnknownLawError as exc:
        raise UsageError(str(exc)) from None
    box = _box(args)
    if args.schedule:
        if law != "robust":
            raise UsageError(f"--schedule: the gain schedule is the robust law's, not {law!r}")
        return _analyze_schedule(cfg, box)
    ctrl = build_controller(cfg, law)
    cases = box.corners(ctrl.dynamics.params)
    report = analyse_over(_builder(cfg, law), cfg.law_gains[law], cases, cfg.period)
    rows = [f"law {law}, {len(cases)} plants ({box.describe()}):", "", *_table(report)]
    print("\n".join(rows))
    if args.out:
        out = Path(args.out)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"--out {args.out!r}: {exc.strerror}") from None
        (out / "analysis.md").write_text("\n".join(rows) + "\n", encoding="utf-8")
        _plot(report, out / "eigenvalues.png")
        print(f"wrote {out / 'analysis.md'} and {out / 'eigenvalues.png'}")
    return 0 if report.worst_rate > 0 else 1


def _analyze_schedule(cfg: Any, box: Any) -> int:
    """`hil analyze --schedule`: each entry of ``[schedule]`` on the box with its wire interval;
    one row per entry, exit 1 when one is not stable there."""
    from dataclasses import replace

    from controller.robust_tuning import analyse_over
    from hil.daemon.factory import build_controller

    entries = cfg.schedule.entries
    if not entries:
        raise UsageError("--schedule: the configuration's [schedule] has no entries")
    model = build_controller(cfg, "robust").dynamics.params
    rows = [
        f"the robust law's gain schedule, {len(entries)} entries, each on its box "
        f"({box.describe()}, the wire narrowed to the entry's):",
        "",
        "| entry | wire | plants | worst plant | decay rate [1/s] | mass RMS per mrad noise [mm] |",
        "|---|---|---|---|---|---|",
    ]
    stable = True
    for i, e in enumerate(entries):
        own = replace(box, wire=tuple(e.wire))
        cases = own.corners(model)
        gains = {**cfg.law_gains["robust"], **e.entry().gains}
        report = analyse_over(_builder(cfg, "robust"), gains, cases, cfg.period)
        w = report.worst
        stable &= w.rate > 0
        rows.append(
            f"| {i} | {e.wire[0] * 100:+g} % to {e.wire[1] * 100:+g} % | {len(cases)} | "
            f"{w.case.name} | {w.rate:+.4f}{'' if w.rate > 0 else ' (NOT STABLE)'} | "
            f"{report.worst_jitter * 1e3:.2f} |"
        )
    print("\n".join(rows))
    return 0 if stable else 1


def cmd_tune_robust(args: argparse.Namespace) -> int:
    """`hil tune --law robust`: the robust law's gains over the box, as TOML."""
    from controller.robust_tuning import tune_robust
    from hil.config import load_config
    from hil.daemon.factory import build_controller
    from hil.progress import Progress

    cfg = load_config(args.config)
    box = _box(args)
    if not (math.isfinite(args.max_jitter) and args.max_jitter > 0):
        raise UsageError(f"--max-jitter must be positive, got {args.max_jitter!r}")
    ctrl = build_controller(cfg, "robust")
    cases = box.corners(ctrl.dynamics.params)
    prog = Progress("tune robust", unit="evaluations")
    res = tune_robust(
        _builder(cfg, "robust"),
        cfg.law_gains["robust"],
        TUNED_GAINS,
        cases,
        max_jitter=args.max_jitter * 1e-3,
        separation=args.separation,
        max_evaluations=args.evaluations,
        sample_period=cfg.period,
        progress=lambda n, r: prog(n, args.evaluations) if n % 5 == 0 else None,
    )
    prog(res.evaluations, res.evaluations)
    print(f"# `hil tune --law robust` over {len(cases)} plants ({box.describe()})")
    for row in _table(res.report):
        print(f"# {row}" if row else "#")
    print("[gains.robust]")
    for k in dict.fromkeys(n.split(":")[0] for n in TUNED_GAINS):
        v = res.gains[k]
        text = f"[{', '.join(f'{x:.4g}' for x in v)}]" if isinstance(v, list) else f"{v:.4g}"
        print(f"{k} = {text}")
    return 0 if res.report.worst_rate > 0 else 1


def add_box_options(p: argparse.ArgumentParser) -> None:
    """The uncertainty box's options, shared by `analyze` and `tune`."""
    p.add_argument(
        "--relative", type=float, default=0.10, help="+- fraction on lengths and masses (0.10)"
    )
    p.add_argument(
        "--absolute", type=float, default=0.01, help="+- metres on rail heights and mount (0.01)"
    )
    p.add_argument("--latency", type=float, default=0.02, help="largest IMU latency [s] (0.02)")
    p.add_argument(
        "--wire",
        nargs=2,
        type=float,
        metavar=("LO", "HI"),
        help="the wire's own bounds as fractions of the model's (default: +- --relative)",
    )


def register(sub: Any) -> None:
    """Add `hil analyze` to the subcommands."""
    p = sub.add_parser(
        "analyze", help="linearize the loop over the uncertainty set (eigenvalues, noise gain)"
    )
    p.add_argument("--law", help="the law to analyse (default: the config's)")
    add_box_options(p)
    p.add_argument("--config", metavar="FILE", help="TOML configuration (see config/example.toml)")
    p.add_argument("--out", metavar="DIR", help="also write analysis.md and eigenvalues.png here")
    p.add_argument(
        "--schedule",
        action="store_true",
        help="analyse each entry of the robust law's [schedule] on its own wire interval",
    )
    p.set_defaults(func=cmd_analyze)
