"""The HIL chain on the CiA 402 profile: `hil plant` with emulated CANopen drives and `hil run`
as their CANopen master, separate processes on udp_multicast in a private namespace.

In lockstep SYNC is the plant's step (sim_bridge.cia402_process); the scenario is the paper's
with the `proposed` law, as in tests/e2e/test_chain.py.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from hil.analysis import analyse
from hil.chain import Bench, hil_command
from sim_bridge.truth_log import read_state_log
from tests.e2e.test_chain import targets

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]


def cia402(cfg: Path) -> Path:
    """`cfg` switched to the CiA 402 profile (the default node ids, the project's EDS)."""
    cfg.write_text(cfg.read_text().replace("[can]\n", '[can]\nprofile = "cia402"\n', 1))
    return cfg


def run_cia402_chain(cfg: Path, out: Path, duration: float, wall_limit: float) -> str:
    """Plant, then (once its drives are on the bus) the daemon; both end with 0. The daemon's
    log."""
    with Bench(out, private_netns=True) as bench:
        plant = bench.start(
            "plant",
            hil_command(
                "plant", "--config", str(cfg), "--duration", str(duration), "--out", str(out)
            ),
        )
        deadline = time.monotonic() + 60
        while "plant running" not in plant.log_text():  # the drives answer NMT from here on
            assert time.monotonic() < deadline, plant.log_text()[-2000:]
            assert bench.wait("plant", timeout=0.05) is None, plant.log_text()[-2000:]
        daemon = bench.start("daemon", hil_command("run", "--config", str(cfg)))
        rc = bench.wait("plant", timeout=wall_limit)
        assert rc == 0, plant.log_text()[-2000:] + daemon.log_text()[-2000:]
        assert bench.terminate("daemon") == 0, daemon.log_text()[-2000:]
        return daemon.log_text()


def test_lockstep_chain_on_cia402_drives_converges(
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
