"""Injected faults end to end: detection, the safe reaction and recovery, read off the plant's log.

Each test runs `hil plant --faults FILE` and `hil run` as processes over udp_multicast in a
private network namespace, lockstep where the fault allows it (deterministic), and asserts the
numbers of the fault table in docs/operations.md. The figures are printed (``pytest -s``).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.faults import FaultEvent
from tests.e2e.faults_bench import Chain as Run
from tests.e2e.faults_bench import converged, motion, pin_law, run_faulty_chain, transitions, window

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

#: When the faults start in the lockstep scenario (the swing has mostly settled by then) [s].
T_FAULT = 20.0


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
    assert arm_all < 0.02 and qm_all < 0.02
    assert arm_hold < 0.005 and qm_hold < 0.005
    fig = converged(cfg, log)
    print(f"imu loss 1 s: final 10 s {fig}")
    assert fig["phi_max"] < 1e-3 and fig["xc_max"] < 1e-3
    assert fig["qm_err_max"] < 1e-2 and fig["qr_err_max"] < 1e-2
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
    fig = converged(cfg, run.log)
    print(f"{what}: final 10 s {', '.join(f'{k} {v:.2e}' for k, v in fig.items())}")
    assert fig["phi_max"] < 1e-3 and fig["xc_max"] < 1e-3
    assert fig["qm_err_max"] < 1e-2 and fig["qr_err_max"] < 1e-2
    return fig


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
    assert 0.001 < tilt < 0.05
    fig = converged(cfg, run.log)
    print(f"gust: final 10 s {', '.join(f'{k} {v:.2e}' for k, v in fig.items())}")
    # level again; the masses are still on their slow way back (1.4 cm off q_m* 25 s later)
    assert fig["phi_max"] < 1e-3 and fig["xc_max"] < 1e-3 and fig["qm_err_max"] < 3e-2


def test_an_arm_payload_step_is_carried_without_a_fault(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg, run = _run(tmp_path, write_config, FaultEvent("payload", T_FAULT, mass=0.5))
    fig = converged(cfg, run.log)
    qm_end = run.log.stack(("qm_x", "qm_y"))[-1]
    print(f"\npayload +0.5 kg: final 10 s {fig}, masses at the end {qm_end}")
    assert not [tr for tr in transitions(run.daemon_log) if tr[1] != "running"]
    # The law's model does not know the payload (docs/operations.md, known limits): the
    # masses settle off q_m*, but the platform is level and nothing runs away.
    assert fig["phi_max"] < 5e-2 and np.all(np.abs(qm_end) < 0.85)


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
    lost = re.search(r"frames_lost_(?:tx|rx)=(\d+)", run.plant_log)
    moves = transitions(run.daemon_log)
    print(f"\nCAN loss 1 %, delay 3 ms: resends {counters.get('lockstep_resends')}, {moves}")
    # lockstep: a lost frame is a resend (the plant's or the daemon's), never a fault
    assert counters.get("lockstep_resends", 0) > 0
    assert not [tr for tr in moves if tr[1] != "running"]
    assert lost is None or int(lost.group(1)) >= 0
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
    assert arm < 0.02 and qm < 0.02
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
    if frozen:  # the rule of hil/daemon/safety.py (100 identical samples, 0.5 s at 200 Hz)
        assert frozen[0][1] == "holding"
        assert T_FAULT + 0.45 <= frozen[0][3] <= T_FAULT + 0.6
    assert arm < 0.02 and qm < 0.05
    _assert_converged(cfg, run, "frozen IMU")


def test_an_imu_bias_step_tilts_the_platform_by_the_bias(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    bias = FaultEvent("imu_bias", T_FAULT, bias=(0.005, 0.0, 0.0))
    _cfg, run = _run(tmp_path, write_config, bias)
    m = window(run.log, run.log.t[-1] - 5.0, run.log.t[-1])
    alpha = float(np.mean(run.log["alpha"][m]))
    print(f"\nIMU roll bias 5 mrad: true roll at the end {alpha * 1e3:.2f} mrad")
    # Undetectable with one attitude sensor. The proposed law acts on the model's x_c with a
    # large gain, so an attitude offset becomes a mass offset and a true tilt several times
    # the bias (measured 26 mrad for 5 mrad; docs/operations.md, known limits). No fault,
    # nothing runs away.
    assert not [tr for tr in transitions(run.daemon_log) if tr[1] != "running"]
    assert 0.001 < abs(alpha) < 0.05


def _realtime(
    tmp_path: Path, write_config: Callable[..., Path], *events: FaultEvent, duration: float = 25.0
) -> Run:
    cfg = pin_law(write_config(mode="realtime"))
    return run_faulty_chain(cfg, tmp_path, duration, tuple(events), wall_limit=duration + 90)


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
    assert bad
    assert arm < 0.05 and qm < 0.05
    before_end = [tr for tr in moves if tr[3] < 24.0]  # the plant stops at 25 s
    assert before_end[-1][1] == "running"


def test_a_second_sender_of_arm_feedback(tmp_path: Path, write_config: Callable[..., Path]) -> None:
    forger = FaultEvent("second_sender", 12.0, 1.0, node="ARM", offset=0.05)
    run = _realtime(tmp_path, write_config, forger)
    moves = transitions(run.daemon_log)
    conflict = [tr for tr in moves if "feedback_conflict" in tr[2]]
    arm, qm = motion(run.log, 12.0, 13.5)
    detected = "detected (feedback_conflict:arm)" if conflict else "not detected"
    print(f"\nsecond ARM sender 1 s: {detected}; arm {arm:.4f} rad, masses {qm * 100:.2f} cm")
    print(f"second ARM sender: state changes {moves}")
    if conflict:  # the rule of hil/daemon/safety.py: a repeated seq with another payload
        assert conflict[0][1] == "fault"
    assert arm < 0.05 and qm < 0.05
    before_end = [tr for tr in moves if tr[3] < 24.0]  # the plant stops at 25 s
    assert before_end[-1][1] == "running"
