"""The fault reaction policy and the gravity-compensated hold, without processes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from msgspec.structs import replace

from controller.dynamics import PlatformDynamics
from controller.hold import GravityHold
from description.params import SystemParams
from hil.config import CanConfig, Config
from hil.daemon.lifecycle import State
from hil.daemon.policy import FAULT_NAMES, FaultEpisode, PolicyLimits, Reaction, base_name, react
from hil.daemon.service import ControllerService
from sim_bridge.plant import MujocoPlant
from tests.hil.test_daemon_unit import view

LIM = PolicyLimits(bridge_s=0.2, hold_timeout_s=10.0)


@pytest.mark.parametrize(
    ("faults", "age", "expected"),
    [
        ((), math.nan, Reaction.ACT),
        (("imu_stale",), 0.0, Reaction.BRIDGE),
        (("feedback_stale", "imu_stale"), 0.2, Reaction.BRIDGE),
        (("node_lost:arm",), 0.1, Reaction.BRIDGE),
        (("imu_stale",), 0.21, Reaction.HOLD),
        (("node_lost:arm",), 0.3, Reaction.HOLD),
        (("imu_frozen",), 0.0, Reaction.HOLD),
        (("tilt_limit",), 5.0, Reaction.HOLD),
        (("imu_stale",), 10.3, Reaction.BRAKE),
        (("feedback_stale",), 0.3, Reaction.BRAKE),
        (("estop",), 0.0, Reaction.BRAKE),
        (("operator_stop",), 0.0, Reaction.BRAKE),
        (("controller_error",), 0.0, Reaction.BRAKE),
        (("feedback_conflict:arm",), 0.0, Reaction.BRAKE),
        (("imu_stale", "estop"), 0.0, Reaction.BRAKE),
        (("some_new_rule",), 0.0, Reaction.BRAKE),
    ],
)
def test_reaction(faults: tuple[str, ...], age: float, expected: Reaction) -> None:
    assert react(faults, age, LIM) == expected


def test_episode_age() -> None:
    ep = FaultEpisode()
    assert math.isnan(ep.age(False, 1.0))
    assert ep.age(True, 2.0) == 0.0 and ep.age(True, 2.5) == 0.5
    assert math.isnan(ep.age(False, 3.0)) and ep.age(True, 4.0) == 0.0 and ep.count == 2


def test_the_hold_keeps_the_arm_and_masses_where_they_were_in_the_plant() -> None:
    params = SystemParams()
    dyn = PlatformDynamics(params)
    plant = MujocoPlant(params)
    q0 = np.array([0.04, -0.02, 0.1, 0.3, -0.2, np.pi / 4, np.pi / 2, 0.2, -0.3, 0, 0.1, 0])
    qd0 = np.zeros(12)
    qd0[5:7] = 0.2  # the arm still moving when the hold begins
    plant.reset(q0, qd0)
    hold = GravityHold(dyn, plant.actuator_limits())
    hold.capture(q0)
    for k in range(600):  # 3 s at 200 Hz; the IMU lost for the second half
        fresh = k < 300
        u = hold.update(plant.q(), plant.qdot(), attitude_fresh=fresh)
        plant.apply(u)
        plant.step(5)
    drift = np.abs(plant.q() - q0)
    assert drift[3:5].max() < 5e-3 and drift[5:].max() < 0.02
    assert u[0] == 0.0  # no yaw torque without a fresh attitude


def test_the_loop_bridges_then_holds_then_resumes_on_a_lost_imu() -> None:
    svc = ControllerService(replace(Config(), can=CanConfig(interface="virtual", channel="pol")))
    sent: list[tuple[bool, float]] = []
    svc._write = lambda u, enable, now: sent.append((enable, float(abs(u).sum())))  # type: ignore[method-assign]
    svc._publish = lambda *a: None  # type: ignore[method-assign]
    states = []
    for k in range(200):  # 1 s at 200 Hz; the IMU silent from 0.25 s to 0.75 s
        t = k * 0.005
        age = 0.0 if t < 0.25 or t >= 0.75 else t - 0.25
        svc.cycle(100.0 + t, t, view(100.0 + t, imu_age=age))
        states.append(svc.lifecycle.state)
    first_hold = states.index(State.HOLDING)
    assert states[:first_hold] == [State.RUNNING] * first_hold
    # stale after 0.1 s, bridged 0.2 s more: the hold begins 0.3 s after the last sample
    assert first_hold * 0.005 == pytest.approx(0.25 + 0.3 + 0.005, abs=0.006)
    assert states[-1] == State.RUNNING and all(e for e, _ in sent)  # never disabled
    c = svc.counters()
    assert c["bridged_cycles"] > 30 and c["hold_episodes"] == 1 and c["brake_cycles"] == 0


# ---- docs/operations.md's table of fault names against the policy -------------------------

OPERATIONS_MD = Path(__file__).resolve().parents[2] / "docs" / "operations.md"


def _fault_names_table() -> dict[str, str]:
    """docs/operations.md's table "fault | reaction alone": {fault as written: reaction}."""
    text = OPERATIONS_MD.read_text(encoding="utf-8")
    start = text.index("| fault | reaction alone |")
    rows = {}
    for line in text[start:].splitlines()[2:]:
        if not line.startswith("|"):
            break
        name, reaction = (c.strip() for c in line.strip("|").split("|"))
        rows[name.strip("`")] = reaction
    return rows


def _alone(fault: str) -> str:
    """The policy's reaction to `fault` alone, in the table's words."""
    first = react((fault,), 0.0, LIM)
    later = react((fault,), LIM.bridge_s + 0.01, LIM)
    return f"bridge, then {later.value}" if first == Reaction.BRIDGE else first.value


def test_the_fault_names_in_operations_md_are_the_policys() -> None:
    rows = _fault_names_table()
    assert {base_name(f) for f in rows} == FAULT_NAMES
    for written, reaction in rows.items():
        fault = written.replace("<node>", "arm")  # the node leaves the reaction alone
        assert reaction == _alone(fault), written
        if "<node>" in written:
            assert _alone(base_name(fault)) == reaction
    # and the table says what matters: late inputs bridge, the positions decide hold or brake
    assert rows["plant_lost"] == "brake" and rows["feedback_stale:<node>"] == "bridge, then brake"
