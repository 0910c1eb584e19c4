"""The offline closed loop: the MuJoCo plant and the controller in one process, no buses.

The controller reads the plant's exact state each control period and its command is held for
the period (zero-order hold), exactly as the HIL chain does in lockstep but without wire
quantization. Writes ``log.csv`` (the plant's ground truth), ``run.json`` (what was run) and the
paper-style figure.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from hil.analysis import RunMetrics, RunTargets, analyse
from hil.config import Config
from hil.factory import build_controller
from hil.figures import plot_run
from hil.wire_loop import WireModel
from sim_bridge.plant import MujocoPlant, steps_per_period
from sim_bridge.truth_log import StateLogWriter, read_state_log

Vector = NDArray[np.float64]

ProgressFn = Callable[[float, float], None]


@dataclass(frozen=True)
class Scenario:
    """One run: how long, from where, to what.

    Attributes
    ----------
    duration
        Simulated time [s].
    gamma_des
        Yaw target [rad].
    qr_des : (7,)
        Arm targets [rad].
    initial_roll, initial_pitch
        Initial platform tilt [rad]; everything else starts at zero and at rest.
    """

    duration: float
    gamma_des: float
    qr_des: tuple[float, ...]
    initial_roll: float = 0.0
    initial_pitch: float = 0.0

    def initial_state(self) -> Vector:
        q0 = np.zeros(12)
        q0[0] = self.initial_roll
        q0[1] = self.initial_pitch
        return q0


@dataclass(frozen=True)
class SimResult:
    """What `simulate` produced."""

    law: str
    out_dir: Path
    log_path: Path
    figure_path: Path
    targets: RunTargets
    metrics: RunMetrics
    wall_time: float
    controller_saturations: int
    plant_saturations: int


def write_run_info(path: Path, info: dict[str, object]) -> None:
    """Write ``run.json`` (targets and settings of a run) for later plotting."""
    path.write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")


def read_run_targets(path: Path) -> RunTargets | None:
    """Targets from a ``run.json`` beside a log, or None if there is none."""
    if not path.exists():
        return None
    data = json.loads(path.read_text(encoding="utf-8"))
    return RunTargets(
        gamma_des=float(data["gamma_des"]),
        qr_des=np.asarray(data["qr_des"], dtype=float),
        qm_star=np.asarray(data["qm_star"], dtype=float),
    )


def simulate(
    cfg: Config,
    law: str,
    scenario: Scenario,
    out_dir: str | Path,
    progress: ProgressFn | None = None,
    wire: bool = False,
) -> SimResult:
    """Run `law` on `scenario` and write the log, run.json and figure into `out_dir`.

    With `wire` the controller's inputs and outputs pass through the chain's wire encodings
    (`hil.wire_loop.WireModel`), as in a lockstep HIL run.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ctrl = build_controller(cfg, law, np.asarray(scenario.qr_des), scenario.gamma_des)
    tg = ctrl.targets
    plant = MujocoPlant(cfg.plant_model, joint_damping=cfg.plant.joint_damping)
    plant.reset(scenario.initial_state())
    period = cfg.period
    n_sub = steps_per_period(period, plant.timestep)
    n_steps = round(scenario.duration / period)
    log_path = out / "log.csv"
    started = time.monotonic()
    wire_model = WireModel() if wire else None
    applied = np.zeros(10)
    with StateLogWriter(log_path) as log:
        for k in range(n_steps + 1):
            t = k * period
            if wire_model is not None:
                q_in, v_in = wire_model.sense(plant, applied)
            else:
                q_in, v_in = plant.q(), plant.qdot()
            command = ctrl.update(t, period, q_in, v_in)
            u = command.u if wire_model is None else wire_model.actuate(command.u)
            q, v = plant.q(), plant.qdot()
            applied = plant.apply(u)
            log.write(t, q, v, plant.centre_of_mass()[:2], applied)
            if k == n_steps:
                break
            plant.step(n_sub)
            if progress is not None and k % 200 == 0:
                progress(t, scenario.duration)
    if progress is not None:
        progress(scenario.duration, scenario.duration)
    wall = time.monotonic() - started
    targets = RunTargets(gamma_des=tg.gamma_des, qr_des=tg.qr_des, qm_star=tg.qm_star)
    write_run_info(
        out / "run.json",
        {
            "law": law,
            "gains": ctrl.law.gains(),
            "gamma_des": tg.gamma_des,
            "qr_des": tg.qr_des.tolist(),
            "qm_star": tg.qm_star.tolist(),
            "duration": scenario.duration,
            "initial_roll": scenario.initial_roll,
            "initial_pitch": scenario.initial_pitch,
            "rate_hz": cfg.controller.rate_hz,
            "wire": wire,
            "controller_saturations": int(ctrl.saturation_counts.sum()),
            "plant_saturations": plant.saturation.total,
            "rail_guard_steps": ctrl.rail_guard_counts.tolist(),
        },
    )
    state_log = read_state_log(log_path)
    figure = plot_run(state_log, out / f"{law}.png", f"law: {law}", targets)
    return SimResult(
        law=law,
        out_dir=out,
        log_path=log_path,
        figure_path=figure,
        targets=targets,
        metrics=analyse(state_log, targets),
        wall_time=wall,
        controller_saturations=int(ctrl.saturation_counts.sum()),
        plant_saturations=plant.saturation.total,
    )
