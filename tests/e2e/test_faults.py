"""Injected faults end to end: detection, the safe reaction and recovery, read off the plant's log.

Each test runs `hil plant --faults FILE` and `hil run` as processes over udp_multicast in a
private network namespace, lockstep where the fault allows it (deterministic), with the
service's default law on the demo's plant, which is not the controller's model, and its noisy,
biased IMU (`tests.e2e.faults_bench.pin_law`), and asserts the numbers of the fault table in
docs/operations.md: each bound about twice the measured figure, each detection required. The
figures are printed (``pytest -s``); convergence is judged against the plant's true balancing
point.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.faults import FaultEvent
from tests.e2e.faults_bench import (
    ARM_COLS,
    QM_COLS,
    converged,
    motion,
    pin_law,
    run_faulty_chain,
    transitions,
    true_targets,
    window,
)
from tests.e2e.faults_bench import Chain as Run

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

#: When the faults start in the lockstep scenario (the swing has mostly settled by then) [s].
T_FAULT = 20.0
#: Bounds, about twice the figures measured (printed by each test) [rad, m].
B = {
    "imu_loss_arm": 4e-3,  # measured 0.8 mrad over the loss, 0.5 during the hold
    "imu_loss_qm": 5e-3,  # 0.4 mm, 0.2 mm
    "gust_tilt": 1e-3,  # 0.43 mrad
    "payload_sag": 0.09,  # 0.043 rad (joint 2, before the arm's observer takes the weight over)
    "payload_arm_end": 0.003,  # 0.4 mrad 20 s after the pick-up
    "payload_tilt": 0.027,  # 14.7 mrad (the swing mode's stroke tilts the platform)
    "payload_qm_peak": 0.78,  # 0.750 m, the end stops at 0.8 m
    "heartbeat_arm": 5e-3,  # 1.2 mrad
    "heartbeat_qm": 2e-3,  # 0.2 mm
    "frozen_arm": 4e-3,  # 0.5 mrad over the freeze (0.5 s of it on the frozen attitude)
    "frozen_qm": 0.016,  # 0.5 mm (7.9 mm before the arm's disturbance observer)
    "frozen_hold_arm": 2e-3,  # 0.48 mrad during the hold
    "frozen_hold_qm": 3e-3,  # 0.22 mm
    "bias_roll": (3e-3, 0.013),  # 6.5 mrad: the 5 mrad step, the IMU's own bias, the masses
    "corrupt_arm": 5e-3,  # real time: 1.8 mrad
    "corrupt_qm": 5e-3,  # 0.9 mm
    "sender_arm": 2e-3,  # real time: 0.4 mrad
    "sender_qm": 2e-3,  # 0.3 mm
}
#: The last 10 s of a 45 s lockstep run, about twice an unfaulted run's [rad, m].
#: (measured: tilt 0.49 mrad, |x_c| 0.97 mm, masses 21 mm from the true balancing point, arm
#: 2.2 mrad from its target)
CONVERGED = {"phi_max": 1e-3, "xc_max": 2e-3, "qm_err_max": 0.04, "qr_err_max": 5e-3}


def test_a_1s_imu_loss_holds_arm_and_masses_then_converges(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = pin_law(write_config(mode="lockstep"))
    run = run_faulty_chain(
        cfg,
        tmp_path,
        duration=45.0,
        events=(FaultEvent("imu_dropout", T_FAULT, 1.0),),
        wall_limit=300,
    )
    log = run.log
    moves = transitions(run.daemon_log)
    hold = [tr for tr in moves if tr[1] == "holding"]
    back = [tr for tr in moves if tr[0] == "holding" and tr[1] == "running"]
    assert hold and back, moves
    t_hold, t_back = hold[0][3], back[0][3]
    # Detection: stale after 0.1 s, bridged 0.2 s more, then the hold (one period of slack).
    assert T_FAULT + 0.3 <= t_hold <= T_FAULT + 0.3 + 0.011, t_hold
    assert "imu_stale" in hold[0][2]
    assert T_FAULT + 1.0 <= t_back <= T_FAULT + 1.0 + 0.011, t_back
    arm_all, qm_all = motion(log, T_FAULT, T_FAULT + 1.0)
    arm_hold, qm_hold = motion(log, t_hold, t_back)
    print(
        f"\nimu loss 1 s: hold at +{t_hold - T_FAULT:.3f} s, back at +{t_back - T_FAULT:.3f} s;"
        f" over the loss arm {arm_all:.4f} rad, masses {qm_all * 100:.2f} cm;"
        f" during the hold arm {arm_hold:.4f} rad, masses {qm_hold * 100:.2f} cm"
    )
    assert arm_all < B["imu_loss_arm"] and qm_all < B["imu_loss_qm"]
    assert arm_hold < B["imu_loss_arm"] and qm_hold < B["imu_loss_qm"]
    _assert_converged(cfg, run, "imu loss 1 s")
    assert np.all(np.isfinite(log.stack(("alpha", "beta"))))


def _run(
    tmp_path: Path, write_config: Callable[..., Path], *events: FaultEvent, duration: float = 45.0
) -> tuple[Path, Run]:
    cfg = pin_law(write_config(mode="lockstep"))
    return cfg, run_faulty_chain(cfg, tmp_path, duration, tuple(events), wall_limit=300)


def _counters(daemon_log: str) -> dict[str, int]:
    line = [ln for ln in daemon_log.splitlines() if "counters:" in ln][-1]
    pairs = (kv.split("=") for kv in line.split("counters:")[1].split())
    return {k: int(v) for k, v in pairs}


def _assert_converged(cfg: Path, run: Run, what: str) -> dict[str, float]:
    """The last 10 s against the plant's truth: about twice what an unfaulted run of the same
    45 s measures (the masses are still on their way to the true balancing point, and the IMU's
    0.2 mrad bias alone puts it 9 mm away)."""
    fig = converged(cfg, run.log)
    print(f"{what}: final 10 s {', '.join(f'{k} {v:.2e}' for k, v in fig.items())}")
    assert fig["phi_max"] < CONVERGED["phi_max"] and fig["xc_max"] < CONVERGED["xc_max"]
    assert fig["qm_err_max"] < CONVERGED["qm_err_max"]
    assert fig["qr_err_max"] < CONVERGED["qr_err_max"]
    return fig


@pytest.mark.long
def test_a_gust_is_damped_without_a_fault(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    # A short gust. The proposed law does not recover from a long one: 8 N for 2 s (or 2 N for
    # 1 s, offline) leaves the masses on their end stops and the platform tilted 0.056 rad
    # (docs/operations.md, known limits), so the soak's gusts are short as well.
    gust = FaultEvent("gust", T_FAULT, 0.2, force=(0.5, -0.3, 0.0), torque=(0.0, 0.0, 0.5))
    cfg, run = _run(tmp_path, write_config, gust)
    m = window(run.log, T_FAULT, T_FAULT + 10.0)
    tilt = float(np.max(np.abs(run.log.stack(("alpha", "beta"))[m])))
    print(f"\ngust 0.5/-0.3 N, 0.5 N m for 0.2 s: largest tilt {tilt:.4f} rad")
    assert not [tr for tr in transitions(run.daemon_log) if tr[1] != "running"]
    assert B["gust_tilt"] / 4 < tilt < B["gust_tilt"]
    _assert_converged(cfg, run, "gust")


@pytest.mark.long
def test_a_payload_picked_up_at_the_flange_is_carried_without_a_fault(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg, run = _run(tmp_path, write_config, FaultEvent("payload", T_FAULT, mass=1.0))
    log = run.log
    after = window(log, T_FAULT, log.t[-1])
    tg = true_targets(cfg)
    arm_err = np.abs(log.stack(ARM_COLS) - tg.qr_des)
    tilt = np.abs(log.stack(("alpha", "beta")))
    qm_peak = float(np.max(np.abs(log.stack(QM_COLS)[after])))
    end = window(log, log.t[-1] - 5.0, log.t[-1])
    fig = converged(cfg, log, window_s=5.0)
    print(
        f"\npayload +1 kg at the flange: arm sagged {arm_err[after].max():.3f} rad, "
        f"{arm_err[end].max() * 1e3:.1f} mrad off its target 20 s later; largest tilt "
        f"{tilt[after].max() * 1e3:.2f} mrad, masses up to {qm_peak:.3f} m; last 5 s "
        + ", ".join(f"{k} {v:.2e}" for k, v in fig.items())
    )
    assert not [tr for tr in transitions(run.daemon_log) if tr[1] != "running"]
    # The arm's disturbance observer takes the payload's weight over; the swing its weight
    # starts is not damped yet 25 s later (docs/operations.md, the fault table), but nothing
    # runs away and the end stops are far.
    assert B["payload_sag"] / 4 < arm_err[after].max() < B["payload_sag"]
    assert arm_err[end].max() < B["payload_arm_end"]
    assert tilt[after].max() < B["payload_tilt"] and qm_peak < B["payload_qm_peak"]


@pytest.mark.long
def test_can_loss_and_delay_are_resent_without_a_fault(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg, run = _run(
        tmp_path,
        write_config,
        FaultEvent("can_loss", T_FAULT, 2.0, rate=0.01),
        FaultEvent("can_delay", T_FAULT + 5.0, 1.0, delay=0.003),
    )
    counters = _counters(run.daemon_log)
    lost = sum(int(n) for n in re.findall(r"frames_lost_(?:tx|rx)=(\d+)", run.plant_log))
    moves = transitions(run.daemon_log)
    print(
        f"\nCAN loss 1 %, delay 3 ms: {lost} frames lost, "
        f"resends {counters.get('lockstep_resends')}, {moves}"
    )
    # lockstep: a lost frame is a resend (the plant's or the daemon's), never a fault
    assert counters.get("lockstep_resends", 0) > 0
    assert not [tr for tr in moves if tr[1] != "running"]
    assert 30 < lost < 120  # 1 % of 2 s of frames both ways: measured 60
    _assert_converged(cfg, run, "CAN loss and delay")


def test_a_lost_heartbeat_holds_then_resumes(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg, run = _run(tmp_path, write_config, FaultEvent("heartbeat_loss", T_FAULT, 2.0, node="ARM"))
    moves = transitions(run.daemon_log)
    hold = [tr for tr in moves if tr[1] == "holding"]
    back = [tr for tr in moves if tr[0] == "holding" and tr[1] == "running"]
    print(f"\nARM heartbeat lost 2 s: state changes {moves}")
    assert hold and "node_lost:arm" in hold[0][2] and back
    # node heartbeats are judged on the wall clock (0.3 s), the bridge on controller time
    assert hold[0][3] > T_FAULT + 0.2 and back[0][3] < T_FAULT + 2.0 + 2.0
    arm, qm = motion(run.log, hold[0][3], back[0][3])
    print(f"ARM heartbeat lost: during the hold arm {arm:.4f} rad, masses {qm * 100:.2f} cm")
    assert arm < B["heartbeat_arm"] and qm < B["heartbeat_qm"]
    _assert_converged(cfg, run, "heartbeat loss")


def test_a_frozen_imu_is_held_when_detected(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg, run = _run(tmp_path, write_config, FaultEvent("imu_freeze", T_FAULT, 1.0))
    moves = transitions(run.daemon_log)
    frozen = [tr for tr in moves if "imu_frozen" in tr[2]]
    arm, qm = motion(run.log, T_FAULT, T_FAULT + 1.0)
    detected = f"detected after {frozen[0][3] - T_FAULT:.3f} s" if frozen else "not detected"
    print(f"\nfrozen IMU 1 s: {detected}; arm {arm:.4f} rad, masses {qm * 100:.2f} cm over it")
    # the rule of hil/daemon/safety.py: 100 identical samples, 0.5 s at 200 Hz
    assert frozen, moves
    assert frozen[0][1] == "holding"
    assert T_FAULT + 0.49 <= frozen[0][3] <= T_FAULT + 0.51
    held = [tr for tr in moves if tr[0] == "holding" and tr[1] == "running"]
    assert held and T_FAULT + 1.0 <= held[0][3] <= T_FAULT + 1.02, moves
    arm_hold, qm_hold = motion(run.log, frozen[0][3], held[0][3])
    print(
        f"frozen IMU: during the hold arm {arm_hold * 1e3:.2f} mrad, masses {qm_hold * 1e3:.2f} mm"
    )
    assert arm < B["frozen_arm"] and qm < B["frozen_qm"]
    assert arm_hold < B["frozen_hold_arm"] and qm_hold < B["frozen_hold_qm"]
    _assert_converged(cfg, run, "frozen IMU")


@pytest.mark.long
def test_an_imu_bias_step_tilts_the_platform_by_the_bias(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    bias = FaultEvent("imu_bias", T_FAULT, bias=(0.005, 0.0, 0.0))
    _cfg, run = _run(tmp_path, write_config, bias)
    m = window(run.log, run.log.t[-1] - 5.0, run.log.t[-1])
    alpha = float(np.mean(run.log["alpha"][m]))
    print(f"\nIMU roll bias 5 mrad: true roll at the end {alpha * 1e3:.2f} mrad")
    # Undetectable with one attitude sensor: the law levels the measured attitude, so the
    # platform ends tilted by the bias (the demo IMU's own 0.2 mrad included). No fault,
    # nothing runs away.
    assert not [tr for tr in transitions(run.daemon_log) if tr[1] != "running"]
    lo, hi = B["bias_roll"]
    assert lo < abs(alpha) < hi


def _realtime(
    tmp_path: Path, write_config: Callable[..., Path], *events: FaultEvent, duration: float = 25.0
) -> Run:
    cfg = pin_law(write_config(mode="realtime"))
    return run_faulty_chain(cfg, tmp_path, duration, tuple(events), wall_limit=duration + 90)


@pytest.mark.long
def test_corrupted_feedback_is_rejected_or_braked_then_resumed(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    # Real time, as on the platform (the frame timing is part of what the rules see); lockstep
    # answers a refused set too and runs on (tests/e2e/test_chain.py,
    # test_lockstep_runs_on_when_the_daemon_refuses_feedback_sets).
    run = _realtime(tmp_path, write_config, FaultEvent("can_corrupt", 12.0, 2.0, rate=0.02))
    counters = _counters(run.daemon_log)
    moves = transitions(run.daemon_log)
    bad = {
        k: v
        for k, v in counters.items()
        if v and k.startswith(("can_out", "can_conf", "feedback_impl"))
    }
    print(f"\ncorrupted feedback 2 %: daemon saw {bad}; state changes {moves}")
    arm, qm = motion(run.log, 12.0, 14.5)
    print(f"corrupted feedback: arm {arm:.4f} rad, masses {qm * 100:.2f} cm over it")
    assert bad and moves and any(tr[1] == "fault" for tr in moves), moves
    assert arm < B["corrupt_arm"] and qm < B["corrupt_qm"]
    before_end = [tr for tr in moves if tr[3] < 24.0]  # the plant stops at 25 s
    assert before_end[-1][1] == "running"


@pytest.mark.long
def test_a_second_sender_of_arm_feedback(tmp_path: Path, write_config: Callable[..., Path]) -> None:
    forger = FaultEvent("second_sender", 12.0, 1.0, node="ARM", offset=0.05)
    run = _realtime(tmp_path, write_config, forger)
    moves = transitions(run.daemon_log)
    conflict = [tr for tr in moves if "feedback_conflict" in tr[2]]
    arm, qm = motion(run.log, 12.0, 13.5)
    detected = "detected (feedback_conflict:arm)" if conflict else "not detected"
    print(f"\nsecond ARM sender 1 s: {detected}; arm {arm:.4f} rad, masses {qm * 100:.2f} cm")
    print(f"second ARM sender: state changes {moves}")
    # the rule of hil/daemon/safety.py: a repeated seq with another payload
    assert conflict and conflict[0][1] == "fault", moves
    assert 11.0 < conflict[0][3] < 13.5  # the daemon's own clock: started about with the plant
    assert arm < B["sender_arm"] and qm < B["sender_qm"]
    before_end = [tr for tr in moves if tr[3] < 24.0]  # the plant stops at 25 s
    assert before_end[-1][1] == "running"
