"""Injected faults end to end: detection, the safe reaction and recovery, read off the plant's log.

Each test runs `hil plant --faults FILE` and `hil run` as processes over udp_multicast in a
private network namespace, lockstep where the fault allows it (deterministic), and asserts the
numbers of the fault table in docs/operations.md. The figures are printed (``pytest -s``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.faults import FaultEvent
from tests.e2e.faults_bench import converged, motion, run_faulty_chain, transitions

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

#: When the faults start in the lockstep scenario (the swing has mostly settled by then) [s].
T_FAULT = 20.0


def test_a_1s_imu_loss_holds_arm_and_masses_then_converges(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = write_config(mode="lockstep")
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
