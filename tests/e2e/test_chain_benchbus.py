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

from description.state_log import read_state_log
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


def test_realtime_chain_on_the_bench_bus_runs_without_a_fault(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = write_config(mode="realtime", interface="bench")
    duration = 10.0
    out = tmp_path / "chain"
    run_chain(cfg, out, duration, wall_limit=duration + 60)
    log = read_state_log(out / "plant_log.csv")
    assert log.t[-1] == pytest.approx(duration - 0.005, abs=0.01)
    daemon_log = (out / "daemon.log").read_text()
    moves = [
        (m[1], m[2], float(m[3]))
        for m in re.finditer(r"state (\S+) -> (\S+): [^\n]*? at t = ([0-9.]+) s", daemon_log)
    ]
    # running within a second of the start (straight from starting, or after waiting for the
    # sensors), and still running at the plant's end (a VM stall may hold it for a moment); the
    # daemon's clock starts after the plant's, so its stop at the plant's end may read t < 10 s
    before_end = [(new, t) for _, new, t in moves if t < duration - 0.5]
    started = [t for new, t in before_end if new == "running"]
    assert started and started[0] < 1.0, moves
    assert before_end[-1][0] == "running", moves
    last = daemon_log.split("counters: ")[-1].split("\n")[0]
    counters = {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", last)}
    # the plant's 9 feedback frames a period reached the daemon (most of 10 s at 200 Hz)
    assert counters["can_frames_ok"] >= 9 * 200 * (duration - 2.0), counters
    assert counters.get("can_undecodable", 0) == 0
    # and the commands reached the plant: the masses moved towards their balancing point
    assert float(np.max(np.abs(log["qm_x"]))) > 0.1  # 0.6 m seen
