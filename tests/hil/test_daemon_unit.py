"""The daemon's decisions without processes: lifecycle rules, operator commands, notify, logs."""

from __future__ import annotations

import logging
import socket
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from drivers.can.assembly import FeedbackSample
from drivers.can.frames import Node
from drivers.mavlink.receiver import AttitudeSample
from hil.config import CanConfig, Config
from hil.daemon.lifecycle import State
from hil.daemon.logs import JournalFormatter
from hil.daemon.notify import Notifier
from hil.daemon.sensors import SensorView
from hil.daemon.service import ControllerService, assemble_state


@pytest.fixture(scope="module")
def service() -> ControllerService:
    cfg = replace(Config(), can=CanConfig(interface="virtual", channel="unit"))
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


def test_safety_rules_decide_the_state(service: ControllerService) -> None:
    now = 100.0
    assert service._decide(view(now), now) == (State.RUNNING, ())
    state, faults = service._decide(view(now, imu_age=0.2), now)
    assert state == State.FAULT and faults == ("imu_stale",)
    assert service._decide(view(now, fb_age=0.2), now)[1] == ("feedback_stale",)
    assert "node_lost:arm" in service._decide(view(now, hb_age=0.5), now)[1]
    assert service._decide(view(now, phi=(0.4, 0.0)), now)[1] == ("tilt_limit",)
    assert service._decide(view(now, estop=True), now)[1] == ("estop",)
    # lockstep: a sample new by its sequence number is fresh whatever its age
    assert service._decide(view(now, imu_age=5.0, fb_age=5.0), now, sample_fresh=True)[0] == (
        State.RUNNING
    )


@dataclass
class Pending:
    op: str
    qr_des: tuple[float, ...] | None = None
    gamma_des: float | None = None
    answer: tuple[bool, str] | None = None

    def reply(self, accepted: bool, reason: str) -> None:
        self.answer = (accepted, reason)


def test_operator_commands(service: ControllerService) -> None:
    p = Pending("set_targets", gamma_des=0.3)
    service._apply_command(p)
    assert p.answer is not None and p.answer[0] and "q_m* = [-0.4269, 0.4269]" in p.answer[1]
    assert service.controller.targets.gamma_des == 0.3
    # An arm posture whose balance point lies beyond the rails is refused by the loop.
    short = ControllerService(
        replace(
            Config(),
            can=CanConfig(interface="virtual", channel="u2"),
            model=replace(Config().model, rail_travel=0.5),
        )
    )
    p = Pending("set_targets", qr_des=(0.0, 1.5707963, 0, 0, 0, 0, 0))
    short._apply_command(p)
    assert p.answer == (False, p.answer[1]) and "outside the rails (+-0.5 m)" in p.answer[1]
    assert short.controller.targets.qr_des[1] == pytest.approx(np.pi / 2)
    assert short.controller.targets.qr_des[0] == pytest.approx(np.pi / 4)  # unchanged
    # stop holds zero commands (fault operator_stop) until resume
    p = Pending("stop")
    service._apply_command(p)
    assert p.answer is not None and p.answer[0]
    assert "operator_stop" in service._decide(view(5.0), 5.0)[1]
    p = Pending("resume")
    service._apply_command(p)
    assert p.answer is not None and p.answer[0]
    assert service._decide(view(5.0), 5.0)[0] == State.RUNNING
    p = Pending("resume")
    service._apply_command(p)
    assert p.answer == (False, "not stopped")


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
