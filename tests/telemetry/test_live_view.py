"""The live view of ``hil telemetry``: stale streams, the short status, phases and events."""

from __future__ import annotations

import numpy as np
from telemetry_fake_loop import fake_snapshot

from hil.daemon.telemetry.snapshot import LifecycleEvent, lifecycle_message, state_message
from hil.operator.live import KEY_COUNTERS, STALE_AFTER_S, LiveView, event_line
from hil.telemetry.messages import SCHEMA_VERSION, Status


def _status(counters: dict[str, int]) -> Status:
    return Status(
        version=SCHEMA_VERSION,
        platform="p1",
        seq=0,
        wall_time=1.0,
        state="running",
        law="robust",
        faults=[],
        counters=counters,
        uptime=12.0,
        t=1.0,
        cycle=200,
        drops=0,
        event_drops=0,
        published={"state": 1},
        commands_enabled=False,
    )


def test_a_stream_that_stops_is_marked_stale_with_the_age_of_its_last_state() -> None:
    view = LiveView("p1", "tcp/127.0.0.1:7447")
    view.update(state_message(fake_snapshot(1.0, 200), "p1", 0, 1.0), now=100.0)
    assert view.stale(100.0 + STALE_AFTER_S) == ""
    assert "STALE" not in view.summary(101.0)
    view.update(_status({}), now=103.0)  # status still coming: the state is what counts
    assert view.stale(103.4) == "STALE: no state for 3.4 s"
    assert view.summary(103.4).startswith("p1: STALE: no state for 3.4 s;")
    assert "(STALE: no state for 3.4 s)" in view.render(103.4)[0]
    view.update(state_message(fake_snapshot(4.0, 800), "p1", 1, 4.0), now=104.0)
    assert view.stale(104.5) == "" and "STALE" not in view.render(104.5)[0]


def test_the_status_shows_key_counters_unless_all_are_asked_for() -> None:
    counters = {f"c{k:02d}": k for k in range(70)} | {"fault_episodes": 2, "saturations": 5}
    short = LiveView("p1", "x")
    short.update(_status(counters), now=1.0)
    line = next(s for s in short.render(1.0) if s.startswith("status"))
    assert "fault_episodes=2, saturations=5" in line and "c05" not in line
    assert line.endswith("(+70: --counters)")
    assert set(KEY_COUNTERS) >= {"fault_episodes", "saturations"}
    full = LiveView("p1", "x", all_counters=True)
    full.update(_status(counters), now=1.0)
    line = next(s for s in full.render(1.0) if s.startswith("status"))
    assert line.count("=") == 72 and "--counters" not in line


def test_the_view_shows_phases_the_laws_estimates_and_command_events() -> None:
    snap = fake_snapshot(
        2.0,
        400,
        yaw_phase="moving",
        yaw_progress=0.42,
        yaw_time_left=7.06,
        arm_phase="settled",
        arm_progress=1.0,
        arm_time_left=0.0,
        safe_to_manipulate=False,
        law_balance_offset=np.array([-0.007, 0.004]),
        law_balancing_point=np.array([-0.458, 0.444]),
        law_swing_amplitude=0.0012,
        law_swing_floor=0.0001,
        law_damping=False,
        law_swing_mode=False,
        law_carried_mass=0.997,
    )
    view = LiveView("p1", "x")
    view.update(state_message(snap, "p1", 0, 2.0), now=1.0)
    text = "\n".join(view.render(1.0))
    assert "yaw moving 42% 7.1 s left   arm settled   safe to manipulate: no" in text
    assert "balancing point -0.4580 +0.4440 m (model q_m* +0.0000 +0.0000 m)" in text
    assert "balance offset b -0.0070 +0.0040 m" in text
    assert "CoM swing 1.20 mm   coupling term off   swing mode off" in text
    assert "carried 1.00 kg" in text  # the weight the arm's observer reads at the flange
    old = LiveView("p1", "x")  # a state without them (an older daemon): unknown, not "no"
    old.update(state_message(fake_snapshot(2.0, 400), "p1", 0, 2.0), now=1.0)
    assert "yaw=- arm=- safe=-" in old.summary(1.0)
    assert not any(s.startswith("law ") for s in old.render(1.0))
    line = view.summary(1.0)
    assert "gamma_des=+0.0000 qr_des=[+0.000 +0.000 +0.000 +0.000 +0.000 +0.000 +0.000] rad" in line
    assert "yaw=moving 42% 7.1 s left arm=settled safe=no" in line
    ev = LifecycleEvent(
        3.0,
        "running",
        "running",
        (),
        "targets set: gamma_des 0.5000 rad",
        "targets",
        "set_targets",
        True,
    )
    line = event_line(lifecycle_message(ev, "p1", 0, 3.0))
    assert line == "t=3.000 s  targets set_targets: accepted  (targets set: gamma_des 0.5000 rad)"
    stop = LifecycleEvent(4.0, "fault", "running", ("operator_stop",), "operator_stop")
    assert "running -> fault  faults: operator_stop" in event_line(
        lifecycle_message(stop, "p1", 1, 4.0)
    )


def test_the_view_shows_the_identified_parameters_beside_the_models() -> None:
    snap = fake_snapshot(
        2.0,
        400,
        ident_wire_length=10.452,
        ident_wire_length_sigma=0.119,
        model_wire_length=10.0,
        ident_mass_share=[0.2236, 0.2221],
        ident_mass_share_sigma=[0.0033, 0.0033],
        model_mass_share=[0.2222, 0.2222],
        ident_offset=[0.0004, -0.0002],
        ident_samples=5976,
    )
    view = LiveView("p1", "x")
    view.update(state_message(snap, "p1", 0, 2.0), now=1.0)
    text = "\n".join(view.render(1.0))
    assert "ident   wire 10.452 +- 0.119 m (model 10.000 m)" in text
    assert "mass share 0.2236 +- 0.0033 0.2221 +- 0.0033 (model 0.2222 0.2222)" in text
    assert "CoM offset +0.40 -0.20 mm   samples 5976" in text
    plain = LiveView("p1", "x")  # without the identifier: no such line
    plain.update(state_message(fake_snapshot(2.0, 400), "p1", 0, 2.0), now=1.0)
    assert not any(s.startswith("ident ") for s in plain.render(1.0))
