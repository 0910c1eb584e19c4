"""The stop that holds, in real time: SIGTERM (controlled stop, then brakes), a restart, SIGKILL.

The daemon (the service's default law) runs against a real-time plant that is not its model,
with a noisy IMU (`tests.e2e.faults_bench.pin_law`); each signal goes out once the plant's
ground truth shows the arm near its target and at rest, and after each stop the plant runs on
for 1.5 s of simulated time (read from its ground truth as it is written): arm and masses must
be held where they were at the signal, and the brakes' engagement must cost the arm next to
nothing (the drives keep their torque until the brake holds). Bounds about twice the figures
measured (printed with ``pytest -s``). The brakes' log lines of the plant (with
their monotonic time, the same clock as this test's) map the signal's wall time onto the plant's
simulated time.
"""

from __future__ import annotations

import re
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from description.state_log import read_state_log
from hil.config import load_config
from hil.daemon.factory import build_controller
from hil.desk.chain import Bench, hil_command
from tests.e2e.faults_bench import ARM_COLS, QM_COLS, motion, pin_law
from tests.waiting import CsvTail, wait_for_text, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

BRAKE_LINE = re.compile(r"brakes at t = ([0-9.]+) s \(monotonic ([0-9.]+) s\): (.*)")
ALL_BRAKED = "mass_drive_x, mass_drive_y, arm"
#: The arm near its target and at rest [rad, rad/s], the masses slow [m/s]: a signal then tests
#: the stop, not a stop in mid-move ("near" is wider than the arm's settled error; at 3 cm/s
#: the masses' own speed made most of their motion after the stop).
ARM_TOL, ARM_RATE_TOL, MASS_RATE_TOL = 0.02, 2e-3, 0.01
#: Bounds over the 1.4 s after a stop [rad, m], and of one brake engagement [rad].
#: (measured: SIGTERM arm 0.32 mrad, masses 0.74 mm, its brake 0.05 mrad; SIGKILL 0.40-0.48
#: mrad, 1.30-1.33 mm, 0.23-0.26 mrad)
STOP_ARM, STOP_QM, BRAKE_ARM = 1e-3, 2.5e-3, 1e-3
#: Simulated time the plant runs on after a stop [s] (motion is judged over the first 1.4 s).
AFTER_STOP_S = 1.5


def brake_events(plant_log: str) -> list[tuple[float, float, str]]:
    """(simulated t, monotonic t, which) of every brake change the plant logged."""
    return [(float(a), float(b), c) for a, b, c in BRAKE_LINE.findall(plant_log)]


def sim_time(events: list[tuple[float, float, str]], wall: float) -> float:
    """The plant's simulated time at monotonic time `wall` (from the nearest logged event)."""
    t, m, _ = min(events, key=lambda e: abs(e[1] - wall))
    return t + (wall - m)


def on_target(truth: CsvTail, qr_des: np.ndarray) -> bool:
    """Whether the newest row of the plant's ground truth has the arm on `qr_des` (7,) [rad]
    and at rest, and the masses slow."""
    row = truth.update()
    if not row:
        return False
    arm = np.array([row[c] for c in ARM_COLS])
    arm_rate = np.array([row[f"{c}_dot"] for c in ARM_COLS])
    mass_rate = np.array([row[f"{c}_dot"] for c in QM_COLS])
    return bool(
        np.max(np.abs(arm - qr_des)) < ARM_TOL
        and np.max(np.abs(arm_rate)) < ARM_RATE_TOL
        and np.max(np.abs(mass_rate)) < MASS_RATE_TOL
    )


def wait_for_the_brakes_and_run_on(plant_log: Path, truth: CsvTail, after: int, wall: float) -> int:
    """Wait for the plant's brake line past offset `after` (the stop at monotonic `wall` [s]),
    then for `AFTER_STOP_S` more simulated seconds in its ground truth; returns the log offset."""
    end = wait_for_text(plant_log, ALL_BRAKED, timeout=20, after=after)
    s_stop = sim_time(brake_events(plant_log.read_text()), wall)
    wait_until(
        lambda: truth.update().get("t", 0.0) >= s_stop + AFTER_STOP_S,
        timeout=60,
        what=f"the plant's ground truth at t = {s_stop + AFTER_STOP_S:.2f} s",
    )
    return end


def test_sigterm_and_sigkill_leave_arm_and_masses_held_and_a_restart_resumes(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = pin_law(write_config(mode="realtime"))
    qr_des = build_controller(load_config(cfg)).targets.qr_des
    truth = CsvTail(tmp_path / "plant_log.csv")
    plant_log_path = tmp_path / "plant.log"
    with Bench(tmp_path, private_netns=True) as bench:
        bench.start("plant", hil_command("plant", "--config", str(cfg), "--out", str(tmp_path)))
        first = bench.start("daemon", hil_command("run", "--config", str(cfg)))
        wait_for_text(first.log_path, "ready: buses up", timeout=90)
        wait_until(lambda: on_target(truth, qr_des), 90, "the arm on its target and at rest")
        offset = len(plant_log_path.read_text())
        t_term = time.monotonic()
        first.popen.send_signal(signal.SIGTERM)
        assert first.popen.wait(timeout=10) == 0, first.log_text()[-2000:]
        offset = wait_for_the_brakes_and_run_on(plant_log_path, truth, offset, t_term)
        second = bench.start("daemon2", hil_command("run", "--config", str(cfg)))
        wait_for_text(second.log_path, "ready: buses up", timeout=90)
        offset = wait_for_text(plant_log_path, "released", timeout=30, after=offset)
        # actuating again: the masses move off where the brakes held them, then settle
        wait_until(
            lambda: not on_target(truth, qr_des), 30, "the restarted daemon moving the masses"
        )
        wait_until(lambda: on_target(truth, qr_des), 90, "the arm on its target and at rest")
        offset = len(plant_log_path.read_text())
        t_kill = time.monotonic()
        second.popen.send_signal(signal.SIGKILL)
        second.popen.wait(timeout=10)
        wait_for_the_brakes_and_run_on(plant_log_path, truth, offset, t_kill)
        assert bench.terminate("plant") == 0
    plant_log = (tmp_path / "plant.log").read_text()
    events = brake_events(plant_log)
    log = read_state_log(tmp_path / "plant_log.csv")
    s_term, s_kill = sim_time(events, t_term), sim_time(events, t_kill)
    braked = [e for e in events if e[2] == ALL_BRAKED]
    b_term = min(e[0] for e in braked if e[0] > s_term)
    b_kill = min(e[0] for e in braked if e[0] > s_kill)
    arm_term, qm_term = motion(log, s_term, s_term + 1.4)
    arm_kill, qm_kill = motion(log, s_kill, s_kill + 1.4)
    # one brake event: from a period before the stopping command to 0.5 s after the brake holds
    brake_term, _ = motion(log, b_term - 0.03, b_term + 0.5)
    brake_kill, _ = motion(log, b_kill - 0.03, b_kill + 0.5)
    print(
        f"\nSIGTERM: brakes {b_term - s_term:.3f} s after the signal; over 1.4 s arm "
        f"{arm_term * 1e3:.2f} mrad, masses {qm_term * 1e3:.2f} mm; the brake event arm "
        f"{brake_term * 1e3:.2f} mrad"
        f"\nSIGKILL: brakes {b_kill - s_kill:.3f} s after the signal; over 1.4 s arm "
        f"{arm_kill * 1e3:.2f} mrad, masses {qm_kill * 1e3:.2f} mm; the brake event arm "
        f"{brake_kill * 1e3:.2f} mrad"
    )
    # SIGTERM: the hold (0.3 s), then the heartbeat says stopping and the drives brake.
    assert 0.25 <= b_term - s_term <= 0.6
    # SIGKILL: the drives' command timeout (0.1 s) plus the brake's 20 ms engagement.
    assert 0.08 <= b_kill - s_kill <= 0.4
    assert arm_term < STOP_ARM and qm_term < STOP_QM
    assert arm_kill < STOP_ARM and qm_kill < STOP_QM
    assert brake_term < BRAKE_ARM and brake_kill < BRAKE_ARM
    # The restarted daemon released the brakes and actuated between the two stops.
    released = [e for e in events if e[2] == "released" and b_term < e[0] < s_kill]
    assert released
    log1 = first.log_text()
    assert "controlled stop: holding for 0.300 s" in log1
    assert "state holding -> stopping" in log1 and "state running -> holding" in log1
    assert np.all(np.isfinite(log.stack(("q1", "q2"))))
