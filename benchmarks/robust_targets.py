"""The default law's settling targets: each case run offline and judged by the plant's truth.

Runs `hil.desk.simulate.run_closed_loop` (the plant's MuJoCo truth, the IMU's error model) for the
nominal plant, each parameter at +-10 % (rails and arm mount +-1 cm), a Pixhawk-class IMU
(1.5 mrad, 3 mrad/s, 25 ms), an IMU biased by 2 mrad on each axis and sign, a 1 kg payload
picked up at the flange at 60 s (the demo's plant and IMU), the worst combined case (model
errors, a noisy, biased, late IMU and a swing: the rail guard must keep the masses inside
0.78 m) and two large swings, judges
every run with `hil.desk.analysis.judge` (the settled definition) against the plant's true
balancing point, and prints a Markdown table (case, what was measured, target, met or not).
The campaign row comes from `make campaign` (`hil campaign`), not from here.

    .venv/bin/python benchmarks/robust_targets.py [--law robust] [--workers 2] [--out DIR]
        [--config FILE]

About 10 minutes on the project's 2-core machine.
"""

from __future__ import annotations

import argparse
import sys
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position
from hil.config import config_from_mapping
from hil.desk.analysis import SettleLimits, judge, level_tilt
from hil.desk.demo import DEMO_IMU, DEMO_PLANT
from hil.desk.simulate import Scenario, run_closed_loop

ARM = (2.5, 2.5, 2.5, 2.5, 2.0, 2.0, 1.0)
#: The payload the fault script picks up at the flange [kg].
PAYLOAD_KG = 1.0
PAPER_QR = (np.pi / 4, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Case:
    """One row: a plant, an IMU, a start, and how long."""

    name: str
    group: str
    plant: dict[str, Any]
    imu: dict[str, Any]
    duration: float
    roll: float = 0.0
    pitch: float = 0.0
    payload_at: float | None = None


def cases() -> list[Case]:
    out = [Case("nominal", "nominal", {}, {}, 120.0)]
    for name, value in (
        ("arm_link_masses", ARM),
        ("mass_x", 10.0),
        ("mass_y", 10.0),
        ("platform_mass", 10.0),
        ("wire_length", 10.0),
    ):
        for f in (0.9, 1.1):
            v = [m * f for m in value] if isinstance(value, tuple) else value * f
            out.append(Case(f"{name} {(f - 1) * 100:+.0f} %", "single", {name: v}, {}, 120.0))
    offsets = (("rail_height_x", 0.125), ("rail_height_y", 0.275), ("arm_mount_depth", 0.05))
    for name, value in offsets:
        for d in (-0.01, 0.01):
            out.append(Case(f"{name} {d * 100:+.0f} cm", "single", {name: value + d}, {}, 120.0))
    out.append(Case("IMU noise 1 mrad", "noise", {}, {"imu_noise_rad": 1e-3}, 120.0))
    pixhawk = {"imu_noise_rad": 1.5e-3, "imu_rate_noise_rad_s": 3e-3, "imu_latency_s": 0.025}
    out.append(Case("IMU 1.5 mrad, 3 mrad/s, 25 ms", "pixhawk", {}, pixhawk, 120.0))
    worst_plant = {
        "arm_link_masses": [m * 1.07 for m in ARM],
        "mass_y": 9.4,
        "wire_length": 9.6,
        "platform_mass": 10.8,
    }
    worst_imu = {
        "imu_noise_rad": 0.8e-3,
        "imu_rate_noise_rad_s": 2e-3,
        "imu_bias_rad": [2e-3, -1e-3, 0.0],
        "imu_latency_s": 0.015,
    }
    out.append(Case("worst combined", "worst", worst_plant, worst_imu, 300.0, 0.03, -0.02))
    for axis, name in ((0, "roll"), (1, "pitch")):
        for sign in (1.0, -1.0):
            bias = [0.0, 0.0, 0.0]
            bias[axis] = sign * 2e-3
            label = f"IMU bias {name} {sign * 2:+.0f} mrad"
            out.append(Case(label, "bias", {}, {"imu_bias_rad": bias}, 120.0))
    payload = Case("payload +1 kg at 60 s", "payload", DEMO_PLANT, DEMO_IMU, 140.0, payload_at=60.0)
    out.append(payload)
    out.append(Case("swing 0.05 rad", "swing5", {}, {}, 150.0, 0.05, 0.05))
    out.append(Case("swing 0.1 rad", "swing10", {}, {}, 150.0, 0.1, 0.1))
    return out


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`base` with `over`'s tables merged in, key by key."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def run_case(case: Case, law: str, base: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run and judge `case` under `law`; `base` is a parsed config the case's plant and IMU
    are merged into (None: the defaults)."""
    data: dict[str, Any] = {"controller": {"law": law}, "plant": dict(case.imu)}
    if case.plant:
        data["model"] = {"plant": dict(case.plant)}
    cfg = config_from_mapping(_merged(base or {}, data))
    scen = Scenario(
        case.duration,
        0.0,
        PAPER_QR,
        case.roll,
        case.pitch,
        payload_at=case.payload_at,
        payload_mass=PAYLOAD_KG if case.payload_at is not None else 0.0,
    )
    run = run_closed_loop(cfg, law, scen)
    true_qm = balancing_mass_position(PlatformDynamics(cfg.plant_model), run.targets.qr_des)
    lim = SettleLimits(
        qm_star_true=true_qm,
        rail_travel=run.rail_travel,
        actuator_limits=run.actuator_limits,
        level_tilt=level_tilt(cfg.plant.imu_bias_rad),
    )
    j = judge(run.log, run.targets, lim, run.divergence_warnings)
    log = run.log
    last = log.t >= log.t[-1] - 30.0
    tilt_rms = float(np.sqrt(np.mean(log.stack(["alpha", "beta"])[last] ** 2)))
    qm = log.stack(["qm_x", "qm_y"])[last]
    jitter = float(np.sqrt(np.mean((qm - qm.mean(axis=0)) ** 2, axis=0)).max())
    xc = np.hypot(log["xc"], log["yc"])
    first, final = log.t <= 20.0, log.t >= log.t[-1] - 20.0
    decay = (float(xc[first].max()) - float(xc[final].max())) / (float(log.t[-1]) - 20.0)
    return {
        "case": case.name,
        "group": case.group,
        "settle": j.settling_time,
        "unstable": j.unstable,
        "end_stop": j.end_stop,
        "qm_peak": float(np.max(j.qm_peak)),
        "force_peak": float(np.max(j.actuator_peak[1:3])),
        "tilt": float(np.max(j.final_tilt)),
        "xc": j.final_xc,
        "qm_err": float(np.max(j.final_qm_err)),
        "arm_err": j.final_qr_err,
        "tilt_rms": tilt_rms,
        "jitter": jitter,
        "decay": decay,
    }


def case_duration(row: dict[str, Any]) -> float:
    """The simulated time of the row's case [s]."""
    return next(c.duration for c in cases() if c.name == row["case"])


def _t(v: float | None) -> str:
    return "not settled" if v is None else f"{v:.1f} s"


def table(rows: list[dict[str, Any]]) -> list[str]:
    by = {r["case"]: r for r in rows}
    single = [r for r in rows if r["group"] == "single"]
    nom, noise = by["nominal"], by["IMU noise 1 mrad"]
    pix, worst_case = by["IMU 1.5 mrad, 3 mrad/s, 25 ms"], by["worst combined"]
    s5, s10 = by["swing 0.05 rad"], by["swing 0.1 rad"]
    worst = max(single, key=lambda r: np.inf if r["settle"] is None else r["settle"])
    out = [
        "| case | measured | target | met |",
        "|---|---|---|---|",
        f"| paper's scenario, nominal plant | settled at {_t(nom['settle'])}; tilt "
        f"{nom['tilt'] * 1e3:.3f} mrad, masses {nom['qm_err'] * 1e3:.1f} mm from q_m* | <= 25 s | "
        f"{'yes' if nom['settle'] is not None and nom['settle'] <= 25 else 'no'} |",
        f"| each parameter +-10 %, rails/mount +-1 cm ({len(single)} plants) | "
        f"{sum(r['settle'] is not None and r['settle'] <= 40 for r in single)} of {len(single)} "
        f"settled by 40 s, {sum(r['settle'] is not None for r in single)} by "
        f"120 s; slowest: {worst['case']} ({_t(worst['settle'])}); "
        f"unstable {sum(r['unstable'] for r in single)} | <= 40 s each, never unstable | "
        f"{'yes' if all(r['settle'] is not None and r['settle'] <= 40 for r in single) else 'no'}"
        f" (never unstable: {'yes' if not any(r['unstable'] for r in single) else 'no'}) |",
        f"| IMU attitude noise 1.5 mrad, gyro 3 mrad/s, latency 25 ms | settled at "
        f"{_t(pix['settle'])}; masses {pix['jitter'] * 1e3:.1f} mm RMS about their mean (last "
        f"30 s) | settled <= 60 s | "
        f"{'yes' if pix['settle'] is not None and pix['settle'] <= 60 else 'no'} |",
        f"| worst combined (arm +7 %, mass_y -6 %, wire -4 %, platform +8 %; IMU 0.8 mrad, "
        f"2 mrad/s, bias [2, -1] mrad, 15 ms; swing 0.03 / -0.02 rad), 300 s | "
        f"{_t(worst_case['settle'])}; peak q_m {worst_case['qm_peak']:.3f} m | no mass beyond "
        f"0.78 m | {'yes' if worst_case['qm_peak'] <= 0.78 else 'no'} |",
        f"| IMU noise 1 mrad | tilt RMS {noise['tilt_rms'] * 1e3:.3f} mrad, mass RMS about its "
        f"mean {noise['jitter'] * 1e3:.1f} mm (last 30 s) | < 1 mrad, < 1 cm | "
        f"{'yes' if noise['tilt_rms'] < 1e-3 and noise['jitter'] < 0.01 else 'no'} |",
    ]
    bias = [r for r in rows if r["group"] == "bias"]
    slow = max(bias, key=lambda r: np.inf if r["settle"] is None else r["settle"])
    out.append(
        f"| IMU bias +-2 mrad on roll or pitch (4 plants) | "
        f"{sum(r['settle'] is not None and r['settle'] <= 60 for r in bias)} of {len(bias)} "
        f"settled by 60 s; slowest: {slow['case']} ({_t(slow['settle'])}) | settled <= 60 s | "
        f"{'yes' if all(r['settle'] is not None and r['settle'] <= 60 for r in bias) else 'no'} |"
    )
    pay = by["payload +1 kg at 60 s"]
    again = None if pay["settle"] is None else max(0.0, pay["settle"] - 60.0)
    out.append(
        f"| payload +1 kg at the flange at 60 s (demo plant and IMU) | settled again "
        f"{'never' if again is None else f'{again:.1f} s'} later; peak q_m "
        f"{pay['qm_peak']:.3f} m | settled again <= 40 s later | "
        f"{'yes' if again is not None and again <= 40 else 'no'} |"
    )
    # the 0.1 rad swing's own target is under 5 cm by 180 s (benchmarks/large_swings.py)
    for r, lim in ((s5, 150.0), (s10, None)):
        ok = r["qm_peak"] <= 0.78 and (
            lim is None or (r["settle"] is not None and r["settle"] <= lim)
        )
        target = "no end stop" if lim is None else f"<= {lim:.0f} s, no end stop"
        out.append(
            f"| {r['case']} (roll = pitch) | {_t(r['settle'])} by {case_duration(r):.0f} s; "
            f"x_c amplitude falls {r['decay'] * 1e3:.2f} mm/s; peak q_m {r['qm_peak']:.3f} m, "
            f"end stop {'touched' if r['end_stop'] else 'never'} (0.78 m), mass force peak "
            f"{r['force_peak'] * 100:.0f} % of the limit | {target} | {'yes' if ok else 'no'} |"
        )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--law", default="robust")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, help="also write the table and the per-case rows here")
    ap.add_argument(
        "--config", type=Path, help="TOML configuration each case's plant and IMU go into"
    )
    args = ap.parse_args()
    base = tomllib.loads(args.config.read_text(encoding="utf-8")) if args.config else None
    todo = cases()
    rows: list[dict[str, Any]] = []
    started = time.monotonic()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = [pool.submit(run_case, c, args.law, base) for c in todo]
        for n, fut in enumerate(as_completed(futures), 1):
            r = fut.result()
            rows.append(r)
            print(
                f"[{n}/{len(todo)} {time.monotonic() - started:.0f} s] {r['case']}: settle "
                f"{_t(r['settle'])}, tilt {r['tilt'] * 1e3:.3f} mrad, masses "
                f"{r['qm_err'] * 1e3:.1f} mm off the true q_m*, peak |q_m| {r['qm_peak']:.3f} m",
                file=sys.stderr,
                flush=True,
            )
    order = {c.name: i for i, c in enumerate(todo)}
    rows.sort(key=lambda r: order[r["case"]])
    lines = table(rows)
    detail = [
        "",
        "| case | settled at | final tilt [mrad] | final x_c [mm] | masses off true q_m* [mm] "
        "| arm error [mrad] | peak q_m [m] |",
        "|---|---|---|---|---|---|---|",
        *(
            f"| {r['case']} | {_t(r['settle'])} | {r['tilt'] * 1e3:.3f} | {r['xc'] * 1e3:.3f} | "
            f"{r['qm_err'] * 1e3:.1f} | {r['arm_err'] * 1e3:.2f} | {r['qm_peak']:.3f} |"
            for r in rows
        ),
    ]
    print("\n".join(lines + detail))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("\n".join(lines + detail) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
