"""Large swings under the default law: how soon the CoM swing is under 5 cm, and settled.

Runs `hil.desk.simulate.run_closed_loop` (the plant's MuJoCo truth) from a roll = pitch swing of
0.05 and 0.1 rad: on the nominal plant with a perfect IMU, and on ``--plants`` plants drawn
from the +-10 % box (every mass and the wire length +-10 %, rails and arm mount +-1 cm;
`hil.desk.campaign_bounds.draw_plant`, seed ``--seed``) with a noisy IMU (1 mrad, 2 mrad/s). Each
run is measured on the plant's truth:

- *under 5 cm*: from when on the CoM swing amplitude ``max hypot(x_c, x_c_dot / omega)`` over
  both axes stays under 5 cm (``omega = sqrt(g / L_c)`` of the run's plant, L_c its CoM depth);
- *settled*: `hil.desk.analysis.judge` (the settled definition) against the plant's true balancing
  point;
- the limits: peak |q_m| (no mass beyond 0.78 m), each arm joint's peak as a share of its
  limit, each actuator's peak force or torque as a share of its limit.

It prints the Markdown table of docs/control.md ("Large swings") and, with ``--png``, plots each
run's amplitude envelope with the 5 cm line.

    .venv/bin/python benchmarks/large_swings.py [--plants 10] [--workers 2] [--png FILE]
        [--out FILE]

About 6 minutes on the project's 2-core machine (22 runs of 180-240 s).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position
from description.state_log import U_COLUMNS
from hil.config import config_from_mapping
from hil.desk.analysis import SETTLED_STROKE, SettleLimits, judge, level_tilt
from hil.desk.campaign_bounds import CampaignBounds, draw_plant, run_config
from hil.desk.simulate import Scenario, run_closed_loop

PAPER_QR = (math.pi / 4, math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0)
#: The CoM swing the first target counts down to [m].
SMALL = 0.05
#: Each amplitude's run length [s]: past its targets' times (and 1.3 times them) with room.
DURATION = {0.05: 180.0, 0.1: 240.0}
#: The issue's targets: under 5 cm by, and settled by [s] (None: no target).
TARGET_SMALL = {0.05: 90.0, 0.1: 180.0}
TARGET_SETTLED: dict[float, float | None] = {0.05: 150.0, 0.1: None}
#: The box's IMU: attitude and gyro noise, 1 sigma.
BOX_IMU = {"imu_noise_rad": 1e-3, "imu_rate_noise_rad_s": 2e-3}
#: How much slower than the nominal run a box run may be.
BOX_RATIO = 1.3


@dataclass(frozen=True)
class Run:
    """One run: a plant (None: nominal), an IMU, a swing."""

    amplitude: float
    index: int | None
    seed: int


def _config(run: Run) -> Any:
    base = config_from_mapping({"controller": {"law": "robust"}})
    if run.index is None:
        return base
    noise = {k: (v, v) for k, v in BOX_IMU.items()}
    bounds = replace(CampaignBounds(), imu_bias_rad=(0.0, 0.0), imu_latency_s=(0.0, 0.0), **noise)
    return run_config(base, draw_plant(bounds, run.seed, run.index))


def measure(run: Run) -> dict[str, Any]:
    """Run `run` and measure it (module notes)."""
    cfg = _config(run)
    scen = Scenario(DURATION[run.amplitude], 0.0, PAPER_QR, run.amplitude, run.amplitude)
    res = run_closed_loop(cfg, "robust", scen)
    log, p = res.log, cfg.plant_model
    dyn = PlatformDynamics(p)
    true_qm = balancing_mass_position(dyn, res.targets.qr_des)
    lim = SettleLimits(
        qm_star_true=true_qm,
        rail_travel=res.rail_travel,
        actuator_limits=res.actuator_limits,
        level_tilt=level_tilt(cfg.plant.imu_bias_rad),
    )
    j = judge(log, res.targets, lim, res.divergence_warnings)
    t, xy = log.t, log.stack(["xc", "yc"])
    com_depth = abs(float(dyn.com(np.zeros(12))[2]))
    omega = math.sqrt(p.gravity / (p.wire_length + com_depth))
    amp = np.max(np.hypot(xy, np.gradient(xy, t, axis=0) / omega), axis=1)
    above = np.nonzero(amp >= SMALL)[0]
    small = float(t[above[-1]]) if above.size else 0.0
    joints = log.stack([f"q{i + 1}" for i in range(7)])
    u = log.stack(list(U_COLUMNS))
    d = res.diagnostics
    step = 1.0
    keep = np.searchsorted(t, np.arange(0.0, t[-1], step))
    return {
        "amplitude": run.amplitude,
        "index": run.index,
        "small": small if small < t[-1] else None,
        "settle": j.settling_time,
        "end_stop": j.end_stop,
        "qm_peak": float(np.max(j.qm_peak)),
        "joint_share": float(np.max(np.max(np.abs(joints), axis=0) / p.arm_joint_limits)),
        "effort_share": float(np.max(np.max(np.abs(u), axis=0) / res.actuator_limits)),
        "arm_steps": 0 if d is None else d.arm_swing_steps,
        "t": t[keep].tolist(),
        "envelope": amp[keep].tolist(),
        "wall": res.wall_time,
    }


def _t(v: float | None) -> str:
    return "never" if v is None else f"{v:.1f} s"


def table(rows: list[dict[str, Any]]) -> list[str]:
    """The Markdown table (one row per amplitude and plant set, then the limits)."""
    out = ["| case | under 5 cm from | settled at | target | met |", "|---|---|---|---|---|"]
    for a in sorted(DURATION):
        nom = next(r for r in rows if r["amplitude"] == a and r["index"] is None)
        box = [r for r in rows if r["amplitude"] == a and r["index"] is not None]
        settle_target = TARGET_SETTLED[a]
        ok = nom["small"] is not None and nom["small"] <= TARGET_SMALL[a]
        if settle_target is not None:
            ok = ok and nom["settle"] is not None and nom["settle"] <= settle_target
        target = f"under 5 cm by {TARGET_SMALL[a]:.0f} s" + (
            f", settled by {settle_target:.0f} s" if settle_target is not None else ""
        )
        out.append(
            f"| nominal, {a:g} rad roll = pitch | {_t(nom['small'])} | {_t(nom['settle'])} | "
            f"{target} | {'yes' if ok else 'no'} |"
        )
        if not box:
            continue

        smalls = [r["small"] for r in box if r["small"] is not None]
        settles = [r["settle"] for r in box if r["settle"] is not None]
        slow_small = max(smalls) if len(smalls) == len(box) else math.inf
        ok_box = nom["small"] is not None and slow_small <= BOX_RATIO * nom["small"]
        settled_text = f"{len(settles)} of {len(box)} by {DURATION[a]:.0f} s" + (
            f", slowest {max(settles):.1f} s" if settles else ""
        )
        if nom["settle"] is not None:
            within = sum(s <= BOX_RATIO * nom["settle"] for s in settles)
            settled_text += f"; {within} within {BOX_RATIO:g}x of nominal"
            if settle_target is not None:
                ok_box = ok_box and within == len(box)
        small_text = (
            f"slowest {slow_small:.1f} s ({slow_small / nom['small']:.2f}x nominal)"
            if math.isfinite(slow_small) and nom["small"]
            else f"{len(box) - len(smalls)} never under 5 cm"
        )
        out.append(
            f"| {len(box)} plants of the +-10 % box, IMU 1 mrad, 2 mrad/s, {a:g} rad | "
            f"{small_text} | {settled_text} | within {BOX_RATIO:g}x of the nominal times | "
            f"{'yes' if ok_box else 'no'} |"
        )
    qm = max(r["qm_peak"] for r in rows)
    joint = max(r["joint_share"] for r in rows)
    effort = max(r["effort_share"] for r in rows)
    stops = sum(r["end_stop"] for r in rows)
    ok = qm <= SETTLED_STROKE and joint < 1.0 and effort <= 1.0 and stops == 0
    out.append(
        f"| every run ({len(rows)}) | peak q_m {qm:.3f} m, end stops {stops}; arm joints at "
        f"most {joint * 100:.0f} % of their limits; forces and torques at most "
        f"{effort * 100:.0f} % of theirs | no mass beyond {SETTLED_STROKE:g} m, joints and "
        f"efforts within limits | {'yes' if ok else 'no'} |"
    )
    return out


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Each run's CoM amplitude envelope, one panel per swing, the 5 cm line dashed."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.5))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(DURATION), sharey=True)
    for ax, a in zip(axes, sorted(DURATION), strict=True):
        for r in rows:
            if r["amplitude"] != a:
                continue
            nominal = r["index"] is None
            ax.semilogy(
                r["t"],
                np.maximum(r["envelope"], 1e-4),
                color="k" if nominal else "tab:blue",
                lw=1.6 if nominal else 0.7,
                alpha=1.0 if nominal else 0.6,
                label="nominal" if nominal else None,
            )
        ax.axhline(SMALL, color="tab:red", ls="--", lw=0.8, label="5 cm")
        ax.axvline(TARGET_SMALL[a], color="tab:red", ls=":", lw=0.8)
        ax.set_title(f"{a:g} rad roll = pitch (blue: the box, noisy IMU)")
        ax.set_xlabel("t [s]")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("CoM swing amplitude [m]")
    axes[0].legend(loc="lower left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", type=int, default=10, help="plants from the box per swing (10)")
    ap.add_argument("--seed", type=int, default=16, help="the box draws' seed (16)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--png", type=Path, help="write the envelopes' figure here")
    ap.add_argument("--out", type=Path, help="also write the table here")
    args = ap.parse_args()
    if args.plants < 0 or args.workers < 1:
        print("large_swings: --plants must be >= 0 and --workers >= 1", file=sys.stderr)
        return 2
    todo = [Run(a, i, args.seed) for a in sorted(DURATION) for i in (None, *range(args.plants))]
    rows: list[dict[str, Any]] = []
    started = time.monotonic()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = [pool.submit(measure, r) for r in todo]
        for n, fut in enumerate(as_completed(futures), 1):
            r = fut.result()
            rows.append(r)
            name = "nominal" if r["index"] is None else f"box plant {r['index']}"
            print(
                f"[{n}/{len(todo)} {time.monotonic() - started:.0f} s] {r['amplitude']:g} rad, "
                f"{name}: under 5 cm from {_t(r['small'])}, settled {_t(r['settle'])}, peak "
                f"q_m {r['qm_peak']:.3f} m",
                file=sys.stderr,
                flush=True,
            )
    rows.sort(key=lambda r: (r["amplitude"], -1 if r["index"] is None else r["index"]))
    lines = table(rows)
    print("\n".join(lines))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    if args.png:
        plot(rows, args.png)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
