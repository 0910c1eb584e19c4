"""The lockstep chain on the desk's bench bus (`drivers.can.benchbus`, interface ``bench``).

`hil plant` and `hil run` as processes in a private network namespace, the CAN bus the bench
bus (a node's burst in one datagram), MAVLink on the namespace's 127.0.0.1: sample for sample
the same as the offline loop through the same encodings (`hil simulate --wire`), as on
udp_multicast (tests/e2e/test_chain.py).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.truth_log import read_state_log
from tests.e2e.conftest import run_chain
from tests.e2e.test_chain import COMPARED, offline

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]


def test_lockstep_chain_on_the_bench_bus_matches_the_offline_loop(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = write_config(mode="lockstep", interface="bench")
    duration = 20.0
    run_chain(cfg, tmp_path / "chain", duration, wall_limit=240)
    chain = read_state_log(tmp_path / "chain" / "plant_log.csv")
    assert len(chain) == int(duration / 0.005)
    wire = read_state_log(offline(cfg, tmp_path / "wire", duration, wire=True))
    for col in COMPARED:
        np.testing.assert_allclose(
            chain[col], wire[col][: len(chain)], rtol=0, atol=1e-8, err_msg=col
        )
    # The daemon really was on the bench bus; its own commands (six frames a sample, one
    # datagram) came back to it and were dropped by their header; no frame was junk or bad.
    daemon_log = (tmp_path / "chain" / "daemon.log").read_text()
    assert "CAN bus bench:239.74.163.2 open" in daemon_log, daemon_log[-2000:]
    last = daemon_log.split("counters: ")[-1].split("\n")[0]
    counters = {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", last)}
    assert counters["can_own_dropped"] >= 6 * len(chain), counters
    assert counters.get("can_undecodable", 0) == 0 and counters.get("can_bad_frames", 0) == 0
