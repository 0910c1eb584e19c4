"""How long one online identification update takes: the filter step compiled by numba, and plain.

Run: ``.venv/bin/python benchmarks/identification_step.py [--steps N] [--repeats 3] [--json FILE]``.

`controller.identification.OnlineIdentifier.update` with the filter step compiled by numba and
the same function as plain numpy (``compiled=False``), called alternately on the same inputs
(so that the load of this shared machine falls on both alike), in two passes: **excited** (the
masses and the arm moving: L_c and S updated, forgetting on) and **at rest** (the masses still:
L_c and S held, the Joseph form). Each repeat checks that both give the same estimates and
reports p50 and p99 per update. Then what the compiled step's first call costs, in a fresh
process each: the JIT compile with an empty numba cache, and the load from numba's on-disk
cache (both include importing numba). Prints figures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_report import row, spread, write_rows
from numpy.typing import NDArray

from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position, equilibrium_state
from controller.identification import OnlineIdentifier, PendulumModel
from description.params import SystemParams

Vector = NDArray[np.float64]
PAPER_QR = (math.pi / 4, math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0)
PERIOD = 0.005
#: The target of the 200 Hz loop's budget for the identifier [us].
TARGET_P99_US = 50.0

#: A fresh process's first construction (the warm-up call compiles or loads the step) [s].
FIRST_CALL = """
import sys, time
sys.path.insert(0, sys.argv[1])
from identification_step import model
from controller.identification import OnlineIdentifier
m = model()
t0 = time.perf_counter()
assert OnlineIdentifier(m, 0.005).compiled
print(time.perf_counter() - t0)
"""


def model() -> PendulumModel:
    """The default platform's pendulum at the paper's arm pose."""
    dyn = PlatformDynamics(SystemParams())
    qr = np.array(PAPER_QR)
    return PendulumModel.from_dynamics(dyn, equilibrium_state(balancing_mass_position(dyn, qr), qr))


def inputs(n: int, moving: bool, seed: int = 0) -> list[tuple[Vector, ...]]:
    """n updates' arguments: a 1.5 mm CoM swing in IMU noise, the masses and arm moving or not."""
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(n):
        t = k * PERIOD
        swing = 1.5e-4 * np.array([math.sin(t), math.cos(t)])
        phi = swing + rng.normal(0.0, 1e-3, 2)
        phi_dot = 1.5e-4 * np.array([math.cos(t), -math.sin(t)]) + rng.normal(0.0, 2e-3, 2)
        a = 1.0 if moving else 0.0
        e = a * 0.1 * np.array([math.sin(0.5 * t), math.cos(0.3 * t)])
        e_dot = a * np.array([0.05 * math.cos(0.5 * t), -0.03 * math.sin(0.3 * t)])
        e_ddot = a * np.array([-0.025 * math.sin(0.5 * t), -0.009 * math.cos(0.3 * t)])
        w = a * 1e-3 * np.array([math.sin(0.2 * t), 0.0])
        w_dot = a * 2e-4 * np.array([math.cos(0.2 * t), 0.0])
        rows.append((phi, phi_dot, e, e_dot, e_ddot, w, w_dot))
    return rows


def side_by_side(m: PendulumModel, steps: int, moving: bool) -> dict[str, float]:
    """One repeat: the compiled and the plain update alternately, `steps` calls each."""
    fast = OnlineIdentifier(m, PERIOD)
    plain = OnlineIdentifier(m, PERIOD, compiled=False)
    assert fast.compiled, "numba is not importable here"
    pool = inputs(steps, moving)
    t_fast, t_plain = np.empty(steps), np.empty(steps)
    gc.collect()
    clock = time.perf_counter_ns
    for i, args in enumerate(pool):
        t0 = clock()
        fast.update(*args)
        t1 = clock()
        plain.update(*args)
        t2 = clock()
        t_fast[i], t_plain[i] = (t1 - t0) / 1e3, (t2 - t1) / 1e3
    got, want = dataclasses.asdict(fast.estimate()), dataclasses.asdict(plain.estimate())
    worst = max(
        float(np.max(np.abs(np.asarray(got[k], float) - np.asarray(v, float))))
        for k, v in want.items()
    )
    excited = want["excited"] / want["samples"]
    f50, f99 = np.percentile(t_fast, [50, 99])
    p50, p99 = np.percentile(t_plain, [50, 99])
    return {
        "numba_p50_us": float(f50),
        "numba_p99_us": float(f99),
        "plain_p50_us": float(p50),
        "plain_p99_us": float(p99),
        "max_abs_difference": worst,
        "excited_share": excited,
        "load_average_1min": os.getloadavg()[0],
    }


def first_call_s(cache_dir: Path) -> float:
    """A fresh process's first `OnlineIdentifier` construction [s], numba's cache in `cache_dir`."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    here = str(Path(__file__).resolve().parent)
    proc = subprocess.run(
        [sys.executable, "-c", FIRST_CALL, here],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(here).parent,
    )
    return float(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, help="write the table rows for make bench here")
    args = parser.parse_args()
    m = model()
    runs: dict[str, list[dict[str, float]]] = {"excited": [], "at rest": []}
    for name, moving in (("excited", True), ("at rest", False)):
        print(f"identification update, {name}, numba vs plain side by side, {args.steps} calls")
        for k in range(args.repeats):
            r = side_by_side(m, args.steps, moving)
            runs[name].append(r)
            print(
                f"  run {k + 1}: numba p50 {r['numba_p50_us']:6.1f} p99 {r['numba_p99_us']:6.1f}"
                f" us | plain p50 {r['plain_p50_us']:6.1f} p99 {r['plain_p99_us']:6.1f} us"
                f" | max |difference| {r['max_abs_difference']:.1e}"
                f" | excited {r['excited_share']:.0%} | load {r['load_average_1min']:.2f}"
            )
    with tempfile.TemporaryDirectory() as tmp:
        cold = first_call_s(Path(tmp))
        cached = first_call_s(Path(tmp))
    print(f"first construction in a fresh process: {cold:.2f} s compiling, {cached:.2f} s cached")
    rows = []
    for name, rs in runs.items():
        f99 = [r["numba_p99_us"] for r in rs]
        loads = spread([r["load_average_1min"] for r in rs], "{:.2f}")
        rows += [
            row(
                f"identification step p50 / p99 ({name}, numba)",
                f"{spread([r['numba_p50_us'] for r in rs])} / {spread(f99)} us",
                f"p99 <= {TARGET_P99_US:.0f} us",
                max(f99) <= TARGET_P99_US,
                loads,
            ),
            row(
                f"identification step p50 / p99 ({name}, plain numpy)",
                f"{spread([r['plain_p50_us'] for r in rs])} / "
                f"{spread([r['plain_p99_us'] for r in rs])} us "
                f"(max |difference| {max(r['max_abs_difference'] for r in rs):.0e})",
                load=loads,
            ),
        ]
    rows.append(
        row(
            "identification step's first call (numba compile / from its cache)",
            f"{cold:.1f} / {cached:.2f} s",
        )
    )
    write_rows(args.json, rows)


if __name__ == "__main__":
    main()
