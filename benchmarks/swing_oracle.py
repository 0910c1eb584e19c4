"""The swing yardstick: how fast a full-state bang-bang oracle shrinks a large swing, and the law.

The oracle drives the same MuJoCo plant (`sim_bridge.plant.MujocoPlant`) straight from the
simulator's full state, with the plant's own mass matrix and bias forces (an exact collocated
PFL: no model error, no IMU, no estimator). Its masses run the whole stroke, +-``stroke`` m at
up to ``accel`` m/s^2 (time-optimal: full acceleration, then full braking), switched on the
sign of ``(Mbar_cm^T x_c_dot)_i`` taken ``lead`` seconds ahead on the harmonic swing: the
phase in which ``dE/dt = -x_c_dot^T Mbar_ca y_ddot`` takes energy out of the swing (``Mbar_ca``
the CoM rows of the inertia in the CoM coordinates, from MuJoCo's mass matrix and CoM
Jacobian). With ``--arm`` arm joints 2 and 4 do the same between their limits (less a margin)
at up to ``--arm-accel`` rad/s^2, the other joints and yaw held at their targets.

The default law (``controller.law = robust`` with the config's defaults) runs the same start
through `hil.desk.simulate.run_closed_loop`, twice: with its arm-assisted mode off
(``arm_swing.enabled = false``, the masses alone) and on (the default). Every run is measured
the same way on the plant's truth:
the CoM swing amplitude per world axis ``A = hypot(x_c, x_c_dot / omega)`` (``x_c_dot`` the
log's derivative, ``omega = sqrt(g / L_c)``, L_c the CoM's depth under the pivot), averaged
over each swing period, and its decay [mm/s] is the least-squares slope of that envelope over
the periods from ``--from`` s on while it is above ``--floor`` m. The table gives each run's
decay per axis, as a share of the masses-only oracle's and of the masses + arm oracle's.

    .venv/bin/python benchmarks/swing_oracle.py [--amplitudes 0.05 0.1] [--duration 90]
        [--png out/swing-oracle.png] [--json FILE]

About 2 minutes on the project's 2-core machine for both amplitudes (eight runs of 90 s).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from description.names import ACTUATED, NQ, PHI, QM, QR, YAW
from description.params import SystemParams
from hil.config import config_from_mapping
from hil.desk.simulate import Scenario, run_closed_loop
from sim_bridge.plant import MujocoPlant, steps_per_period

Vector = NDArray[np.float64]

PAPER_QR = (math.pi / 4, math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0)
#: Arm joints the oracle moves with ``--arm`` (0-based: joints 2 and 4).
ARM_JOINTS = (1, 3)
PERIOD = 0.005  # the control period of the default configuration [s]


@dataclass
class Trace:
    """One run on the plant's truth."""

    name: str
    t: Vector
    xc: Vector  # (N, 2) world x, y of the CoM [m]
    qm_peak: float = 0.0  # largest |q_m| [m]
    force_peak: float = 0.0  # largest |mass force| [N]
    q_peak: dict[int, float] = field(default_factory=dict)  # joint (1-based) -> largest |q| [rad]
    torque_peak: dict[int, float] = field(default_factory=dict)  # joint -> largest |tau| [N m]
    wall: float = 0.0


def swing_omega(params: SystemParams, plant: MujocoPlant) -> float:
    """The swing's angular frequency ``sqrt(g / L_c)`` at the plant's state now [rad/s]."""
    return math.sqrt(params.gravity / abs(float(plant.centre_of_mass()[2])))


def envelope(t: Vector, xc: Vector, omega: float) -> tuple[Vector, Vector]:
    """Per-period mean of ``hypot(x_c, x_c_dot / omega)``: times (K,) [s], amplitudes (K, 2) [m]."""
    v = np.gradient(xc, t, axis=0)
    amp = np.hypot(xc, v / omega)
    period = 2.0 * math.pi / omega
    edges = np.arange(t[0], t[-1] - period + 1e-9, period)
    tm = np.array([e + period / 2 for e in edges])
    am = np.array([amp[(t >= e) & (t < e + period)].mean(axis=0) for e in edges])
    return tm, am.reshape(-1, 2)


def decay_rate(t: Vector, xc: Vector, omega: float, start: float, floor: float) -> Vector:
    """The envelope's fall per axis (2,) [m/s]: least-squares slope (negated) over the periods
    from `start` [s] on while the envelope stays above `floor` [m]; NaN with under 3 periods."""
    tm, am = envelope(t, xc, omega)
    out = np.full(2, np.nan)
    for k in range(2):
        keep = tm >= start
        below = np.nonzero(keep & (am[:, k] < floor))[0]
        if below.size:
            keep &= np.arange(tm.size) < below[0]
        if keep.sum() >= 3:
            out[k] = -np.polyfit(tm[keep], am[keep, k], 1)[0]
    return out


def _bang(e: float, e_dot: float, target: float, accel: float, gain: float) -> float:
    """Time-optimal approach of `target` at up to `accel`: full push, then braking planned at
    80 % of it (the margin keeps the overshoot off the end stops), and near the target a
    critically damped linear zone of `gain` [1/s^2] (no chatter)."""
    gap = target - e - e_dot * abs(e_dot) / (1.6 * accel)
    return min(max(gain * gap - 2.0 * math.sqrt(gain) * e_dot, -accel), accel)


def run_oracle(
    roll: float,
    pitch: float,
    duration: float,
    *,
    arm: bool,
    stroke: float = 0.74,
    accel: float = 20.0,
    lead: float = 0.25,
    arm_accel: float = 15.0,
    arm_margin: float = 0.05,
    arm_stroke: float = 1.6,
    arm_lead: float = 0.45,
    params: SystemParams | None = None,
) -> Trace:
    """The bang-bang oracle (module docstring) from roll, pitch [rad] for `duration` [s]."""
    p = params or SystemParams()
    plant = MujocoPlant(p)
    q0 = np.zeros(NQ)
    q0[0], q0[1] = roll, pitch
    q0[QR] = PAPER_QR
    plant.reset(q0)
    m, d = plant.model, plant.data
    n_sub = steps_per_period(PERIOD, plant.timestep)
    n = round(duration / PERIOD)
    omega = swing_omega(p, plant)
    limits = plant.actuator_limits()
    jac = np.zeros((3, m.nv))
    qr_target = np.asarray(PAPER_QR)
    joint_lim = np.asarray(p.arm_joint_limits)
    lo = np.maximum(qr_target - arm_stroke, -joint_lim + arm_margin)
    hi = np.minimum(qr_target + arm_stroke, joint_lim - arm_margin)
    t_out = np.empty(n + 1)
    xc_out = np.empty((n + 1, 2))
    trace = Trace("oracle, masses + joints 2, 4" if arm else "oracle, masses", t_out, xc_out)
    u_peak = np.zeros(10)
    q_peak = np.zeros(7)
    started = time.monotonic()
    c, s = math.cos(omega * lead), math.sin(omega * lead)
    ca, sa = math.cos(omega * arm_lead), math.sin(omega * arm_lead)
    for k in range(n + 1):
        q, v = plant.q(), plant.qdot()
        t_out[k] = plant.time
        xc_out[k] = d.subtree_com[0, :2]
        M = plant.mass_matrix()
        h = plant.bias_forces()
        mujoco.mj_jacSubtreeCom(m, d, jac, 0)
        Jc = jac[:2]  # MuJoCo's order is the paper's (the plant checks it)
        x_c, v_c = d.subtree_com[0, :2].copy(), Jc @ v
        v_lead = v_c * c - omega * x_c * s  # the harmonic swing's velocity `lead` s ahead
        A = np.linalg.inv(Jc[:, PHI])
        Mbar = A.T @ (M[PHI, :] - M[PHI, PHI] @ A @ Jc)  # CoM rows of Mbar (2, 12)
        drive = Mbar.T @ v_lead  # y_ddot along this takes energy out of the swing
        drive_arm = Mbar.T @ (v_c * ca - omega * x_c * sa)  # the arm's slower switch
        y_ddot = np.zeros(NQ)
        y_ddot[YAW] = -2.0 * v[YAW] - 1.0 * q[YAW]
        for i in range(2):  # masses: the far end on the side opposite the drive's sign
            j = QM.start + i
            y_ddot[j] = _bang(q[j], v[j], -stroke * math.copysign(1.0, drive[j]), accel, 400.0)
        for i in range(7):
            j = QR.start + i
            if arm and i in ARM_JOINTS:
                target = lo[i] if drive_arm[j] > 0 else hi[i]
                y_ddot[j] = _bang(q[j], v[j], target, arm_accel, 100.0)
            else:
                y_ddot[j] = -10.0 * v[j] - 25.0 * (q[j] - qr_target[i])
        # exact collocated PFL: M_pp a_p + M_pa y + h_p = 0, u = M_ap a_p + M_aa y + h_a
        a_p = -np.linalg.solve(M[PHI, PHI], M[PHI, ACTUATED] @ y_ddot[ACTUATED] + h[PHI])
        u = M[ACTUATED, PHI] @ a_p + M[ACTUATED, ACTUATED] @ y_ddot[ACTUATED] + h[ACTUATED]
        applied = plant.apply(u)
        np.maximum(u_peak, np.abs(applied), out=u_peak)
        np.maximum(q_peak, np.abs(q[QR]), out=q_peak)
        trace.qm_peak = max(trace.qm_peak, float(np.max(np.abs(q[QM]))))
        if k < n:
            plant.step(n_sub)
    trace.force_peak = float(np.max(u_peak[1:3]))
    trace.q_peak = {i + 1: float(q_peak[i]) for i in range(7)}
    trace.torque_peak = {i + 1: float(u_peak[3 + i]) for i in range(7)}
    trace.wall = time.monotonic() - started
    assert np.all(limits > 0)
    return trace


def _merge(into: dict[str, Any], extra: dict[str, Any]) -> None:
    """Merge the nested tables of `extra` into `into`."""
    for key, value in extra.items():
        if isinstance(value, dict):
            _merge(into.setdefault(key, {}), value)
        else:
            into[key] = value


def run_law(
    roll: float, pitch: float, duration: float, overrides: dict[str, Any], arm: bool = True
) -> Trace:
    """The default law through `run_closed_loop`, config `overrides` merged in; without `arm`
    its arm-assisted mode is off (``arm_swing.enabled = false``): the masses alone."""
    data: dict[str, Any] = {"controller": {"law": "robust"}}
    if not arm:
        data["arm_swing"] = {"enabled": False}
    _merge(data, overrides)
    cfg = config_from_mapping(data)
    started = time.monotonic()
    run = run_closed_loop(cfg, "robust", Scenario(duration, 0.0, PAPER_QR, roll, pitch))
    log = run.log
    name = "default law (masses + arm)" if arm else "default law, masses alone"
    trace = Trace(name, log.t, log.stack(["xc", "yc"]))
    qm = log.stack(["qm_x", "qm_y"])
    trace.qm_peak = float(np.max(np.abs(qm)))
    trace.force_peak = float(np.max(np.abs(log.stack(["u_mx", "u_my"]))))
    for i in range(7):
        trace.q_peak[i + 1] = float(np.max(np.abs(log[f"q{i + 1}"])))
        trace.torque_peak[i + 1] = float(np.max(np.abs(log[f"u{i + 1}"])))
    trace.wall = time.monotonic() - started
    return trace


def _plot(results: list[dict[str, Any]], traces: dict[float, list[Trace]], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    amps = sorted(traces)
    fig = Figure(figsize=(11, 3.6 * len(amps)))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(amps), 2, squeeze=False, sharex=True)
    omega = results[0]["omega"]
    for r, a in enumerate(amps):
        for tr in traces[a]:
            tm, am = envelope(tr.t, tr.xc, omega)
            for k, axis in enumerate("xy"):
                axes[r, k].plot(tm, am[:, k] * 1e3, label=tr.name)
                axes[r, k].set_title(f"{a:g} rad roll = pitch: CoM swing amplitude, {axis}")
                axes[r, k].set_ylabel("amplitude [mm]")
                axes[r, k].grid(True, alpha=0.3)
        axes[r, 0].legend(fontsize=8)
    for k in range(2):
        axes[-1, k].set_xlabel("t [s]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--amplitudes",
        type=float,
        nargs="+",
        default=[0.05, 0.1],
        help="initial roll = pitch of each case [rad]",
    )
    ap.add_argument("--duration", type=float, default=90.0, help="simulated time per run [s]")
    ap.add_argument(
        "--from",
        dest="start",
        type=float,
        default=5.0,
        help="the decay is fitted from this time on [s]",
    )
    ap.add_argument(
        "--floor", type=float, default=0.08, help="... while the envelope is above this [m]"
    )
    ap.add_argument(
        "--lead",
        type=float,
        default=0.25,
        help="the oracle switches on the swing's velocity this far ahead [s]",
    )
    ap.add_argument("--no-arm", action="store_true", help="skip the masses + arm oracle")
    ap.add_argument("--no-law", action="store_true", help="skip the default law's runs")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="TABLE.KEY=VALUE",
        help="a config override for the law, e.g. gains.robust.swing_omega=10",
    )
    ap.add_argument(
        "--png",
        type=Path,
        default=Path("out/swing-oracle.png"),
        help="the amplitude envelopes' figure",
    )
    ap.add_argument("--json", type=Path, help="also write the rows here")
    args = ap.parse_args(argv)
    overrides: dict[str, Any] = {}
    for item in args.set:
        key, _, value = item.partition("=")
        *tables, name = key.split(".")
        node = overrides
        for tname in tables:
            node = node.setdefault(tname, {})
        node[name] = float(value)
    started = time.monotonic()
    results: list[dict[str, Any]] = []
    traces: dict[float, list[Trace]] = {}
    p = SystemParams()
    probe = MujocoPlant(p)
    probe.reset(np.concatenate([np.zeros(5), PAPER_QR]))
    omega = swing_omega(p, probe)

    def say(msg: str) -> None:
        print(f"[{time.monotonic() - started:5.0f} s] {msg}", file=sys.stderr, flush=True)

    for a in args.amplitudes:
        runs: list[Trace] = []
        say(f"{a:g} rad: oracle, masses")
        runs.append(run_oracle(a, a, args.duration, arm=False, lead=args.lead))
        if not args.no_arm:
            say(f"{a:g} rad: oracle, masses + joints 2, 4")
            runs.append(run_oracle(a, a, args.duration, arm=True, lead=args.lead))
        if not args.no_law:
            say(f"{a:g} rad: the default law, masses alone")
            runs.append(run_law(a, a, args.duration, overrides, arm=False))
            say(f"{a:g} rad: the default law (masses + arm)")
            runs.append(run_law(a, a, args.duration, overrides))
        traces[a] = runs
        ref = decay_rate(runs[0].t, runs[0].xc, omega, args.start, args.floor)
        ref_arm = (
            decay_rate(runs[1].t, runs[1].xc, omega, args.start, args.floor)
            if not args.no_arm
            else np.full(2, np.nan)
        )
        for tr in runs:
            rate = decay_rate(tr.t, tr.xc, omega, args.start, args.floor)
            _, am = envelope(tr.t, tr.xc, omega)
            results.append(
                {
                    "amplitude": a,
                    "run": tr.name,
                    "decay_mm_s": (rate * 1e3).tolist(),
                    "ratio": (rate / ref).tolist(),
                    "ratio_arm": (rate / ref_arm).tolist(),
                    "final_mm": (am[-1] * 1e3).tolist(),
                    "qm_peak": tr.qm_peak,
                    "force_peak": tr.force_peak,
                    "q_peak": tr.q_peak,
                    "torque_peak": tr.torque_peak,
                    "omega": omega,
                    "wall_s": tr.wall,
                }
            )
            say(
                f"  {tr.name}: {rate[0] * 1e3:.2f} / {rate[1] * 1e3:.2f} mm/s "
                f"({tr.wall:.0f} s of wall time)"
            )
    lines = [
        f"Swing yardstick: CoM amplitude decay per axis, fitted from {args.start:g} s while "
        f"above {args.floor * 1e3:.0f} mm; {args.duration:g} s runs",
        "",
        "| swing (roll = pitch) | run | decay x, y [mm/s] | share of the masses' oracle | "
        "share of the masses + arm oracle | amplitude at the end x, y [mm] | peak q_m [m] | "
        "peak mass force [N] | peak q2, q4 [rad] | peak tau2, tau4 [N m] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        dx, dy = r["decay_mm_s"]
        rx, ry = r["ratio"]
        ax, ay = r["ratio_arm"]
        fx, fy = r["final_mm"]
        lines.append(
            f"| {r['amplitude']:g} rad | {r['run']} | {dx:.2f}, {dy:.2f} | "
            f"{rx * 100:.0f} %, {ry * 100:.0f} % | {ax * 100:.0f} %, {ay * 100:.0f} % | "
            f"{fx:.0f}, {fy:.0f} | {r['qm_peak']:.3f} | "
            f"{r['force_peak']:.0f} | {r['q_peak'][2]:.2f}, {r['q_peak'][4]:.2f} | "
            f"{r['torque_peak'][2]:.0f}, {r['torque_peak'][4]:.0f} |"
        )
    print("\n".join(lines))
    _plot(results, traces, args.png)
    say(f"figure: {args.png}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
