"""Helpers of the fault tests: run the chain with a fault script, read what the plant logged."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position
from description.state_log import RunTargets, StateLog, read_state_log
from hil.config import load_config
from hil.daemon.factory import build_controller
from hil.desk.analysis import analyse
from hil.desk.chain import Bench, hil_command
from hil.desk.demo import DEMO_IMU, DEMO_PLANT
from sim_bridge.faults import FaultEvent, script_toml

QM_COLS = ("qm_x", "qm_y")
ARM_COLS = tuple(f"q{i}" for i in range(1, 8))


@dataclass(frozen=True)
class Chain:
    """A finished chain run: the plant's ground truth and both logs."""

    log: StateLog
    plant_log: str
    daemon_log: str


#: The law the fault tests run: the service's default (``HIL_FAULT_LAW=proposed`` re-measures
#: them with the paper's law).
LAW = os.environ.get("HIL_FAULT_LAW", "robust")
#: The plant they run against: the demo's, which is not the controller's model, with its noisy,
#: biased IMU (`hil.desk.demo.DEMO_PLANT`, `DEMO_IMU`); ``HIL_FAULT_PLANT=model`` runs the model.
IMPERFECT = os.environ.get("HIL_FAULT_PLANT", "demo") != "model"


def _toml(value: object) -> str:
    return repr(list(value)) if isinstance(value, (list, tuple)) else repr(value)


def pin_law(cfg: Path) -> Path:
    """Make the bench config `cfg` a fault bench: ``controller.law`` = `LAW` (whatever the
    default is) and, with `IMPERFECT`, the demo's plant (``[model.plant]``) and IMU errors
    (``[plant]``)."""
    text = cfg.read_text()
    assert "[controller]\n" in text and "[plant]\n" in text
    text = re.sub(r'(?m)^law = "[^"]*"\n', "", text)
    text = text.replace("[controller]\n", f'[controller]\nlaw = "{LAW}"\n', 1)
    if IMPERFECT:
        imu = "".join(f"{k} = {_toml(v)}\n" for k, v in DEMO_IMU.items())
        text = text.replace("[plant]\n", "[plant]\n" + imu, 1)
        text += "\n[model.plant]\n" + "".join(f"{k} = {_toml(v)}\n" for k, v in DEMO_PLANT.items())
    cfg.write_text(text)
    return cfg


def run_faulty_chain(
    cfg: Path, out: Path, duration: float, events: tuple[FaultEvent, ...], wall_limit: float
) -> Chain:
    """Plant (with the script) and daemon for `duration` simulated seconds; both exit 0."""
    script = out / "faults.toml"
    out.mkdir(parents=True, exist_ok=True)
    script.write_text(script_toml(events))
    with Bench(out, private_netns=True) as bench:
        argv = ["--config", str(cfg), "--duration", str(duration), "--out", str(out)]
        bench.start("plant", hil_command("plant", *argv, "--faults", str(script)))
        bench.start("daemon", hil_command("run", "--config", str(cfg)))
        rc = bench.wait("plant", timeout=wall_limit)
        assert rc == 0, bench.processes["plant"].log_text()[-3000:]
        assert bench.terminate("daemon") == 0, bench.processes["daemon"].log_text()[-3000:]
    return Chain(
        read_state_log(out / "plant_log.csv"),
        (out / "plant.log").read_text(),
        (out / "daemon.log").read_text(),
    )


def window(log: StateLog, t0: float, t1: float) -> np.ndarray:
    """Boolean mask of the rows with t0 <= t <= t1."""
    return (log.t >= t0 - 1e-9) & (log.t <= t1 + 1e-9)


def motion(log: StateLog, t0: float, t1: float) -> tuple[float, float]:
    """Largest arm joint [rad] and mass [m] excursion over [t0, t1] from their value at t0."""
    m = window(log, t0, t1)
    i0 = int(np.flatnonzero(m)[0])
    arm = log.stack(ARM_COLS)
    qm = log.stack(QM_COLS)
    return (
        float(np.max(np.abs(arm[m] - arm[i0]))),
        float(np.max(np.abs(qm[m] - qm[i0]))),
    )


def transitions(daemon_log: str) -> list[tuple[str, str, str, float]]:
    """(old, new, reason, t) of every state change the daemon logged with its time."""
    out = []
    for m in re.finditer(r"state (\S+) -> (\S+): (.*?) at t = ([0-9.]+) s", daemon_log):
        out.append((m.group(1), m.group(2), m.group(3), float(m.group(4))))
    return out


def true_targets(cfg: Path) -> RunTargets:
    """The targets of the run judged on the plant's truth: yaw and arm as the controller's, the
    masses at the plant's own balancing point (where a level platform has them; on an
    imperfect plant not the model's q_m*)."""
    c = load_config(cfg)
    tg = build_controller(c).targets
    qm = balancing_mass_position(PlatformDynamics(c.plant_model), tg.qr_des, tg.gamma_des)
    return RunTargets(tg.gamma_des, tg.qr_des, np.asarray(qm))


def converged(cfg: Path, log: StateLog, window_s: float = 10.0) -> dict[str, float]:
    """The convergence figures of the last `window_s` of the run (hil.desk.analysis), against the
    plant's true balancing point (`true_targets`)."""
    m = analyse(log, true_targets(cfg), window=window_s)
    return {
        "xc_max": m.xc_max,
        "phi_max": m.phi_max,
        "qm_err_max": m.qm_err_max,
        "qr_err_max": m.qr_err_max,
        "gamma_err_max": m.gamma_err_max,
    }
