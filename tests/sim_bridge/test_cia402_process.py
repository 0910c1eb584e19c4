"""The plant process on the CiA 402 profile: the project's master starts its emulated drives,
and in lockstep every SYNC after the first (which samples the initial state) is one step of the
plant, answered with the step's TPDOs."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import can
import canopen
import numpy as np
import pytest

from description.names import QM, QR
from description.params import SystemParams
from drivers.canopen.master import DRIVE_NAMES, Cia402Master, DriveConfig
from drivers.canopen.profile import Cia402State
from sim_bridge.cia402_process import Cia402PlantProcess
from sim_bridge.errors import PlantError
from sim_bridge.process import PlantSettings

IDS = {name: 2 + k for k, name in enumerate(DRIVE_NAMES)}
PERIOD = 0.005


def _settings(channel: str) -> PlantSettings:
    return PlantSettings(
        params=SystemParams(),
        period=PERIOD,
        mode="lockstep",
        duration=None,
        initial_q=(0.05, 0.0, *(0.0,) * 10),
        can_interface="virtual",
        can_channel=channel,
        mavlink_url="udpout:127.0.0.1:14997",
        lockstep_resend_s=0.05,
    )


@pytest.fixture
def plant() -> Iterator[Cia402PlantProcess]:
    proc = Cia402PlantProcess(_settings("cia402-plant"), IDS)
    thread = threading.Thread(target=proc.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while proc._endpoint is None and time.monotonic() < deadline:
        time.sleep(0.01)
    yield proc
    proc.stop()
    thread.join(5)


def _period(master: Cia402Master, bus: can.BusABC, u: np.ndarray, enable: bool) -> None:
    """One period of the daemon's loop: heartbeat, RPDOs + SYNC, then its TPDOs."""
    for cob, data in [master.heartbeat(), *master.period(u.tolist(), enable)]:
        bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
    deadline = time.monotonic() + 2.0
    while not master.complete() and time.monotonic() < deadline:
        msg = bus.recv(0.05)
        if msg is not None:
            master.feed(msg.arbitration_id, bytes(msg.data), time.monotonic())
    assert master.complete(), "the plant did not answer the SYNC"


def test_each_sync_is_one_step_answered_with_its_tpdos(plant: Cia402PlantProcess) -> None:
    net = canopen.Network()
    net.connect(interface="virtual", channel="cia402-plant")
    master = Cia402Master([DriveConfig(n, i) for n, i in IDS.items()])
    try:
        master.start(net, timeout=1.0)
    finally:
        net.disconnect()  # the loop reads its own connection
    bus = can.Bus(interface="virtual", channel="cia402-plant")
    try:
        assert all(d.state == Cia402State.SWITCHED_ON for d in plant.drives.drives)
        assert plant.stats.steps == 0  # start-up (NMT, SDO) moves no physics
        u = np.zeros(10)
        u[1] = 20.0  # the x mass pushed with 20 N
        # the first SYNC samples the initial state (no step), each one after it is a step
        for _ in range(6):
            _period(master, bus, u, False)  # disabled: the brakes hold
        assert plant.stats.steps == 5
        assert plant.plant.time == pytest.approx(5 * PERIOD)
        for _ in range(40):
            _period(master, bus, u, True)
        assert plant.stats.steps == 45
        assert plant.plant.time == pytest.approx(45 * PERIOD)
        assert all(d.state == Cia402State.OPERATION_ENABLED for d in plant.drives.drives)
        assert not plant.drives.brakes().any()
        q, qd, effort = master.vectors()
        truth_q, truth_qd = np.zeros(12), np.zeros(12)
        plant.plant.read_state(truth_q, truth_qd)
        res = master.scaling("mass_x").si_per_increment
        np.testing.assert_allclose(q[1:3], truth_q[QM], atol=res)
        np.testing.assert_allclose(
            q[3:10], truth_q[QR], atol=master.scaling("arm_j1").si_per_increment
        )
        np.testing.assert_allclose(qd[1:3], truth_qd[QM], atol=res)
        assert q[0] == pytest.approx(truth_q[2], abs=master.scaling("yaw").si_per_increment)
        # the drives apply 20 N (0.01 N resolution): the mass accelerates from rest
        assert effort[1] == pytest.approx(20.0, abs=0.01)
        assert truth_qd[3] > 0.0
        # no fault; a heartbeat that a loaded machine delivers late is one until the next
        # arrives, so give the drives up to 2 s of periods to send it
        deadline = time.monotonic() + 2.0
        while master.faults(time.monotonic()) and time.monotonic() < deadline:
            _period(master, bus, u, True)
        assert master.faults(time.monotonic()) == {}
    finally:
        bus.shutdown()


def test_a_bad_eds_is_a_plant_error(tmp_path) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.eds"
    bad.write_text("[FileInfo]\nFileName=bad.eds\n")
    with pytest.raises(PlantError, match=r"bad\.eds"):
        Cia402PlantProcess(_settings("cia402-bad"), IDS, bad)
