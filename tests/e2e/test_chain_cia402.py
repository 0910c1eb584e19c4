"""The HIL chain on the CiA 402 profile: `hil plant` with emulated CANopen drives and `hil run`
as their CANopen master, separate processes on udp_multicast in a private namespace.

In lockstep SYNC is the plant's step (sim_bridge.cia402_process); the scenario is the paper's
with the `proposed` law, as in tests/e2e/test_chain.py.
"""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from description.state_log import read_state_log
from hil.desk.analysis import analyse
from hil.desk.chain import Bench, BenchProcess, hil_command
from sim_bridge.faults import FaultEvent, script_toml
from tests.e2e.test_chain import COMPARED, offline, targets

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]


def cia402_config(text: str) -> str:
    """A bench config's text switched to the CiA 402 profile (the default node ids, the
    project's EDS)."""
    return text.replace("[can]\n", '[can]\nprofile = "cia402"\n', 1)


def cia402(cfg: Path) -> Path:
    """`cfg` switched to the CiA 402 profile (`cia402_config`)."""
    cfg.write_text(cia402_config(cfg.read_text()))
    return cfg


def run_cia402_chain(
    cfg: Path,
    out: Path,
    duration: float,
    wall_limit: float,
    faults: tuple[FaultEvent, ...] = (),
    private_netns: bool = True,
    ready_s: float = 60.0,
) -> str:
    """Plant (with the fault script `faults`), then (once its drives are on the bus) the
    daemon; both end with 0. The daemon's log. `private_netns` False: on the host's buses
    (a vcan0). `ready_s`: the longest wait for the plant's readiness [s]."""
    plant_args = ["--config", str(cfg), "--duration", str(duration), "--out", str(out)]
    if faults:
        out.mkdir(parents=True, exist_ok=True)
        (out / "faults.toml").write_text(script_toml(faults))
        plant_args += ["--faults", str(out / "faults.toml")]
    with Bench(out, private_netns=private_netns) as bench:
        plant = start_plant(bench, plant_args, ready_s)
        daemon = bench.start("daemon", hil_command("run", "--config", str(cfg)))
        rc = bench.wait("plant", timeout=wall_limit)
        assert rc == 0, plant.log_text()[-2000:] + daemon.log_text()[-2000:]
        assert bench.terminate("daemon") == 0, daemon.log_text()[-2000:]
        return daemon.log_text()


def start_plant(bench: Bench, plant_args: list[str], ready_s: float = 60.0) -> BenchProcess:
    """`hil plant ARGS` on the bench, returned once its drives answer NMT (within `ready_s`
    seconds)."""
    plant = bench.start("plant", hil_command("plant", *plant_args))
    deadline = time.monotonic() + ready_s
    while "plant running" not in plant.log_text():  # the drives answer NMT from here on
        assert time.monotonic() < deadline, plant.log_text()[-2000:]
        assert bench.wait("plant", timeout=0.05) is None, plant.log_text()[-2000:]
    return plant


@pytest.mark.long
def test_lockstep_chain_on_cia402_drives_converges_and_matches_the_offline_loop(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = cia402(write_config(mode="lockstep"))
    duration = 45.0
    daemon_log = run_cia402_chain(cfg, tmp_path / "chain", duration, wall_limit=400)
    assert "CiA 402 drives started: yaw, mass_x, mass_y, arm_j1" in daemon_log
    assert "state waiting_for_sensors -> running" in daemon_log
    chain = read_state_log(tmp_path / "chain" / "plant_log.csv")
    # one step per SYNC: the first SYNC (brakes on) asks for the first sample, the daemon's
    # commands drive every one after it
    assert len(chain) == int(duration / 0.005)
    # Lockstep is deterministic: sample for sample the offline loop whose inputs and outputs
    # pass through the same encodings, this profile's PDOs (hil simulate --wire on this
    # config: hil.desk.wire_loop.Cia402WireModel), within the DBC chain test's tolerance.
    wire = read_state_log(offline(cfg, tmp_path / "wire", duration, wire=True))
    n = len(chain)
    for col in COMPARED:
        np.testing.assert_allclose(chain[col], wire[col][:n], rtol=0, atol=1e-8, err_msg=col)
    m = analyse(chain, targets(cfg), window=10.0)
    print(f"\ncia402 lockstep chain: {m}")
    assert m.xc_max < 1e-4 and m.phi_max < 2e-4
    assert m.qm_err_max < 2e-3
    assert m.gamma_err_max < 5e-3 and m.qr_err_max < 5e-3


@pytest.mark.slow
@pytest.mark.skipif(
    os.environ.get("HIL_CIA402_REALTIME") != "1",
    reason="40 s of wall clock: `make cia402-realtime` runs it (HIL_CIA402_REALTIME=1)",
)
def test_realtime_chain_on_cia402_drives_converges(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = cia402(write_config(mode="realtime"))
    duration = 40.0
    out = tmp_path / "chain"
    daemon_log = run_cia402_chain(cfg, out, duration, wall_limit=duration + 60)
    assert "state waiting_for_sensors -> running" in daemon_log
    log = read_state_log(out / "plant_log.csv")
    assert log.t[-1] == pytest.approx(duration - 0.005, abs=0.01)
    m = analyse(log, targets(cfg), window=10.0)
    print(f"\ncia402 real-time chain: {m}")
    # the bounds of the DBC's real-time chain test (tests/e2e/test_chain.py)
    assert m.xc_max < 2e-3
    assert m.phi_max < 3e-3
    assert m.qm_err_max < 3e-2
    assert m.gamma_err_max < 2e-2 and m.qr_err_max < 3e-2


def test_hil_run_names_a_drive_with_a_wrong_node_id_in_one_line(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    """The plant's drives at the default ids, the daemon told yaw is node 40: its start-up
    stops at that drive, the first, with one line and exit status 2."""
    plant_cfg = cia402(write_config(mode="lockstep"))
    cfg = tmp_path / "daemon.toml"
    cfg.write_text(
        plant_cfg.read_text() + "\n[can.cia402]\nstartup_timeout_s = 0.3\n"
        "[can.cia402.node_ids]\nyaw = 40\n"
    )
    out = tmp_path / "wrong-id"
    with Bench(out, private_netns=True) as bench:
        start_plant(bench, ["--config", str(plant_cfg), "--duration", "5", "--out", str(out)])
        daemon = bench.start("daemon", hil_command("run", "--config", str(cfg)))
        assert bench.wait("daemon", timeout=60) == 2, daemon.log_text()[-2000:]
    last = daemon.log_text().strip().splitlines()[-1]
    assert last == (
        "hil: error: CiA 402 start-up: drive yaw (node 40): no boot-up within 0.3 s after "
        "NMT reset (a wrong node id, or the drive is not on the bus)"
    )


def test_hil_plant_refuses_a_bad_eds_and_a_dbc_fault_in_one_line(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    """The plant's side of a bad EDS, and a fault script naming a DBC node on this profile:
    one line, exit status 2, before anything is on the bus."""
    bad = tmp_path / "bad.eds"
    bad.write_text("[FileInfo]\nFileName=bad.eds\n")
    cfg = cia402(write_config(mode="lockstep"))
    good = cfg.read_text()
    cfg.write_text(good + f'\n[can.cia402]\neds = "{bad}"\n')
    proc = subprocess.run(
        hil_command("plant", "--config", str(cfg), "--duration", "1"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("hil: error: emulated CiA 402 drives: "), last
    assert last.endswith("bad.eds: object 0x1000:00 is missing"), last
    cfg.write_text(good)
    script = tmp_path / "faults.toml"
    script.write_text('[[fault]]\nkind = "heartbeat_loss"\nstart = 1.0\nnode = "ARM"\n')
    proc = subprocess.run(
        hil_command("plant", "--config", str(cfg), "--duration", "1", "--faults", str(script)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        "hil: error: fault[0] (heartbeat_loss): node ARM is not a drive of the cia402 profile "
        "(yaw, mass_x, mass_y, arm_j1, arm_j2, arm_j3, arm_j4, arm_j5, arm_j6, arm_j7)"
    )
