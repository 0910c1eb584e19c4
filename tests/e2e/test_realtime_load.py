"""A loaded machine is not a fault storm.

The real-time chain (plant and daemon as processes, udp_multicast in a private namespace, the
IMU on 127.0.0.1) runs beside two CPU hogs, busy loops as many as this machine's 2 cores, with
the scheduling the shipped deployment asks for: the daemon and the plant set SCHED_FIFO
themselves from their config (``[controller]`` / ``[plant]`` ``realtime_policy = "fifo"``;
drivers/realtime.py). The run must converge with no fault between ``running`` and the final
stop. How many periods the load cost (``skipped_periods``, counted) is printed, not asserted:
timings are benchmarks (benchmarks/realtime_loop.py, ``make bench``).

One run is in the default test run; ``make rt-load`` runs `HIL_RT_LOAD_RUNS` (5) in a row.
Skipped, saying so, where this user may not use SCHED_FIFO (the daemon then logs the refusal
and runs on; what the load does to it without real-time scheduling is docs/operations.md's).
"""

from __future__ import annotations

import collections
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from description.state_log import read_state_log
from hil.desk.chain import Bench, hil_command
from tests.e2e.faults_bench import converged, pin_law, transitions

RUNS = int(os.environ.get("HIL_RT_LOAD_RUNS", "1"))
DURATION_S = 40.0


def _fifo_allowed() -> bool:
    chrt = shutil.which("chrt")
    if chrt is None:
        return False
    return subprocess.run([chrt, "-f", "10", "true"], capture_output=True).returncode == 0


pytestmark = [
    pytest.mark.e2e,
    pytest.mark.usefixtures("netns_ok"),
    pytest.mark.skipif(not _fifo_allowed(), reason="SCHED_FIFO is not allowed for this user"),
]


def fifo_config(cfg: Path) -> Path:
    """`cfg` with the daemon at SCHED_FIFO 50 and the plant at 49 (the shipped unit's 50)."""
    text = cfg.read_text()
    assert "[controller]\n" in text and "[plant]\n" in text
    text = text.replace("[controller]\n", '[controller]\nrealtime_policy = "fifo"\n', 1)
    text = text.replace(
        "[plant]\n", '[plant]\nrealtime_policy = "fifo"\nrealtime_priority = 49\n', 1
    )
    cfg.write_text(text)
    return cfg


def counters(daemon_log: str) -> dict[str, int]:
    """The daemon's ``counters:`` line at exit, as a dict."""
    line = [ln for ln in daemon_log.splitlines() if "counters:" in ln][-1]
    pairs = (kv.split("=") for kv in line.split("counters:")[1].split())
    return {k: int(v) for k, v in pairs}


@pytest.mark.timeout(300)
@pytest.mark.parametrize("run", range(RUNS))
def test_realtime_chain_converges_beside_two_cpu_hogs(
    run: int, tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = fifo_config(pin_law(write_config(mode="realtime")))
    hog = [sys.executable, "-c", "while True: pass"]
    hogs = [subprocess.Popen(hog) for _ in range(2)]
    try:
        with Bench(tmp_path, private_netns=True) as bench:
            argv = ["--config", str(cfg), "--duration", str(DURATION_S), "--out", str(tmp_path)]
            bench.start("plant", hil_command("plant", *argv))
            bench.start("daemon", hil_command("run", "--config", str(cfg)))
            rc = bench.wait("plant", timeout=DURATION_S + 120)
            assert rc == 0, bench.processes["plant"].log_text()[-3000:]
            assert bench.terminate("daemon") == 0
    finally:
        for h in hogs:  # only the processes this test started, by pid
            h.terminate()
            h.wait(timeout=10)
    truth = read_state_log(tmp_path / "plant_log.csv")
    daemon_log = (tmp_path / "daemon.log").read_text()
    plant_log = (tmp_path / "plant.log").read_text()
    moves = transitions(daemon_log)
    c = counters(daemon_log)
    fig = converged(cfg, truth)
    print(
        f"\nbeside two CPU hogs, run {run}: {collections.Counter(m[1] for m in moves)} states"
        f"\n  counters {c}"
        f"\n  final 10 s " + ", ".join(f"{k} {v:.2e}" for k, v in fig.items())
    )
    assert "SCHED_FIFO 50" in daemon_log and "SCHED_FIFO 49" in plant_log
    # the latencies and the cycle's work are reported, whatever their values
    for name in ("imu_to_command", "set_to_command", "cycle_work"):
        assert 0 < c[f"{name}_p50_us"] <= c[f"{name}_p99_us"] <= c[f"{name}_max_us"]
    # running from the first fresh inputs to the plant's end: no fault, no hold, no bridge storm.
    # The plant's end as the daemon sees it is every feed going stale at once, or the stop this
    # test asks for once the plant has ended; the daemon's clock starts after the plant's, by
    # its own start-up (up to a second beside the hogs), so either can come before DURATION_S
    # on its clock, though not much before
    ends = [
        i
        for i, m in enumerate(moves)
        if ("feedback_stale:arm" in m[2] and "imu_stale" in m[2]) or "stop requested" in m[2]
    ]
    if ends:
        assert moves[ends[0]][3] > DURATION_S - 2.0, moves[ends[0]]
    during = [m for m in moves[: ends[0] if ends else None] if m[3] < DURATION_S - 0.5]
    assert [m[1] for m in during] == ["waiting_for_sensors", "running"], during
    # the bounds of the unloaded real-time test (tests/e2e/test_chain.py)
    assert fig["xc_max"] < 2e-3 and fig["phi_max"] < 3e-3
    assert fig["qm_err_max"] < 3e-2 and fig["qr_err_max"] < 3e-2
