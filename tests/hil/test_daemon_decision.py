"""The daemon's fault decision as pure functions: inputs' view -> state, faults and reaction."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from hil.daemon.decision import LockstepImuWait, classify, decide, inputs_view, reaction_for
from hil.daemon.lifecycle import State
from hil.daemon.policy import PolicyLimits, Reaction
from hil.daemon.safety import SafetyLimits, SafetyMonitor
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
