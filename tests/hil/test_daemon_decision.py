"""The daemon's fault decision as pure functions: inputs' view -> state, faults and reaction."""

from __future__ import annotations

import logging
import math
import re
from dataclasses import replace

import msgspec
import pytest

from drivers.can.frames import Node
from hil.config import CanConfig, Config
from hil.daemon.decision import LockstepImuWait, classify, decide, inputs_view, reaction_for
from hil.daemon.lifecycle import State
from hil.daemon.policy import FAULT_NAMES, PolicyLimits, Reaction, base_name, react
from hil.daemon.safety import InputChecks, SafetyLimits, SafetyMonitor
from hil.daemon.sensors import SensorView
from hil.daemon.service import ControllerService
from tests.hil.test_daemon_unit import view

LIM = PolicyLimits(bridge_s=0.2, hold_timeout_s=10.0)
RULES = SafetyLimits(0.1, 0.1, 0.3, 0.35)


def faults_of(**kw: object) -> tuple[str, ...]:
    """The safety rules' faults for a view built with `kw`, at t = 100 s."""
    now = 100.0
    sample_fresh = bool(kw.pop("sample_fresh", False))
    return SafetyMonitor(RULES).evaluate(
        inputs_view(view(now, **kw), now, sample_fresh=sample_fresh)  # type: ignore[arg-type]
    )


def test_the_inputs_view_gives_each_input_its_age_and_the_rules_name_the_fault() -> None:
    v = inputs_view(view(100.0, imu_age=0.02, fb_age=0.03, hb_age=0.25), 100.0)
    assert v.imu_age == pytest.approx(0.02) and v.feedback_age == pytest.approx(0.03)
    assert v.node_ages["arm"] == pytest.approx(0.25)
    assert faults_of() == ()
    assert faults_of(imu_age=0.2) == ("imu_stale",)  # 0.1 s timeout
    assert faults_of(fb_age=0.2) == ("feedback_stale",)
    assert "node_lost:arm" in faults_of(hb_age=0.5)  # 0.3 s timeout
    assert faults_of(phi=(0.4, 0.0)) == ("tilt_limit",)  # 0.35 rad
    assert faults_of(estop=True) == ("estop",)
    # lockstep: a sample new by its sequence number is fresh whatever its wall-clock age
    assert faults_of(imu_age=5.0, fb_age=5.0, sample_fresh=True) == ()
    fresh = inputs_view(view(100.0, imu_age=5.0), 100.0, sample_fresh=True, imu_age=0.015)
    assert fresh.imu_age == 0.015 and fresh.feedback_age == 0.0


def test_classify_waits_at_start_up_and_faults_afterwards() -> None:
    assert classify(False, ("imu_stale",), had_data=True) == (State.STARTING, ())
    assert classify(True, (), had_data=False) == (State.RUNNING, ())
    # no data yet: missing inputs are waiting, not a fault
    waiting = classify(True, ("imu_stale", "node_lost:arm", "imu_stale"), had_data=False)
    assert waiting == (State.WAITING, ("imu_stale", "node_lost:arm"))
    # ... but anything else is a fault from the start, and a lost input is one once running
    assert classify(True, ("estop",), had_data=False) == (State.FAULT, ("estop",))
    assert classify(True, ("imu_stale",), had_data=True) == (State.FAULT, ("imu_stale",))


@pytest.mark.parametrize(
    ("state", "faults", "age", "stopping", "expected"),
    [
        (State.RUNNING, (), math.nan, False, Reaction.ACT),
        (State.FAULT, ("imu_stale",), 0.1, False, Reaction.BRIDGE),
        (State.FAULT, ("imu_stale",), 0.25, False, Reaction.HOLD),
        (State.FAULT, ("feedback_stale",), 0.25, False, Reaction.BRAKE),
        (State.FAULT, ("feedback_conflict:arm",), 0.0, False, Reaction.BRAKE),
        # the controlled stop: hold instead of acting or bridging, if positions are trusted
        (State.RUNNING, (), math.nan, True, Reaction.HOLD),
        (State.FAULT, ("imu_stale",), 0.1, True, Reaction.HOLD),
        (State.FAULT, ("feedback_stale",), 0.1, True, Reaction.BRAKE),
        # nothing actuates before the inputs were there
        (State.WAITING, ("imu_stale",), 0.0, False, Reaction.BRAKE),
        (State.STARTING, (), math.nan, False, Reaction.BRAKE),
    ],
)
def test_the_reaction_in_each_state(
    state: State, faults: tuple[str, ...], age: float, stopping: bool, expected: Reaction
) -> None:
    assert reaction_for(state, faults, age, LIM, stopping) == expected


def test_decide_is_classify_then_the_reaction() -> None:
    d = decide(True, ("imu_stale",), had_data=True, episode_age=0.3, limits=LIM)
    assert (d.state, d.faults, d.reaction) == (State.FAULT, ("imu_stale",), Reaction.HOLD)
    d = decide(True, (), had_data=True, episode_age=math.nan, limits=LIM, stopping=True)
    assert (d.state, d.reaction) == (State.RUNNING, Reaction.HOLD)
    longer = replace(LIM, hold_timeout_s=0.05)
    d = decide(True, ("imu_stale",), had_data=True, episode_age=0.3, limits=longer)
    assert d.reaction == Reaction.BRAKE  # the hold lasted its 0.05 s after the 0.2 s bridge


def test_a_lockstep_set_waits_its_own_grace_for_the_imu_even_when_its_seq_came_round_again() -> (
    None
):
    # 50 ms for the IMU message after a complete feedback set, 5 ms after a sample without one
    wait = LockstepImuWait(grace=0.05, grace_missing=0.005)
    assert wait.keep_waiting(seq=7, now=10.000, previous_had_imu=True)
    assert wait.keep_waiting(seq=7, now=10.049, previous_had_imu=True)
    assert not wait.keep_waiting(seq=7, now=10.051, previous_had_imu=True)  # answered without
    wait.answered()
    # 256 samples (1.28 s at 200 Hz) later the counter shows 7 again: a fresh 50 ms, not the
    # old set's wait (which would answer at once, without the IMU message on its way)
    assert wait.keep_waiting(seq=7, now=11.330, previous_had_imu=True)
    assert wait.keep_waiting(seq=7, now=11.370, previous_had_imu=True)
    # after a sample without its IMU message, the next waits 5 ms only
    wait.answered()
    assert wait.keep_waiting(seq=8, now=11.400, previous_had_imu=False)
    assert not wait.keep_waiting(seq=8, now=11.406, previous_had_imu=False)


# ---- the lost peers are named -------------------------------------------------------------


def node_view(now: float, ages: dict[Node, float]) -> SensorView:
    """A view whose feedback sets came from the nodes `ages` [s] ago (the others fresh)."""
    v = view(now)
    assert v.feedback is not None
    node_t = {n: now - ages.get(n, 0.0) for n in (Node.MASS_DRIVE_X, Node.MASS_DRIVE_Y, Node.ARM)}
    fb = replace(v.feedback, t_oldest=min(node_t.values()), node_t=node_t)
    return replace(v, feedback=fb)


def test_a_stale_feedback_names_its_node_and_keeps_its_reaction() -> None:
    rules = SafetyMonitor(RULES)
    now = 100.0
    # mass y silent for 0.15 s (> 0.1 s), the others fresh: the fault names mass_drive_y only
    faults = rules.evaluate(inputs_view(node_view(now, {Node.MASS_DRIVE_Y: 0.15}), now))
    assert faults == ("feedback_stale:mass_drive_y",)
    both = {Node.MASS_DRIVE_X: 0.2, Node.ARM: 0.5}
    assert rules.evaluate(inputs_view(node_view(now, both), now)) == (
        "feedback_stale:arm",
        "feedback_stale:mass_drive_x",
    )
    # 0.09 s is not stale; neither is any age for a lockstep sample new by its seq
    assert rules.evaluate(inputs_view(node_view(now, {Node.MASS_DRIVE_Y: 0.09}), now)) == ()
    fresh = inputs_view(node_view(now, {Node.ARM: 5.0}), now, sample_fresh=True)
    assert rules.evaluate(fresh) == ()
    # the policy reads the base name: bridged for 0.2 s, then braked (no hold without feedback)
    named = ("feedback_stale:mass_drive_y",)
    assert reaction_for(State.FAULT, named, 0.15, LIM) == Reaction.BRIDGE
    assert reaction_for(State.FAULT, named, 0.25, LIM) == Reaction.BRAKE
    assert reaction_for(State.FAULT, (*named, "imu_stale"), 0.1, LIM, True) == Reaction.BRAKE
    # ... and at start-up it is waiting, not a fault
    assert classify(True, named, had_data=False) == (State.WAITING, named)


def test_the_daemon_logs_the_stale_node(caplog: pytest.LogCaptureFixture) -> None:
    svc = ControllerService(
        msgspec.structs.replace(Config(), can=CanConfig(interface="virtual", channel="dec"))
    )
    svc._write = lambda u, enable, now: None  # type: ignore[method-assign]
    svc._publish = lambda *a: None  # type: ignore[method-assign]
    with caplog.at_level(logging.WARNING, logger="hil.lifecycle"):
        for k in range(120):  # 0.6 s at 200 Hz; mass y's feedback stops at 0.1 s
            t = k * 0.005
            ages = {Node.MASS_DRIVE_Y: max(0.0, t - 0.1)}
            svc.cycle(100.0 + t, t, node_view(100.0 + t, ages))
    assert svc.lifecycle.state == State.FAULT
    assert svc.lifecycle.faults == ("feedback_stale:mass_drive_y",)
    lines = [r.getMessage() for r in caplog.records]
    # stale 0.1 s after its last set, bridged 0.2 s: braked from 0.4 s on (one period's
    # steps: the rules are strict), the node named in the log line
    found = [
        re.match(r"state running -> fault: feedback_stale:mass_drive_y at t = ([0-9.]+) s$", m)
        for m in lines
    ]
    times = [float(m.group(1)) for m in found if m]
    assert len(times) == 1 and 0.4 <= times[0] <= 0.42, lines
    assert svc.counters()["brake_cycles"] >= 35


def test_a_lost_lockstep_plant_is_a_fault_that_brakes() -> None:
    # plant_lost: a named fault the policy knows, braked whatever else is active or how long
    assert "plant_lost" in FAULT_NAMES
    for others in ((), ("imu_stale",), ("node_lost:arm",)):
        faults = tuple(sorted({"plant_lost", *others}))
        for age in (0.0, 0.1, 5.0):
            assert react(faults, age, LIM) == Reaction.BRAKE
            assert reaction_for(State.FAULT, faults, age, LIM, stopping=True) == Reaction.BRAKE
    # a lost plant is a fault even before the first complete data (never "waiting")
    assert classify(True, ("plant_lost",), had_data=False) == (State.FAULT, ("plant_lost",))
    svc = ControllerService(
        msgspec.structs.replace(Config(), can=CanConfig(interface="virtual", channel="pl"))
    )
    now = 100.0
    assert svc.assess(view(now), now) == (State.RUNNING, ())
    svc.commander.plant_gone()
    state, faults = svc.assess(view(now, imu_age=1.0, fb_age=1.0, hb_age=1.0), now)
    assert state == State.FAULT and "plant_lost" in faults and "imu_stale" in faults
    reason = svc._reason(state, faults, 20.0)
    assert reason.startswith("plant_lost (no sample from the lockstep plant for 1 s), ")
    assert reason.endswith(" at t = 20.000 s")
    svc.commander.plant_back()
    assert svc.assess(view(now), now) == (State.RUNNING, ())


def test_every_name_the_rules_give_is_one_of_the_policys() -> None:
    now = 100.0
    checks = InputChecks(
        now=now,
        imu_repeats=200,
        imu_clock_jump=now,
        feedback_implausible={"arm": now},
        feedback_conflict={"arm": now},
        foreign_command={"arm": now},
    )
    everything = view(now, imu_age=1.0, fb_age=1.0, hb_age=1.0, phi=(0.5, 0.0), estop=True)
    found = SafetyMonitor(RULES).evaluate(replace(inputs_view(everything, now), checks=checks))
    # the rules' names and the daemon's own make up the policy's list, no more, no less
    daemon_own = {"fault_flapping", "controller_error", "operator_stop", "plant_lost"}
    # ... and the CiA 402 master's (drivers.canopen.master.Cia402Master.faults)
    daemon_own |= {"drive_emcy", "drive_fault", "pdo_missing", "drive_not_enabled"}
    assert {base_name(f) for f in found} | daemon_own == FAULT_NAMES
