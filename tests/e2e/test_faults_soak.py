"""The soak: minutes of lockstep with seeded random faults and gusts (``make soak``).

(The real-time chain beside two CPU hogs is tests/e2e/test_realtime_load.py.)

Asserts no crash (plant, daemon and recorder exit 0), no telemetry gap (the recorded state
stream has no hole longer than `MAX_GAP_S` of controller time) and a damped platform at the
end, and prints its figures. Marked ``slow`` and skipped unless ``HIL_SOAK=1`` (the Makefile
target sets it); ``HIL_SOAK_S`` (simulated seconds, default 180) and ``HIL_SOAK_SEED``
(default 1) choose the run.
"""

from __future__ import annotations

import collections
import os
import re
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from description.state_log import read_state_log
from hil.desk.chain import Bench, hil_command
from sim_bridge.faults import random_script, script_toml
from tests.e2e.faults_bench import converged, pin_law, transitions
from tests.waiting import wait_for_text, wait_until

pytestmark = [
    pytest.mark.e2e,
    pytest.mark.slow,
    pytest.mark.usefixtures("netns_ok"),
    pytest.mark.skipif(os.environ.get("HIL_SOAK") != "1", reason="the soak runs with `make soak`"),
]

#: Largest hole allowed in the recorded state stream (20 Hz nominal) [s of controller time].
MAX_GAP_S = 0.25
ENDPOINT = "tcp/127.0.0.1:7447"
#: The recorder's progress line (one every 5 s when its output is not a terminal): its counts.
PROGRESS = re.compile(r"(?m)^record: +[0-9.]+ s, (.*)$")


def recorder_has_everything(log_path: Path, after: int) -> str | None:
    """The recorder's counts once two successive progress lines past offset `after` (written
    after the daemon ended, so nothing more is published) agree: it has the last message."""
    counts = PROGRESS.findall(log_path.read_text(errors="replace")[after:])
    return counts[-1] if len(counts) >= 2 and counts[-1] == counts[-2] else None


@pytest.mark.timeout(3600)
def test_soak_random_faults_and_gusts(tmp_path: Path, write_config: Callable[..., Path]) -> None:
    duration = float(os.environ.get("HIL_SOAK_S", "180"))
    seed = int(os.environ.get("HIL_SOAK_SEED", "1"))
    events = random_script(seed, duration, n_faults=max(4, int(duration / 12)), quiet_tail=30.0)
    script = tmp_path / "faults.toml"
    script.write_text(script_toml(events))
    cfg = pin_law(write_config(mode="lockstep", telemetry=True))
    t0 = time.monotonic()
    with Bench(tmp_path, private_netns=True) as bench:
        bench.start(
            "recorder",
            hil_command(
                "record", "--connect", ENDPOINT, "--out", str(tmp_path / "rec.mcap"),
                "--csv", str(tmp_path / "rec.csv"), "--timeout", "120",
            ),
        )  # fmt: skip
        recorder_log = bench.processes["recorder"].log_path
        wait_for_text(recorder_log, "record: recording", timeout=60)  # subscribed
        bench.start(
            "plant",
            hil_command(
                "plant", "--config", str(cfg), "--duration", str(duration),
                "--out", str(tmp_path), "--faults", str(script),
            ),
        )  # fmt: skip
        bench.start("daemon", hil_command("run", "--config", str(cfg)))
        rc = bench.wait("plant", timeout=duration * 4 + 120)
        assert rc == 0, bench.processes["plant"].log_text()[-3000:]
        assert bench.terminate("daemon") == 0, bench.processes["daemon"].log_text()[-3000:]
        ended = len(recorder_log.read_text(errors="replace"))
        wait_until(
            lambda: recorder_has_everything(recorder_log, ended), 30, "the recorder's last count"
        )
        assert bench.terminate("recorder") == 0, bench.processes["recorder"].log_text()[-2000:]
    wall = time.monotonic() - t0
    truth = read_state_log(tmp_path / "plant_log.csv")
    recorded = read_state_log(tmp_path / "rec.csv")
    gaps = np.diff(recorded.t)
    daemon_log = (tmp_path / "daemon.log").read_text()
    moves = transitions(daemon_log)
    counters = [ln for ln in daemon_log.splitlines() if "counters:" in ln][-1].split("counters:")[1]
    kinds = collections.Counter(e.kind for e in events)
    fig = converged(cfg, truth)
    tilt = float(np.max(np.abs(truth.stack(("alpha", "beta")))))
    print(
        f"\nsoak: seed {seed}, {duration:g} s simulated in {wall:.0f} s wall, "
        f"{len(events)} faults {dict(kinds)}"
        f"\nsoak: {len(moves)} state changes {collections.Counter(m[1] for m in moves)}"
        f"\nsoak: daemon counters {counters.strip()}"
        f"\nsoak: telemetry {len(recorded)} states, largest gap {gaps.max():.3f} s"
        f"\nsoak: largest tilt {tilt:.4f} rad; final 10 s "
        + ", ".join(f"{k} {v:.2e}" for k, v in fig.items())
    )
    assert truth.t[-1] == pytest.approx(duration - 0.005, abs=0.01)
    assert recorded.t.size > 0.8 * duration * 20 and gaps.max() < MAX_GAP_S
    # the 45 s fault runs' bounds (tests/e2e/test_faults.py, CONVERGED), against the plant's
    # true balancing point: a soak that ends 30 s after its last fault settles at least as far
    assert fig["phi_max"] < 1e-3 and fig["xc_max"] < 2e-3
    assert fig["qm_err_max"] < 0.04 and fig["qr_err_max"] < 6e-3
