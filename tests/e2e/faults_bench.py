"""Helpers of the fault tests: run the chain with a fault script, read what the plant logged."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.analysis import RunTargets, analyse
from hil.chain import Bench, hil_command
from hil.config import load_config
from hil.factory import build_controller
from sim_bridge.faults import FaultEvent, script_toml
from sim_bridge.truth_log import StateLog, read_state_log

QM_COLS = ("qm_x", "qm_y")
ARM_COLS = tuple(f"q{i}" for i in range(1, 8))


@dataclass(frozen=True)
class Chain:
    """A finished chain run: the plant's ground truth and both logs."""

    log: StateLog
    plant_log: str
    daemon_log: str


#: The law the fault tests run: the paper's by default (docs/operations.md's figures are measured
#: with it; it settles the nominal plant fastest); ``HIL_FAULT_LAW=robust`` re-measures them with
#: the service's default law (docs/operations.md gives both where they were measured).
LAW = os.environ.get("HIL_FAULT_LAW", "proposed")


def pin_law(cfg: Path) -> Path:
    """Set ``controller.law`` to `LAW` in the bench config `cfg` (whatever the default is)."""
    text = cfg.read_text()
    assert "[controller]\n" in text
    text = re.sub(r'(?m)^law = "[^"]*"\n', "", text)
    cfg.write_text(text.replace("[controller]\n", f'[controller]\nlaw = "{LAW}"\n', 1))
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


def converged(cfg: Path, log: StateLog, window_s: float = 10.0) -> dict[str, float]:
    """The convergence figures of the last `window_s` of the run (hil.analysis)."""
    c = build_controller(load_config(cfg))
    tg = c.targets
    m = analyse(log, RunTargets(tg.gamma_des, tg.qr_des, tg.qm_star), window=window_s)
    return {
        "xc_max": m.xc_max,
        "phi_max": m.phi_max,
        "qm_err_max": m.qm_err_max,
        "qr_err_max": m.qr_err_max,
        "gamma_err_max": m.gamma_err_max,
    }
