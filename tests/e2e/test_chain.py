"""The HIL chain end to end: `hil plant` and `hil run` as separate processes over CAN and MAVLink.

The CAN bus is python-can's udp_multicast inside a private network namespace (hil/desk/netns.py;
docs/operations.md "On a desk"); MAVLink is UDP on the namespace's 127.0.0.1. The scenario is
the paper's (gamma_des = 0, q_r^des = [pi/4, pi/2, 0, ...], from rest) with the default gains.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from description.state_log import REQUIRED_COLUMNS, RunTargets, read_state_log
from hil.config import load_config
from hil.daemon.factory import build_controller
from hil.desk.analysis import analyse
from hil.desk.chain import hil_command
from sim_bridge.faults import FaultEvent
from tests.e2e.conftest import run_chain
from tests.e2e.faults_bench import pin_law, run_faulty_chain, transitions

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

COMPARED = ("alpha", "beta", "gamma", "qm_x", "qm_y", *(f"q{i}" for i in range(1, 8)), "xc", "yc")


def offline(
    cfg: Path,
    out: Path,
    duration: float,
    wire: bool,
    law: str = "proposed",
    initial: tuple[float, float] = (0.0, 0.0),
) -> Path:
    args = [
        "simulate",
        "--initial-roll",
        repr(initial[0]),
        "--initial-pitch",
        repr(initial[1]),
        "--law",
        law,
        "--duration",
        str(duration),
        "--config",
        str(cfg),
        "--out",
        str(out),
    ]
    proc = subprocess.run(
        hil_command(*args, *(["--wire"] if wire else [])),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    return out / "log.csv"


def targets(cfg: Path) -> RunTargets:
    tg = build_controller(load_config(cfg)).targets
    return RunTargets(tg.gamma_des, tg.qr_des, tg.qm_star)


def test_lockstep_chain_converges_and_matches_the_offline_loop(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = write_config(mode="lockstep")
    duration = 45.0
    run_chain(cfg, tmp_path / "chain", duration, wall_limit=240)
    chain = read_state_log(tmp_path / "chain" / "plant_log.csv")
    assert len(chain) == int(duration / 0.005)
    header = (tmp_path / "chain" / "plant_log.csv").read_text().splitlines()[0].split(",")
    assert tuple(header[: len(REQUIRED_COLUMNS)]) == REQUIRED_COLUMNS

    # 1. Lockstep is deterministic: sample for sample the same as the offline loop whose inputs
    # and outputs pass through the same encodings (hil simulate --wire).
    wire = read_state_log(offline(cfg, tmp_path / "wire", duration, wire=True))
    n = len(chain)
    for col in COMPARED:
        np.testing.assert_allclose(chain[col], wire[col][:n], rtol=0, atol=1e-8, err_msg=col)

    # 2. Against the ideal offline loop it differs only by the wire's resolution (torque steps
    # of 0.01 N m, velocities of 1 mm/s and 1 mrad/s, float32 attitude): measured 1.5 mm on the
    # masses and under 1 mrad on the arm over the transient.
    ideal = read_state_log(offline(cfg, tmp_path / "ideal", duration, wire=False))
    diff = {c: float(np.max(np.abs(chain[c] - ideal[c][:n]))) for c in COMPARED}
    assert max(diff["qm_x"], diff["qm_y"]) < 5e-3, diff
    assert max(diff[f"q{i}"] for i in range(1, 8)) < 5e-3, diff
    assert max(diff["alpha"], diff["beta"]) < 2e-4, diff
    assert max(diff["xc"], diff["yc"]) < 2e-5, diff

    # 3. And it converges: x_c -> 0, q_m -> q_m*, phi -> 0, yaw and arm on target.
    m = analyse(chain, targets(cfg), window=10.0)
    assert m.xc_max < 1e-4 and m.phi_max < 2e-4
    assert m.qm_err_max < 2e-3
    assert m.gamma_err_max < 5e-3 and m.qr_err_max < 5e-3


def test_lockstep_chain_runs_the_robust_law_as_the_offline_loop_does(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    """The robust law has state (observer, estimator, integrals, input shaper): the daemon must
    feed it the same samples at the same times as the offline loop, sample for sample."""
    cfg = write_config(mode="lockstep", law="robust")
    duration = 20.0
    run_chain(cfg, tmp_path / "chain", duration, wall_limit=240)
    chain = read_state_log(tmp_path / "chain" / "plant_log.csv")
    wire = read_state_log(offline(cfg, tmp_path / "wire", duration, wire=True, law="robust"))
    n = len(chain)
    assert n == int(duration / 0.005)
    for col in COMPARED:
        np.testing.assert_allclose(chain[col], wire[col][:n], rtol=0, atol=1e-8, err_msg=col)
    daemon_log = (tmp_path / "chain" / "daemon.log").read_text()
    assert "law robust" in daemon_log or "law=robust" in daemon_log


@pytest.mark.long
def test_a_large_swing_through_the_chain_runs_the_arm_mode_as_offline(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    """From a 0.05 rad swing the default law's arm-assisted mode runs in the daemon as it does
    offline: the chain equals `hil simulate --wire` sample for sample, and the arm moves."""
    cfg = write_config(
        mode="lockstep",
        law="robust",
        plant_extra="initial_roll = 0.05\ninitial_pitch = 0.05",
    )
    duration = 18.0  # the start's arm move ends at 9.5 s; the mode then blends in
    run_chain(cfg, tmp_path / "chain", duration, wall_limit=300)
    chain = read_state_log(tmp_path / "chain" / "plant_log.csv")
    path = offline(cfg, tmp_path / "wire", duration, wire=True, law="robust", initial=(0.05, 0.05))
    wire = read_state_log(path)
    n = len(chain)
    assert n == int(duration / 0.005)
    for col in COMPARED:
        np.testing.assert_allclose(chain[col], wire[col][:n], rtol=0, atol=1e-8, err_msg=col)
    # the mode moved joint 2 down its stroke, away from its target pi/2 (the PD alone holds it
    # within 0.02 rad there: tests/controller/test_arm_damping.py)
    late = chain.t >= 12.0
    assert np.max(np.abs(chain["q2"][late] - np.pi / 2)) > 0.3


def test_realtime_chain_converges_at_the_default_rate(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = write_config(mode="realtime")
    duration = 40.0
    out = tmp_path / "chain"
    run_chain(cfg, out, duration, wall_limit=duration + 60)
    log = read_state_log(out / "plant_log.csv")
    assert log.t[-1] == pytest.approx(duration - 0.005, abs=0.01)
    m = analyse(log, targets(cfg), window=10.0)
    # Real time on a 2-core VM sees scheduler pauses of tens of ms (the drives hold or zero
    # their outputs then), so the bounds are looser than lockstep's, but it has converged:
    assert m.xc_max < 2e-3
    assert m.phi_max < 3e-3
    assert m.qm_err_max < 3e-2
    assert m.gamma_err_max < 2e-2 and m.qr_err_max < 3e-2
    daemon_log = (out / "daemon.log").read_text()
    assert "state waiting_for_sensors -> running" in daemon_log
    assert "stopped after" in daemon_log


def test_unmodelled_friction_in_the_plant_is_tolerated(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    # The plant's joints have viscous friction (0.5 N s/m, N m s/rad on every joint) that the
    # controller's frictionless model (the paper's) does not know.
    cfg = write_config(mode="lockstep")
    cfg.write_text(cfg.read_text().replace("[plant]\n", "[plant]\njoint_damping = 0.5\n"))
    assert load_config(cfg).plant.joint_damping == 0.5
    out = tmp_path / "chain"
    run_chain(cfg, out, 45.0, wall_limit=240)
    log = read_state_log(out / "plant_log.csv")
    m = analyse(log, targets(cfg), window=10.0)
    assert m.xc_max < 1e-4 and m.phi_max < 5e-4
    assert m.qm_err_max < 5e-3 and m.qm_swing < 5e-3
    assert m.qr_err_max < 5e-3


@pytest.mark.parametrize(
    "fault",
    [
        FaultEvent("can_corrupt", 3.0, 1.0, rate=0.05),  # a resend conflicts with the flipped frame
        FaultEvent("second_sender", 3.0, 1.0, node="ARM", offset=0.05),
    ],
    ids=["corrupted_frames", "second_sender"],
)
def test_lockstep_runs_on_when_the_daemon_refuses_feedback_sets(
    tmp_path: Path, write_config: Callable[..., Path], fault: FaultEvent
) -> None:
    # A set the plausibility rules refuse never completes; the daemon answers its sample with
    # the command of its reaction (the brakes, for a feedback fault), so the plant advances.
    cfg = pin_law(write_config(mode="lockstep"))
    run = run_faulty_chain(cfg, tmp_path, duration=8.0, events=(fault,), wall_limit=120)
    assert run.log.t[-1] == pytest.approx(8.0, abs=0.006)  # the plant reached its duration
    last = run.daemon_log.split("counters: ")[-1].split()
    counters = {k: int(v) for k, v in (item.split("=") for item in last)}
    moves = transitions(run.daemon_log)
    print(f"\n{fault.kind} in lockstep: {counters}; state changes {moves}")
    refused = counters.get("lockstep_refused_answered", 0)
    faulted = [tr for tr in moves if tr[1] == "fault"]
    assert faulted and 3.0 <= faulted[0][3] <= 4.0, moves  # the rules saw it ...
    if fault.kind == "can_corrupt":
        # ... the refused sets were answered (braked), not left to stall the run
        assert refused > 0 and counters["brake_cycles"] > 0
    assert moves[-1][1] == "running" and moves[-1][3] < 7.0  # and it recovered
