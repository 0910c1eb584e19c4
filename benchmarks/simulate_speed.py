"""Speed of the offline closed loop against raw MuJoCo stepping the same model.

Run: ``.venv/bin/python benchmarks/simulate_speed.py [--duration 20] [--repeats 3] [--cli]
[--clock cpu|wall]``.

Each repeat runs, one after the other on the same machine: ``mujoco.mj_step`` on a fresh plant
of the model and integrator the loop uses, for the same number of periods and physics steps, no
controller, from the scenario's initial state with zero commands (raw, the baseline the speed
targets are ratios to); then `hil.desk.simulate.run_closed_loop` (the loop of ``hil simulate`` and
``hil campaign``: controller, IMU model, logging into its preallocated array) on the paper's
scenario with the ``proposed`` law and with ``robust`` (the default); one campaign run ("campaign":
`hil.desk.campaign_run.run_one`'s loop, run 0 of seed 0 within the default bounds, so with a noisy,
biased, delayed IMU model, the default law; its ratio is to raw stepping of its own drawn plant,
"raw campaign", in the same repeat); with ``--cli`` also ``hil simulate`` end to end (a
process: start-up, the loop, log.csv, run.json and the figure; and the default law with
``--no-figure``). Reports each as a real-time factor and its ratio to the raw stepping of the
same repeat; the table's figure is the ratio of each side's best repeat (the run least
disturbed by the rest of the machine, as ``timeit`` takes the fastest), with the per-repeat
ratios beside it. Times are the timing thread's CPU time by default (``--clock cpu``,
``time.thread_time``; the process's would add the spinning of BLAS worker threads after
scipy's Riccati solve, which made a raw run that followed it look 40 % slower; for ``--cli``
the child's): on this shared machine another process's load stretches the wall clock of both
sides by different amounts, not the CPU time each takes; ``--clock wall`` times by the wall
clock. Before the first repeat the raw stepping runs once and each loop for a tenth of a
second, untimed, so that one-off costs of a process (the first import of scipy's Riccati
solver by the robust law's Kalman gain, 0.2 s, a fifth of a 20 s run) fall outside the
repeats; the ``--cli`` rows, a process each, include them. The MuJoCo step's cost depends on
the trajectory (joint limits and brakes add constraints), so each loop's commands
are also replayed open loop through bare mj_step ("replay"): the physics of that very run
without the controller, the loop's share beside it. Prints figures only.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mujoco
from bench_report import WITHOUT_ARM_MODES, row, spread, write_rows

from description.state_log import U_COLUMNS
from hil.config import Config, config_from_mapping
from hil.desk.campaign_bounds import CampaignBounds, draw_plant, run_config
from hil.desk.simulate import Scenario, run_closed_loop
from sim_bridge.plant import MujocoPlant, steps_per_period

#: The paper's law (the speed targets' reference) and the default one.
LAWS = ("proposed", "robust")
#: The robust law without the arm's modes (`bench_report.WITHOUT_ARM_MODES`).
PLAIN = "robust without the arm's modes"
#: One run of ``hil campaign``: seed and index of its draw within the default bounds.
CAMPAIGN_SEED, CAMPAIGN_INDEX = 0, 0
#: The clocks a real-time factor can be taken on [s].
CLOCKS = {"cpu": time.thread_time, "wall": time.perf_counter}
#: The one in use (`main` sets it from --clock).
clock = time.thread_time


def children_cpu() -> float:
    """CPU time of the finished child processes so far [s] (user and system)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def scenario_of(cfg: Config, duration: float) -> Scenario:
    return Scenario(
        duration=duration,
        gamma_des=cfg.controller.gamma_des,
        qr_des=tuple(cfg.controller.qr_des),
        initial_roll=0.05,
    )


def raw_speed(cfg: Config, scenario: Scenario) -> float:
    """Real-time factor of bare mj_step on the loop's plant, model and integrator."""
    plant = MujocoPlant(cfg.plant_model, joint_damping=cfg.plant.joint_damping)
    plant.reset(scenario.initial_state())
    n_sub = steps_per_period(cfg.period, plant.timestep)
    n_periods = round(scenario.duration / cfg.period)
    t0 = clock()
    for _ in range(n_periods):
        mujoco.mj_step(plant.model, plant.data, nstep=n_sub)
    return scenario.duration / (clock() - t0)


def campaign_config(cfg: Config) -> Config:
    """The config of one campaign run: its drawn plant and IMU errors (`hil.desk.campaign_run`)."""
    drawn = run_config(cfg, draw_plant(CampaignBounds(), CAMPAIGN_SEED, CAMPAIGN_INDEX))
    p = drawn.plant
    assert p.imu_noise_rad > 0 and p.imu_rate_noise_rad_s > 0, "the run should have IMU noise"
    return drawn


def loop_speed(cfg: Config, law: str, scenario: Scenario) -> tuple[float, float]:
    """Real-time factors of the closed loop and of bare mj_step replaying its commands."""
    t0 = clock()
    run = run_closed_loop(cfg, law, scenario)
    loop = scenario.duration / (clock() - t0)
    commands = run.log.stack(U_COLUMNS)
    plant = MujocoPlant(cfg.plant_model, joint_damping=cfg.plant.joint_damping)
    plant.reset(scenario.initial_state())
    model, data = plant.model, plant.data
    n_sub = steps_per_period(cfg.period, plant.timestep)
    t0 = clock()
    for u in commands[:-1]:
        data.ctrl[:] = u  # the actuators are in the paper's order (MujocoPlant.apply)
        mujoco.mj_step(model, data, nstep=n_sub)
    return loop, scenario.duration / (clock() - t0)


def cli_speed(law: str, duration: float, figure: bool = True) -> float:
    """Real-time factor of ``hil simulate`` as a user runs it (process start to exit)."""
    hil = Path(sys.executable).with_name("hil")
    with tempfile.TemporaryDirectory() as out:
        cmd = [str(hil), "simulate", "--law", law, "--duration", f"{duration:g}"]
        if not figure:
            cmd.append("--no-figure")
        child = children_cpu if clock is time.thread_time else clock
        t0 = child()
        subprocess.run(
            [*cmd, "--initial-roll", "0.05", "--out", out],
            check=True,
            capture_output=True,
            timeout=600,
        )
        return duration / (child() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cli", action="store_true", help="also time hil simulate end to end")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="cpu", help="what to time")
    parser.add_argument("--json", type=Path, help="write the table rows for make bench here")
    args = parser.parse_args()
    global clock
    clock = CLOCKS[args.clock]
    cfg = Config()
    plain = config_from_mapping(WITHOUT_ARM_MODES)
    scenario = scenario_of(cfg, args.duration)
    campaign_cfg = campaign_config(cfg)
    cli = [*(f"cli {law}" for law in LAWS), f"cli {cfg.controller.law} --no-figure"]
    kinds = [*LAWS, PLAIN, "campaign", *(cli if args.cli else [])]
    print(
        f"closed loop vs raw MuJoCo, {args.duration:g} s simulated "
        f"(real-time factors on {args.clock} time)"
    )
    warm_up = scenario_of(cfg, 0.1)
    raw_speed(cfg, scenario)  # the first raw run of a process pays its warm-up: not counted
    raw_speed(campaign_cfg, warm_up)
    for law in LAWS:
        run_closed_loop(cfg, law, warm_up)
    run_closed_loop(campaign_cfg, campaign_cfg.controller.law, warm_up)
    ratios: dict[str, list[float]] = {k: [] for k in kinds}
    speeds: dict[str, list[float]] = {k: [] for k in ["raw", "raw campaign", *kinds]}
    loads = []
    for k in range(args.repeats):
        raw = raw_speed(cfg, scenario)
        raw_campaign = raw_speed(campaign_cfg, scenario)
        speeds["raw"].append(raw)
        speeds["raw campaign"].append(raw_campaign)
        parts = [f"raw MuJoCo {raw:5.1f}x", f"raw campaign {raw_campaign:5.1f}x"]
        for kind in kinds:
            base = raw
            if kind.startswith("cli "):
                law, *flags = kind[4:].split()
                x = cli_speed(law, args.duration, figure="--no-figure" not in flags)
                parts.append(f"{kind} {x:5.1f}x ({x / raw:.2f})")
            elif kind == PLAIN:
                x, replay = loop_speed(plain, "robust", scenario)
                parts.append(f"{kind} {x:5.1f}x ({x / raw:.2f}; replay {replay:5.1f}x)")
            elif kind == "campaign":
                base = raw_campaign
                x, replay = loop_speed(campaign_cfg, campaign_cfg.controller.law, scenario)
                parts.append(f"{kind} {x:5.1f}x ({x / base:.2f}; replay {replay:5.1f}x)")
            else:
                x, replay = loop_speed(cfg, kind, scenario)
                parts.append(f"{kind} {x:5.1f}x ({x / raw:.2f}; replay {replay:5.1f}x)")
            speeds[kind].append(x)
            ratios[kind].append(x / base)
        loads.append(os.getloadavg()[0])
        print(f"  run {k + 1}: " + ", ".join(parts) + f" | load {loads[-1]:.2f}")
    rows = []
    for kind in kinds:
        what = f"hil simulate end to end ({kind[4:]})" if kind.startswith("cli ") else kind
        baseline = "raw"
        if kind == "campaign":
            what = f"one hil campaign run ({cfg.controller.law}, IMU model)"
            baseline = "raw campaign"
        # Each side's best repeat (timeit's rule: the fastest run is the one least disturbed by
        # the rest of the machine), and the per-repeat ratios beside it.
        best = max(speeds[kind]) / max(speeds[baseline])
        rows.append(
            row(
                f"offline closed loop, {what} / raw MuJoCo, speed (best of each; per repeat)",
                f"{best:.2f}; {spread(ratios[kind], '{:.2f}')} ({spread(speeds[kind])}x vs "
                f"{spread(speeds[baseline])}x real time, {args.clock} time)",
                ">= 0.5",
                best >= 0.5,
                spread(loads, "{:.2f}"),
            )
        )
    write_rows(args.json, rows)


if __name__ == "__main__":
    main()
