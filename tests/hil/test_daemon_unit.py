"""The daemon without processes: its faults, input plausibility, notify, logs, estop latch."""

from __future__ import annotations

import logging
import socket
from dataclasses import replace
from pathlib import Path

import msgspec
import numpy as np
import pytest

from controller.robust import RobustDampingController
from drivers.can.assembly import FeedbackSample
from drivers.can.frames import EstopAction, EstopFrame, EstopReason, Node, NodeState
from drivers.mavlink.receiver import AttitudeSample
from hil.config import CanConfig, Config
from hil.daemon.estop import DaemonEstop
from hil.daemon.lifecycle import State
from hil.daemon.logs import JournalFormatter
from hil.daemon.notify import Notifier
from hil.daemon.safety import InputChecks, InputsView, SafetyLimits, SafetyMonitor
from hil.daemon.sensor_config import receiver_config
from hil.daemon.sensors import SensorView
from hil.daemon.service import ControllerService, assemble_state
from hil.errors import ConfigError


@pytest.fixture(scope="module")
def service() -> ControllerService:
    cfg = msgspec.structs.replace(Config(), can=CanConfig(interface="virtual", channel="unit"))
    return ControllerService(cfg)


def view(
    now: float,
    imu_age: float = 0.0,
    fb_age: float = 0.0,
    hb_age: float = 0.0,
    phi: tuple[float, float] = (0.0, 0.0),
    estop: bool = False,
) -> SensorView:
    imu = AttitudeSample(
        time_boot_s=1.0,
        received_monotonic=now - imu_age,
        angles=np.array([*phi, 0.0]),
        rates=np.zeros(3),
        kind="quaternion",
        system=1,
        component=200,
    )
    fb = FeedbackSample(
        qm=np.zeros(2),
        qm_dot=np.zeros(2),
        qm_force=np.zeros(2),
        qr=np.zeros(7),
        qr_dot=np.zeros(7),
        qr_tau=np.zeros(7),
        seq=3,
        node_seq={Node.ARM: 3},
        t_oldest=now - fb_age,
        t_newest=now - fb_age,
    )
    nodes = ("mass_drive_x", "mass_drive_y", "yaw_esc", "arm")
    return SensorView(
        can_open=True,
        imu_open=True,
        feedback=fb,
        feedback_completed=now,
        imu=imu,
        imu_count=1,
        node_seen={n: now - hb_age for n in nodes},
        node_states={n: "operational" for n in nodes},
        estop=estop,
    )


def test_state_is_assembled_from_imu_and_can(service: ControllerService) -> None:
    q, qdot = assemble_state(view(10.0, phi=(0.01, -0.02)))  # type: ignore[misc]
    assert q.shape == (12,) and qdot.shape == (12,)
    assert q[0] == 0.01 and q[1] == -0.02


def test_the_service_adds_its_own_faults_to_the_rules(service: ControllerService) -> None:
    now = 100.0
    assert service.assess(view(now), now) == (State.RUNNING, ())
    assert service.assess(view(now, imu_age=0.2), now) == (State.FAULT, ("imu_stale",))
    service.commands.stop_requested = True  # an operator stop (tests/hil/test_daemon_commands)
    assert service.assess(view(now), now) == (State.FAULT, ("operator_stop",))
    service.commands.stop_requested = False
    assert service.assess(view(now), now) == (State.RUNNING, ())


def test_an_operator_stop_is_one_fault_and_a_hardware_estop_stays_estop(
    service: ControllerService,
) -> None:
    now = 200.0
    service.commander.safety._recoveries.clear()
    # the operator's ESTOP frame latches the bus's e-stop: one cause, one name
    service.commands.stop_requested, service.commands.estop_before_stop = True, False
    assert service.assess(view(now, estop=True), now) == (State.FAULT, ("operator_stop",))
    # a hardware e-stop latched before the stop keeps its own name beside the stop
    service.commands.estop_before_stop = True
    assert service.assess(view(now, estop=True), now) == (
        State.FAULT,
        ("estop", "operator_stop"),
    )
    service.commands.stop_requested, service.commands.estop_before_stop = False, False
    assert service.assess(view(now, estop=True), now) == (State.FAULT, ("estop",))
    service.commander.safety._recoveries.clear()
    service.commander.safety._held = ()
    assert service.assess(view(now), now) == (State.RUNNING, ())


def test_notifier_speaks_the_sd_notify_protocol(tmp_path: Path) -> None:
    path = tmp_path / "n.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(1.0)
    n = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "2000000"})
    assert n.watchdog_interval == 2.0
    n.ready("running")
    assert sock.recv(100) == b"READY=1\nSTATUS=running"
    assert n.pet_watchdog(10.0) and not n.pet_watchdog(10.5) and n.pet_watchdog(11.0)
    assert sock.recv(100) == b"WATCHDOG=1" and sock.recv(100) == b"WATCHDOG=1"
    n.status("running")  # unchanged: not sent
    n.stopping()
    assert sock.recv(100) == b"STOPPING=1\nSTATUS=stopping"
    n.close()
    sock.close()
    # Without NOTIFY_SOCKET everything is a no-op, and a foreign WATCHDOG_PID is ignored.
    quiet = Notifier({"WATCHDOG_USEC": "1000", "WATCHDOG_PID": "1"})
    assert not quiet.enabled and quiet.watchdog_interval is None and not quiet.send("READY=1")


def test_journal_lines_carry_the_priority_and_no_timestamp() -> None:
    fmt = JournalFormatter("%(name)s: %(message)s")
    rec = logging.LogRecord("hil.daemon", logging.WARNING, __file__, 1, "late by %d ms", (7,), None)
    assert fmt.format(rec) == "<4>hil.daemon: late by 7 ms"


# ---- input plausibility and links (docs/operations.md "Input plausibility and links") -------


def inputs(checks: InputChecks) -> InputsView:
    nodes = ("mass_drive_x", "mass_drive_y", "yaw_esc", "arm")
    return InputsView(
        imu_age=0.0,
        feedback_age=0.0,
        node_ages={n: 0.0 for n in nodes},
        node_states={n: "operational" for n in nodes},
        estop=False,
        phi=np.zeros(2),
        checks=checks,
    )


LIMITS = SafetyLimits(0.1, 0.1, 0.3, 0.35)  # defaults: 100 samples, 0.5 s, 3 per 10 s


def test_each_input_cause_has_its_own_fault_with_its_numbers() -> None:
    now = 50.0
    rules = SafetyMonitor(LIMITS)

    def faults(**kw: object) -> tuple[str, ...]:
        return rules._rules(inputs(InputChecks(now=now, **kw)))  # type: ignore[arg-type]

    assert faults() == ()
    assert faults(imu_repeats=98) == ()  # 99 identical samples in a row
    assert faults(imu_repeats=99) == ("imu_frozen",)  # the 100th (PX4's rule)
    assert faults(imu_clock_jump=now - 0.49) == ("imu_clock_jump",)
    assert faults(imu_clock_jump=now - 0.51) == ()  # held 0.5 s after the last jump
    assert faults(feedback_implausible={"mass_drive_x": now - 0.2}) == (
        "feedback_implausible:mass_drive_x",
    )
    assert faults(feedback_conflict={"arm": now}) == ("feedback_conflict:arm",)
    assert faults(foreign_command={"mass_drive_y": now - 0.5}) == ("foreign_command:mass_drive_y",)
    assert faults(foreign_command={"mass_drive_y": now - 0.6}) == ()


def test_recoveries_are_rate_limited_but_late_inputs_are_not() -> None:
    rules = SafetyMonitor(LIMITS)
    out = []
    for k in range(5):  # a fault at t = 2k, gone at 2k + 1
        t = 2.0 * k
        out.append(rules.evaluate(inputs(InputChecks(now=t, feedback_conflict={"arm": t}))))
        out.append(rules.evaluate(inputs(InputChecks(now=t + 1.0))))
    held = ("fault_flapping", "feedback_conflict:arm")
    assert out[1::2] == [(), (), (), held, held]  # recoveries at t = 1, 3, 5; then held
    # the oldest recovery (t = 1) leaves the 10 s window at t = 11
    assert rules.evaluate(inputs(InputChecks(now=10.9))) != ()
    assert rules.evaluate(inputs(InputChecks(now=11.1))) == ()
    # a storm of late inputs alone (bridged by the policy) is never held
    late = SafetyMonitor(LIMITS)
    for k in range(20):
        stale = replace(inputs(InputChecks(now=0.1 * k)), imu_age=0.2)
        assert late.evaluate(stale) == ("imu_stale",)
        assert late.evaluate(inputs(InputChecks(now=0.1 * k + 0.05))) == ()


def test_daemon_estop_latch_needs_the_operator() -> None:
    t = [0.0]
    latch = DaemonEstop(lambda: t[0])
    clear = EstopFrame(Node.CONTROLLER, EstopAction.CLEAR, EstopReason.OPERATOR, 1)
    stop = EstopFrame(Node.ARM, EstopAction.STOP, EstopReason.SENSOR_STALE, 1)
    assert not latch.feed(clear) and latch.clears_ignored == 1
    assert latch.feed(stop) and latch.source == "estop frame from ARM"
    assert latch.feed(clear) and latch.clears_ignored == 2  # a clear on the bus: still stopped
    latch.operator_resume()
    assert not latch.latched
    t[0] = 0.2  # within 0.25 s of the resume: an estop heartbeat is the nodes' old state
    latch.node_state(Node.ARM, NodeState.ESTOP)
    assert not latch.latched
    t[0] = 0.3
    latch.node_state(Node.ARM, NodeState.ESTOP)  # a spoofed or real estop heartbeat latches
    assert latch.latched and latch.source == "heartbeat of arm"
    for _ in range(50):  # 50 Hz of spoofed heartbeats: one stop, no flapping
        latch.node_state(Node.ARM, NodeState.OPERATIONAL)
    assert latch.latched and latch.stops == 2


def test_applied_effort_must_match_a_recent_command(service: ControllerService) -> None:
    hub = service.hub
    now = hub.clock()
    u = np.zeros(10)
    u[1] = 5.0  # our few newtons on the x mass
    hub.drive.foreign.commands.append(now, u)

    def fb(force_x: float, tau1: float = 0.0) -> FeedbackSample:
        sample = view(now).feedback
        assert sample is not None
        return replace(sample, qm_force=np.array([force_x, 0.0]), qr_tau=np.array([tau1, *[0] * 6]))

    assert not hub.drive.foreign.check(Node.MASS_DRIVE_X, fb(5.0), now)
    assert not hub.drive.foreign.check(Node.MASS_DRIVE_X, fb(0.0), now)  # stopped or braking
    assert not hub.drive.foreign.check(Node.MASS_DRIVE_X, fb(6.2), now)  # 1 N + 5 %
    assert hub.drive.foreign.check(Node.MASS_DRIVE_X, fb(100.0), now)  # a foreign 100 N
    assert hub.drive.foreign.check(Node.MASS_DRIVE_X, fb(-2.0), now)  # the other way
    assert hub.drive.foreign.check(Node.ARM, fb(5.0, tau1=20.0), now)
    # no command in the last 0.25 s (a lockstep plant holding its step, a stalled loop): the
    # last 8 commands count
    assert not hub.drive.foreign.check(Node.MASS_DRIVE_X, fb(5.0), now + 0.3)
    assert hub.drive.foreign.check(Node.MASS_DRIVE_X, fb(100.0), now + 0.3)
    for k in range(10):  # newer commands in the window: the 5 N one no longer counts
        hub.drive.foreign.commands.append(now + 0.3 + 0.005 * k, np.zeros(10))
    assert hub.drive.foreign.check(Node.MASS_DRIVE_X, fb(5.0), now + 0.36)


def test_after_a_feedback_gap_the_effort_of_the_command_held_through_it_is_ours(
    service: ControllerService,
) -> None:
    """A plant that stalled 0.4 s reports, in its first set after it, the 59 N m it held; the
    daemon meanwhile braked (zeros for more than the 0.25 s window): not a foreign command."""
    hub = service.hub
    t0 = hub.clock() + 1000.0
    hold = np.zeros(10)
    hold[4] = 59.2  # tau2 holding the arm up
    hub.drive.foreign.commands.append(t0, hold)

    def fb(tau2: float) -> FeedbackSample:
        sample = view(t0).feedback
        assert sample is not None
        return replace(sample, qr_tau=np.array([0.0, tau2, *[0.0] * 5]))

    assert not hub.drive.foreign.check(Node.ARM, fb(59.2), t0 + 0.005)
    for k in range(80):  # the stall: the daemon bridges, then brakes (zeros) for 0.4 s
        hub.drive.foreign.commands.append(t0 + 0.01 + 0.005 * k, np.zeros(10))
    assert not hub.drive.foreign.check(Node.ARM, fb(59.2), t0 + 0.41)  # the held command
    assert hub.drive.foreign.check(Node.ARM, fb(150.0), t0 + 0.415)  # never ours
    # the next set, 5 ms later: only the last 0.255 s count, all zeros: 59 N m is foreign now
    assert hub.drive.foreign.check(Node.ARM, fb(59.2), t0 + 0.42)


def test_one_nodes_old_feedback_is_stale_even_when_the_others_are_new(
    service: ControllerService,
) -> None:
    now = 200.0
    v = view(now)
    assert v.feedback is not None
    old = replace(v, feedback=replace(v.feedback, t_oldest=now - 2.0, t_newest=now))
    assert "feedback_stale" in service.assess(old, now)[1]


def test_mavlink_settings_fail_fast_and_never_show_the_key(tmp_path: Path) -> None:
    key = tmp_path / "imu.key"
    key.write_text("00" * 31 + "zz\n")
    key.chmod(0o600)
    mavlink = msgspec.structs.replace(Config().mavlink, signing_key_file=str(key))
    cfg = msgspec.structs.replace(Config(), mavlink=mavlink)
    with pytest.raises(ConfigError, match=r"mavlink: MAVLink signing key .* 64 hex digits") as e:
        receiver_config(cfg)
    assert "zz" not in str(e.value)
    key.write_text("ab" * 32)
    rc = receiver_config(cfg)
    assert rc.signing_key == bytes.fromhex("ab" * 32) and "abab" not in repr(rc)


def test_the_robust_laws_clamps_and_the_flapping_limit_are_counted(
    service: ControllerService,
) -> None:
    """The default law's own clamps (stroke, integral) and modes appear among the daemon's
    counters (status, exit line), beside the rate limit's refused recoveries."""
    c = service.counters()
    for name in (
        "robust_stroke_limited",
        "robust_integral_clamped",
        "robust_swing_steps",
        "robust_observer_restarts",
        "fault_flapping_cycles",
    ):
        assert c[name] == 0  # a fresh daemon: nothing clamped, no swing, no restart, no flap
    law = service.controller
    assert isinstance(law, RobustDampingController)
    q = np.zeros(12)
    q[0] = 0.3  # a large roll (0.3 rad, 3 m of CoM), and the swing estimate already there:
    law.swing_gate.h[0] = [3.0, 0.0]  # the swing mode, every step
    for k in range(20):
        law.update(0.005 * k, 0.005, q, np.zeros(12))
    assert service.counters()["robust_swing_steps"] == 20
    law.integral[0] = 1e3  # yaw: far beyond what the integral may command: clamped
    law.update(0.1, 0.005, np.zeros(12), np.zeros(12))
    law.update(5.0, 0.005, np.zeros(12), np.zeros(12))  # a gap of 4.9 s: the observer restarts
    after = service.counters()
    assert after["robust_integral_clamped"] == 2 and after["robust_observer_restarts"] == 1
    assert after["fault_flapping_cycles"] == 0
