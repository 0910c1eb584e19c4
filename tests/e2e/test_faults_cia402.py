"""Injected faults end to end on the CiA 402 profile: `hil plant --faults` with emulated CANopen
drives and `hil run` as their master, separate processes over udp_multicast in a private
namespace, lockstep, the service's default law on the demo's plant (as tests/e2e/test_faults.py).

A drive's lost heartbeat is ``node_lost:<drive>`` (bridge, then hold); a drive that faults with
an EMCY is ``drive_emcy:<drive>`` and ``drive_fault:<drive>`` (statusword Fault): the drives
brake; once the cause is gone the master's fault reset brings the drive back and the law
resumes. The controlled stop (SIGTERM) ends with quick stop (controlword 0x0002): the drives go
to Switch On Disabled, where their holding brakes hold. The figures are printed (``pytest -s``).
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from description.state_log import read_state_log
from hil.desk.chain import Bench, hil_command
from sim_bridge.faults import FaultEvent
from tests.e2e.faults_bench import motion, pin_law, transitions, window
from tests.e2e.test_chain_cia402 import cia402, run_cia402_chain, start_plant

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

#: The heartbeat loss and the drive fault [s, simulated]: the swing has mostly settled by the
#: first (as tests/e2e/test_faults.py's T_FAULT).
T_HEARTBEAT, T_DRIVE_FAULT = 20.0, 23.0


@pytest.mark.long
def test_a_lost_drive_heartbeat_holds_and_an_emcy_brakes_then_both_resume(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = cia402(pin_law(write_config(mode="lockstep")))
    out = tmp_path / "chain"
    faults = (
        FaultEvent("heartbeat_loss", T_HEARTBEAT, 2.0, node="arm_j3"),
        FaultEvent("drive_fault", T_DRIVE_FAULT, 0.5, node="mass_x", code=0x2310),
    )
    daemon_log = run_cia402_chain(cfg, out, 25.0, wall_limit=240, faults=faults)
    moves = transitions(daemon_log)
    print(f"\ncia402 faults: state changes {moves}")
    log = read_state_log(out / "plant_log.csv")
    plant_log = (out / "plant.log").read_text()

    # 1. The heartbeat: node_lost:arm_j3 (0.3 s of wall clock), bridged, then held; the law
    # again on the next heartbeat.
    hold = [tr for tr in moves if tr[1] == "holding" and "node_lost:arm_j3" in tr[2]]
    assert hold, moves
    back = [tr for tr in moves if tr[0] == "holding" and tr[1] == "running"]
    assert back and T_HEARTBEAT < hold[0][3] < back[0][3] < T_HEARTBEAT + 2.0 + 2.0, moves
    arm, qm = motion(log, hold[0][3], back[0][3])
    print(f"heartbeat lost: during the hold arm {arm * 1e3:.2f} mrad, masses {qm * 1e3:.2f} mm")
    assert arm < 5e-3 and qm < 2e-3  # the DBC's bounds (test_a_lost_heartbeat_holds_then_resumes)

    # 2. The drive fault: its EMCY and its statusword named, the drives braked at once; the
    # cause gone after 0.5 s, the master's fault reset, then the law again.
    braked = [tr for tr in moves if tr[1] == "fault" and tr[3] >= T_DRIVE_FAULT]
    assert braked, moves
    assert "drive_emcy:mass_x" in braked[0][2] and "drive_fault:mass_x" in braked[0][2]
    assert T_DRIVE_FAULT <= braked[0][3] < T_DRIVE_FAULT + 0.05, moves
    resumed = [tr for tr in moves if tr[0] == "fault" and tr[1] == "running"]
    assert resumed and resumed[-1][3] > T_DRIVE_FAULT + 0.5, moves
    assert "fault drive_fault starts at t = 23.000 s" in plant_log
    brakes = re.findall(r"brakes at t = ([0-9.]+) s \(monotonic [0-9.]+ s\): (.*)", plant_log)
    assert any(
        T_DRIVE_FAULT <= float(t) < resumed[-1][3] and "arm" in what for t, what in brakes
    ), brakes
    # the mass whose drive faulted gets no force while it is in Fault
    m = window(log, T_DRIVE_FAULT + 0.005, T_DRIVE_FAULT + 0.5)
    assert np.all(log["u_mx"][m] == 0.0)
    # 3. And it ends running, the arm near its target again.
    assert moves[-1][1] == "running"
    arm_end = float(np.max(np.abs(log.stack(("q1", "q2"))[-1] - [np.pi / 4, np.pi / 2])))
    print(f"end: arm {arm_end * 1e3:.2f} mrad from its target")
    assert arm_end < 0.05


@pytest.mark.long
def test_sigterm_ends_with_quick_stop_and_the_brakes(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = cia402(write_config(mode="lockstep"))
    out = tmp_path / "stop"
    with Bench(out, private_netns=True) as bench:
        plant = start_plant(bench, ["--config", str(cfg), "--duration", "60", "--out", str(out)])
        daemon = bench.start("daemon", hil_command("run", "--config", str(cfg)))
        deadline = time.monotonic() + 60
        while "operation enabled (enable_operation)" not in plant.log_text():  # the law acts
            assert time.monotonic() < deadline, plant.log_text()[-2000:]
            assert bench.wait("daemon", timeout=0.1) is None, daemon.log_text()[-2000:]
        assert bench.terminate("daemon", timeout=20) == 0, daemon.log_text()[-2000:]
        deadline = time.monotonic() + 10
        while "(quick_stop)" not in plant.log_text():  # the plant took the stop's frames
            assert time.monotonic() < deadline, plant.log_text()[-2000:]
            assert bench.wait("plant", timeout=0.05) is None, plant.log_text()[-2000:]
        bench.terminate("plant")
    daemon_log, plant_log = daemon.log_text(), plant.log_text()
    assert "controlled stop: holding for" in daemon_log
    stop = re.search(r"drives (.*): switch on disabled \(quick_stop\) at SYNC (\d+)", plant_log)
    assert stop, plant_log[-3000:]
    assert stop.group(1).split(", ") == [
        "yaw",
        "mass_x",
        "mass_y",
        *(f"arm_j{j}" for j in range(1, 8)),
    ]
    brakes = re.findall(r"brakes at t = [0-9.]+ s \(monotonic [0-9.]+ s\): (.*)", plant_log)
    assert brakes and brakes[-1] == "mass_drive_x, mass_drive_y, arm", brakes
