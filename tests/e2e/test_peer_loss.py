"""The loss of a peer is a named fault: a lockstep plant killed mid-run is ``plant_lost``.

The lockstep chain (plant, daemon with telemetry, a bus probe, a fake systemd) runs in a
private namespace; once the plant's ground truth shows it running, the plant is SIGKILLed.
The daemon must name the fault (log, systemd status, telemetry), count it, and brake: disabled
zero commands (on which real drives engage their brakes), until it is stopped.
"""

from __future__ import annotations

import os
import re
import signal
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from hil.desk.chain import Bench, hil_command
from tests.e2e.test_daemon import FakeSystemd, commands, read_probe, start_probe
from tests.waiting import CsvTail, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

#: The daemon's lockstep timeout (hil.daemon.policy.LOCKSTEP_STALL_S) [s].
LOCKSTEP_TIMEOUT_S = 1.0


def test_a_killed_lockstep_plant_is_plant_lost_and_the_daemon_brakes(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = write_config(mode="lockstep", telemetry=True)
    truth = CsvTail(tmp_path / "plant_log.csv")
    systemd = FakeSystemd(tmp_path / "notify.sock")
    try:
        with Bench(tmp_path, private_netns=True) as bench:
            probe = start_probe(bench)
            plant = bench.start(
                "plant", hil_command("plant", "--config", str(cfg), "--out", str(tmp_path))
            )
            daemon = bench.start(
                "daemon",
                hil_command("run", "--config", str(cfg)),
                env={"NOTIFY_SOCKET": str(systemd.path)},
            )
            systemd.wait_for("READY", timeout=90)
            wait_until(lambda: truth.update().get("t", 0.0) >= 2.0, 60, "2 s of the lockstep run")
            t_kill = time.monotonic()
            os.kill(plant.pid, signal.SIGKILL)  # our child, by its pid
            plant.popen.wait(timeout=10)

            def lost_status() -> float | None:
                found = [t for t, s in systemd.fields("STATUS") if "plant_lost" in s]
                return found[0] if found else None

            t_lost = wait_until(lost_status, 10, "a STATUS line naming plant_lost")
            assert t_lost is not None
            # the simulated time stands still, so no state goes out (decimated on it); the
            # status does, with the faults: the viewer prints it after its 3 s
            viewer = bench.start(
                "viewer",
                hil_command(
                    "telemetry", "--once", "--timeout", "3", "--connect", "tcp/127.0.0.1:7447"
                ),
            )
            assert bench.wait("viewer", timeout=60) == 0, viewer.log_text()
            t_end = time.monotonic()
            assert daemon.popen.poll() is None, daemon.log_text()[-2000:]  # braked, not gone
            assert bench.terminate("daemon") == 0, daemon.log_text()[-2000:]
            bench.terminate("probe")
    finally:
        systemd.close()
    detection = t_lost - t_kill
    cmds = commands(read_probe(probe))
    braked = [c for t, c in cmds if t_lost + 0.01 <= t <= t_end]
    print(f"\nplant_lost: {detection:.3f} s after SIGKILL; {len(braked)} brake frames after it")
    # the lockstep timeout, plus the loop's 10 ms wait and the notify's way to the test
    assert LOCKSTEP_TIMEOUT_S <= detection <= LOCKSTEP_TIMEOUT_S + 0.5
    # braked: after the fault only disabled zeros, 6 frames every 50 ms (the resend interval)
    # while the plant stays away (the viewer's 3 s at least)
    span = t_end - t_lost
    assert 0.5 * 120 * span <= len(braked) <= 2 * 120 * span, (len(braked), span)
    assert all(not c.enable and all(v == 0.0 for v in c.values) for c in braked)
    log = daemon.log_text()
    found = re.findall(
        r"state running -> fault: (plant_lost \(no sample from the lockstep .*)", log
    )
    assert len(found) == 1, log[-3000:]
    assert "plant_lost_episodes=1" in log  # the counters line at exit
    assert "plant_lost" in viewer.log_text()  # telemetry's fault list
