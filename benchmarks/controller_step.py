"""How long one controller update takes, side by side with a lean reference of the same law.

Run: ``.venv/bin/python benchmarks/controller_step.py [--steps N] [--repeats 3] [--json FILE]``.

`lean_reference` is the ``proposed`` law with the rail guard and the actuator clamp written as
one straight function on the same pinocchio model and `Data`: the four pinocchio calls the law
needs, the 2 x 2 CoM block, the Schur-complement PFL, no bookkeeping. Each repeat times
`DampingController.update` and the reference alternately on the same states (so that the load
of this shared machine falls on both alike), checks that they give the same u, and reports
p50 and p99 of each and the ratio of the medians. Then the robust law (the default) alone,
`RobustDampingController.update` with time advancing (estimators and integrals move), on the
same states; with ``--per-law`` one pass per law and form. Prints figures only; asserts
nothing.
"""

from __future__ import annotations

import argparse
import gc
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin
from bench_report import WITHOUT_ARM_MODES, row, spread, write_rows
from numpy.typing import NDArray

from controller.damping import DampingController
from controller.laws import LAW_NAMES, ProposedLaw
from hil.config import Config, config_from_mapping
from hil.daemon.factory import build_controller

Vector = NDArray[np.float64]


def lean_reference(ctrl: DampingController) -> Callable[[Vector, Vector], Vector]:
    """The proposed law of `ctrl` (its gains, targets, guard, limits) as one lean function."""
    law = ctrl.law
    assert isinstance(law, ProposedLaw)
    guard = ctrl.rail_guard
    assert guard is not None
    model, data = ctrl.dynamics.model, ctrl.dynamics.model.createData()
    zero = np.zeros(12)
    D, D_c, K_c, D_m, K_m = law.D, law.D_c, law.K_c, law.D_m, law.K_m
    g, tg = ctrl.gains, ctrl.targets
    lim = ctrl.limits
    soft = guard.travel - guard.margin

    def step(q: Vector, v: Vector) -> Vector:
        M = pin.crba(model, data, q)
        nle = pin.nonLinearEffects(model, data, q, v)
        pin.centerOfMass(model, data, q, v, zero)
        xc, xc_dot = data.com[0][:2], data.vcom[0][:2]
        J = pin.jacobianCenterOfMass(model, data, False)
        (j00, j01), (j10, j11) = J[:2, :2].tolist()
        det = j00 * j11 - j01 * j10
        A = np.array([[j11, -j01], [-j10, j00]]) / det
        M_cm = A.T @ (M[:2, 3:5] - M[:2, :2] @ (A @ J[:2, 3:5]))
        qm, vm = q[3:5], v[3:5]
        a = D @ (M_cm.T @ (D_c @ xc_dot + K_c @ xc) - D_m @ vm - K_m @ (qm - tg.qm_star))
        d_up, d_lo = soft - qm, qm + soft
        v_up = np.sign(d_up) * np.sqrt(2.0 * guard.brake * np.abs(d_up))
        v_lo = np.sign(d_lo) * np.sqrt(2.0 * guard.brake * np.abs(d_lo))
        a = np.minimum(np.maximum(a, (-v_lo - vm) / guard.tau), (v_up - vm) / guard.tau)
        ref = np.empty(10)
        ref[0] = -g.D_gamma * v[2] - g.K_gamma * (q[2] - tg.gamma_des)
        ref[1:3] = a
        ref[3:] = -g.D_r * v[5:] - g.K_r * (q[5:] - tg.qr_des)
        w = M[:, 2:] @ ref + nle
        (m00, m01), (m10, m11) = M[:2, :2].tolist()
        w0, w1 = w[:2].tolist()
        det = m00 * m11 - m01 * m10
        a_p = np.array([m01 * w1 - m11 * w0, m10 * w0 - m00 * w1]) / det
        return np.asarray(np.minimum(np.maximum(w[2:] + M[2:, :2] @ a_p, -lim), lim))

    return step


def states(n: int, seed: int = 0) -> list[tuple[Vector, Vector]]:
    """n states around the paper's scenario (tilted, masses and arm moving)."""
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-0.1, 0.1, 12), rng.normal(scale=0.1, size=12)) for _ in range(n)]


def side_by_side(steps: int) -> dict[str, float]:
    """One repeat: update and the lean reference alternately, `steps` calls each."""
    ctrl = build_controller(Config(), law="proposed")
    ref = lean_reference(ctrl)
    pool = states(64)
    t_ctrl, t_ref = np.empty(steps), np.empty(steps)
    worst = 0.0
    for q, v in pool:  # warm-up and the equality check
        u = ctrl.update(0.0, 0.005, q, v).u
        worst = max(worst, float(np.max(np.abs(u - ref(q, v)))))
    gc.collect()
    clock = time.perf_counter_ns
    for i in range(steps):
        q, v = pool[i % len(pool)]
        t0 = clock()
        ctrl.update(i * 0.005, 0.005, q, v)
        t1 = clock()
        ref(q, v)
        t2 = clock()
        t_ctrl[i], t_ref[i] = (t1 - t0) / 1e3, (t2 - t1) / 1e3
    c50, c99 = np.percentile(t_ctrl, [50, 99])
    r50, r99 = np.percentile(t_ref, [50, 99])
    return {
        "update_p50_us": float(c50),
        "update_p99_us": float(c99),
        "reference_p50_us": float(r50),
        "reference_p99_us": float(r99),
        "ratio_p50": float(c50 / r50),
        "max_abs_u_difference_N": worst,
        "load_average_1min": os.getloadavg()[0],
    }


def robust_step(steps: int, config: Config | None = None) -> dict[str, float]:
    """One repeat of the robust law's update alone: p50 and p99 [us]."""
    ctrl = build_controller(config or Config(), law="robust")
    pool = states(64)
    times = np.empty(steps)
    for i, (q, v) in enumerate(pool):  # warm-up
        ctrl.update(i * 0.005, 0.005, q, v)
    gc.collect()
    clock = time.perf_counter_ns
    for i in range(steps):
        q, v = pool[i % len(pool)]
        t0 = clock()
        ctrl.update((i + len(pool)) * 0.005, 0.005, q, v)
        times[i] = (clock() - t0) / 1e3
    p50, p99 = np.percentile(times, [50, 99])
    return {"p50_us": float(p50), "p99_us": float(p99), "load_average_1min": os.getloadavg()[0]}


def per_law(steps: int) -> None:
    """Every law and form, the controller alone."""
    cfg = Config()
    pool = states(64)
    print(f"controller update per law, {steps} calls each (p50 / p99 per call, us)")
    for law in (*LAW_NAMES, "robust"):
        for com_form in (False, True) if law != "robust" else (False,):
            ctrl = build_controller(cfg, law=law)
            ctrl.use_com_form = com_form
            times = np.empty(steps)
            for i in range(steps):
                q, v = pool[i % len(pool)]
                t0 = time.perf_counter_ns()
                ctrl.update(i * 0.005, 0.005, q, v)
                times[i] = (time.perf_counter_ns() - t0) / 1e3
            form = "qbar form" if com_form else "q form   "
            p50, p99 = np.percentile(times, [50, 99])
            print(f"  {law:9s} {form}: {p50:7.1f} / {p99:7.1f} us")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--per-law", action="store_true", help="also time every law and form")
    parser.add_argument("--json", type=Path, help="write the table rows for make bench here")
    args = parser.parse_args()
    print(f"proposed law, update vs lean reference side by side, {args.steps} calls each")
    runs = []
    for k in range(args.repeats):
        r = side_by_side(args.steps)
        runs.append(r)
        print(
            f"  run {k + 1}: update p50 {r['update_p50_us']:6.1f} p99 {r['update_p99_us']:6.1f} us"
            f" | reference p50 {r['reference_p50_us']:6.1f} p99 {r['reference_p99_us']:6.1f} us"
            f" | ratio {r['ratio_p50']:.2f} | |du| {r['max_abs_u_difference_N']:.1e} N"
            f" | load {r['load_average_1min']:.2f}"
        )
    robust: list[dict[str, float]] = []
    lean: list[dict[str, float]] = []
    plain = config_from_mapping(WITHOUT_ARM_MODES)
    for name, results, config in (
        ("the default", robust, None),
        ("without the arm's modes", lean, plain),
    ):
        print(f"robust law ({name}), update alone, {args.steps} calls")
        for k in range(args.repeats):
            r = robust_step(args.steps, config)
            results.append(r)
            print(
                f"  run {k + 1}: update p50 {r['p50_us']:6.1f} p99 {r['p99_us']:6.1f} us"
                f" | load {r['load_average_1min']:.2f}"
            )
    if args.per_law:
        per_law(args.steps)
    p99 = [r["update_p99_us"] for r in runs]
    ratio = [r["ratio_p50"] for r in runs]
    loads = spread([r["load_average_1min"] for r in runs], "{:.2f}")
    write_rows(
        args.json,
        [
            row(
                "controller step p50 (proposed, update)",
                f"{spread([r['update_p50_us'] for r in runs])} us "
                f"(reference {spread([r['reference_p50_us'] for r in runs])} us)",
                load=loads,
            ),
            row(
                "controller step p99",
                f"{spread(p99)} us",
                "<= 100 us",
                max(p99) <= 100.0,
                loads,
            ),
            row(
                "controller step / lean reference, p50",
                spread(ratio, "{:.2f}"),
                "<= 1.3",
                max(ratio) <= 1.3,
                loads,
            ),
            row(
                "controller step p50 / p99 (robust, update)",
                f"{spread([r['p50_us'] for r in robust])} / "
                f"{spread([r['p99_us'] for r in robust])} us",
                load=spread([r["load_average_1min"] for r in robust], "{:.2f}"),
            ),
            row(
                "controller step p50 / p99 (robust without the arm's modes, update)",
                f"{spread([r['p50_us'] for r in lean])} / {spread([r['p99_us'] for r in lean])} us",
                load=spread([r["load_average_1min"] for r in lean], "{:.2f}"),
            ),
        ],
    )


if __name__ == "__main__":
    main()
