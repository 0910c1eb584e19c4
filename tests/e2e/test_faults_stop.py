"""The stop that holds, in real time: SIGTERM (controlled stop, then brakes), a restart, SIGKILL.

The daemon runs against a real-time plant; after each stop the plant keeps running for 1.5 s
and its ground truth must show arm and masses held: under 0.02 rad and 2 cm from where they
were at the signal. The brakes' log lines of the plant (with their monotonic time, the same
clock as this test's) map the signal's wall time onto the plant's simulated time.
"""

from __future__ import annotations

import re
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from hil.chain import Bench, hil_command
from sim_bridge.truth_log import read_state_log
from tests.e2e.faults_bench import motion, pin_law

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

BRAKE_LINE = re.compile(r"brakes at t = ([0-9.]+) s \(monotonic ([0-9.]+) s\): (.*)")


def wait_for_line(path: Path, text: str, timeout: float, after: int = 0) -> int:
    """Wait until `text` appears in `path` past offset `after`; returns the new offset."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        content = path.read_text(errors="replace") if path.exists() else ""
        i = content.find(text, after)
        if i >= 0:
            return i + len(text)
        time.sleep(0.05)
    raise AssertionError(f"no {text!r} in {path.name} within {timeout} s")


def brake_events(plant_log: str) -> list[tuple[float, float, str]]:
    """(simulated t, monotonic t, which) of every brake change the plant logged."""
    return [(float(a), float(b), c) for a, b, c in BRAKE_LINE.findall(plant_log)]


def sim_time(events: list[tuple[float, float, str]], wall: float) -> float:
    """The plant's simulated time at monotonic time `wall` (from the nearest logged event)."""
    t, m, _ = min(events, key=lambda e: abs(e[1] - wall))
    return t + (wall - m)


def test_sigterm_and_sigkill_leave_arm_and_masses_held_and_a_restart_resumes(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = pin_law(write_config(mode="realtime"))
    settle = 12.0  # the arm reaches its target within a few seconds
    with Bench(tmp_path, private_netns=True) as bench:
        bench.start("plant", hil_command("plant", "--config", str(cfg), "--out", str(tmp_path)))
        first = bench.start("daemon", hil_command("run", "--config", str(cfg)))
        wait_for_line(first.log_path, "ready: buses up", timeout=90)
        time.sleep(settle)
        t_term = time.monotonic()
        first.popen.send_signal(signal.SIGTERM)
        assert first.popen.wait(timeout=10) == 0, first.log_text()[-2000:]
        time.sleep(1.5)
        second = bench.start("daemon2", hil_command("run", "--config", str(cfg)))
        wait_for_line(second.log_path, "ready: buses up", timeout=90)
        time.sleep(settle)
        t_kill = time.monotonic()
        second.popen.send_signal(signal.SIGKILL)
        second.popen.wait(timeout=10)
        time.sleep(1.5)
        assert bench.terminate("plant") == 0
    plant_log = (tmp_path / "plant.log").read_text()
    events = brake_events(plant_log)
    log = read_state_log(tmp_path / "plant_log.csv")
    s_term, s_kill = sim_time(events, t_term), sim_time(events, t_kill)
    braked = [e for e in events if e[2] == "mass_drive_x, mass_drive_y, arm"]
    b_term = min(e[0] for e in braked if e[0] > s_term)
    b_kill = min(e[0] for e in braked if e[0] > s_kill)
    arm_term, qm_term = motion(log, s_term, s_term + 1.4)
    arm_kill, qm_kill = motion(log, s_kill, s_kill + 1.4)
    print(
        f"\nSIGTERM: brakes {b_term - s_term:.3f} s after the signal; over 1.4 s arm "
        f"{arm_term:.4f} rad, masses {qm_term * 100:.2f} cm"
        f"\nSIGKILL: brakes {b_kill - s_kill:.3f} s after the signal; over 1.4 s arm "
        f"{arm_kill:.4f} rad, masses {qm_kill * 100:.2f} cm"
    )
    # SIGTERM: the hold (0.3 s), then the heartbeat says stopping and the drives brake.
    assert 0.25 <= b_term - s_term <= 0.6
    # SIGKILL: the drives' command timeout (0.1 s) plus the brake's 20 ms engagement.
    assert 0.08 <= b_kill - s_kill <= 0.4
    assert arm_term < 0.02 and qm_term < 0.02
    assert arm_kill < 0.02 and qm_kill < 0.02
    # The restarted daemon released the brakes and actuated between the two stops.
    released = [e for e in events if e[2] == "released" and b_term < e[0] < s_kill]
    assert released
    log1 = first.log_text()
    assert "controlled stop: holding for 0.300 s" in log1
    assert "state holding -> stopping" in log1 and "state running -> holding" in log1
    assert np.all(np.isfinite(log.stack(("q1", "q2"))))
