"""Short lockstep chains over SocketCAN on a real vcan0 (the production bus path), on the DBC
profile and on CiA 402 drives.

Runs where a vcan0 exists: natively, or in CI inside the vcan-guest (`tools/run-vcan-lane`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from description.state_log import read_state_log
from tests.e2e.conftest import bench_config, run_chain
from tests.e2e.test_chain_cia402 import cia402_config, run_cia402_chain

pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(
        not Path("/sys/class/net/vcan0").exists(),
        reason="no SocketCAN vcan0 here; run `tools/run-vcan-lane` (vcan-guest) or "
        "`ip link add dev vcan0 type vcan && ip link set up vcan0`",
    ),
]


@pytest.mark.timeout(900)
def test_lockstep_chain_over_socketcan_vcan0(tmp_path: Path) -> None:
    cfg = tmp_path / "vcan.toml"
    # In the emulated guest a CAN round trip takes ~25 ms: resend only after a second.
    cfg.write_text(
        bench_config("lockstep", interface="socketcan", channel="vcan0").replace(
            "[plant]\n", "[plant]\nlockstep_resend_s = 1.0\n"
        )
    )
    run_chain(cfg, tmp_path, 1.0, wall_limit=800, private_netns=False)
    log = read_state_log(tmp_path / "plant_log.csv")
    assert len(log) == 200
    # The law acted from the first step: the arm rises towards q_r^des (q2 -> pi/2) ...
    assert log["q2"][-1] > 0.1
    # ... and the masses move out against it, as in the offline run's first second.
    assert log["qm_x"][-1] > 0.05 and np.all(np.isfinite(log["u_mx"]))
    assert np.count_nonzero(log["u_mx"]) == 200
    daemon = (tmp_path / "daemon.log").read_text()
    assert "CAN bus socketcan:vcan0 open" in daemon


@pytest.mark.timeout(900)
def test_lockstep_chain_on_cia402_drives_over_socketcan_vcan0(tmp_path: Path) -> None:
    """The CiA 402 profile on vcan0: the master's start-up (NMT, SDO) and the PDO loop over
    SocketCAN, the law acting from the first step as on the DBC profile.

    Not sample for sample `simulate --wire` here (that is tests/e2e/test_chain_cia402.py's, on
    udp_multicast), as the DBC's test above: in the emulated guest an IMU message can reach the
    daemon later than its lockstep grace (imu_to_command runs to hundreds of milliseconds there),
    and such a sample is answered on the previous IMU message."""
    cfg = tmp_path / "vcan-cia402.toml"
    # In the emulated guest a CAN round trip takes ~25 ms and a process may stall for a
    # second: resend only after one, and judge heartbeats (both ways) over seconds.
    cfg.write_text(
        cia402_config(bench_config("lockstep", interface="socketcan", channel="vcan0")).replace(
            "[plant]\n", "[plant]\nlockstep_resend_s = 1.0\n"
        )
        + "\n[can.cia402]\nnode_timeout_s = 5.0\nconsumer_ms = 5000\nstartup_timeout_s = 5.0\n"
    )
    daemon_log = run_cia402_chain(
        cfg, tmp_path, 1.0, wall_limit=800, private_netns=False, ready_s=600
    )
    print([ln for ln in daemon_log.splitlines() if "counters:" in ln][-1:])
    assert "CAN bus socketcan:vcan0 open" in daemon_log
    assert "CiA 402 drives started: yaw, mass_x, mass_y, arm_j1" in daemon_log
    log = read_state_log(tmp_path / "plant_log.csv")
    assert len(log) == 200
    # The law acted from the first step: the arm rises towards q_r^des (q2 -> pi/2) ...
    assert log["q2"][-1] > 0.1
    # ... and the masses move out against it, each step with the drives' force.
    assert log["qm_x"][-1] > 0.05 and np.all(np.isfinite(log["u_mx"]))
    assert np.count_nonzero(log["u_mx"]) == 200
