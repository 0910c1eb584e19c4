"""Speed of the offline closed loop against raw MuJoCo stepping the same model.

Run: ``.venv/bin/python benchmarks/simulate_speed.py [--duration 20] [--repeats 3]``.

Each repeat runs, one after the other on the same machine: `hil.simulate.run_closed_loop`
(the loop of ``hil simulate`` and ``hil campaign``: controller, IMU model, logging into its
preallocated array) on the paper's scenario with the ``proposed`` law, then ``mujoco.mj_step`` on a
fresh plant of the same model and integrator for the same number of periods and physics steps,
no controller. Reports both as real-time factors and their ratio. Prints figures only.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import mujoco
from bench_report import row, spread, write_rows

from hil.config import Config
from hil.simulate import Scenario, run_closed_loop
from sim_bridge.plant import MujocoPlant, steps_per_period

#: The paper's law (the one issue 10 measured).
LAW = "proposed"


def one_repeat(cfg: Config, duration: float) -> tuple[float, float, float]:
    """(closed loop, raw MuJoCo) real-time factors and the 1-min load average."""
    scenario = Scenario(
        duration=duration,
        gamma_des=cfg.controller.gamma_des,
        qr_des=tuple(cfg.controller.qr_des),
        initial_roll=0.05,
    )
    t0 = time.perf_counter()
    run_closed_loop(cfg, LAW, scenario)
    loop_wall = time.perf_counter() - t0
    plant = MujocoPlant(cfg.plant_model, joint_damping=cfg.plant.joint_damping)
    plant.reset(scenario.initial_state())
    n_sub = steps_per_period(cfg.period, plant.timestep)
    n_periods = round(duration / cfg.period)
    t0 = time.perf_counter()
    for _ in range(n_periods):
        mujoco.mj_step(plant.model, plant.data, nstep=n_sub)
    raw_wall = time.perf_counter() - t0
    return duration / loop_wall, duration / raw_wall, os.getloadavg()[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, help="write the table rows for make bench here")
    args = parser.parse_args()
    cfg = Config()
    print(f"closed loop vs raw MuJoCo, {args.duration:g} s simulated, law {LAW}")
    runs, loads = [], []
    for k in range(args.repeats):
        loop, raw, load = one_repeat(cfg, args.duration)
        runs.append((loop, raw))
        loads.append(load)
        print(
            f"  run {k + 1}: closed loop {loop:5.1f}x real time, raw MuJoCo {raw:5.1f}x, "
            f"ratio {loop / raw:.2f} | load {load:.2f}"
        )
    ratios = [a / b for a, b in runs]
    write_rows(
        args.json,
        [
            row(
                "offline closed loop (proposed) / raw MuJoCo, speed",
                f"{spread(ratios, '{:.2f}')} ({spread([a for a, _ in runs])}x vs "
                f"{spread([b for _, b in runs])}x real time)",
                ">= 0.5",
                min(ratios) >= 0.5,
                spread(loads, "{:.2f}"),
            )
        ],
    )


if __name__ == "__main__":
    main()
