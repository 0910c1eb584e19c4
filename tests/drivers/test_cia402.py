"""The CiA 402 profile: the master against canopen's own slaves, the emulated drives against
canopen's own BaseNode402 master, both against each other, the EDS checks and the log."""

from __future__ import annotations

import itertools
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import canopen
import numpy as np
import pytest
from canopen.profiles.p402 import BaseNode402

from drivers.canopen import profile as p
from drivers.canopen.master import DRIVE_NAMES, Cia402Master, DriveConfig, StartupError
from drivers.canopen.profile import Cia402State, EdsError
from sim_bridge.cia402_nodes import EMCY_HEARTBEAT, Cia402Drives

_channels = itertools.count()
IDS = {name: 0x20 + k for k, name in enumerate(DRIVE_NAMES)}


class SlavePump:
    """The emulated drives on their own virtual bus, served by a thread (the plant's loop
    in miniature): on SYNC they answer with a state whose positions are 0.1 * (index + 1)."""

    def __init__(self, channel: str, drives: Cia402Drives, heartbeat: float = 0.05) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.drives = drives
        self.heartbeat = heartbeat
        self.applied: list[np.ndarray] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _send(self, frames: list[tuple[int, bytes]]) -> None:
        for cob, data in frames:
            self.bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))

    def _run(self) -> None:
        q = 0.1 * (np.arange(10) + 1)
        while not self._stop.is_set():
            msg = self.bus.recv(0.005)
            now = time.monotonic()
            if msg is not None and self.drives.feed(msg.arbitration_id, bytes(msg.data), now):
                u = self.drives.output()
                self.applied.append(u)
                self._send(self.drives.tpdos(q, -q, u))
            self.drives.check(now)
            self._send(self.drives.take_outbox())
            self._send(self.drives.heartbeats(now, self.heartbeat))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.bus.shutdown()


@pytest.fixture
def channel() -> str:
    return f"cia402-{next(_channels)}"


@pytest.fixture
def loop_bus(channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


@pytest.fixture
def network(channel: str) -> Iterator[canopen.Network]:
    net = canopen.Network()
    net.connect(interface="virtual", channel=channel)
    yield net
    net.disconnect()


def _drain(bus: can.BusABC) -> None:
    """Drop what the loop's bus heard during start-up (the start-up's own business)."""
    while bus.recv(0) is not None:
        pass


def _loop(master: Cia402Master, bus: can.BusABC, u: np.ndarray, enable: bool, periods: int) -> None:
    """`periods` periods of the daemon's loop: heartbeat, RPDOs + SYNC, read the TPDOs."""
    for _ in range(periods):
        frames = [master.heartbeat(), *master.period(u, enable)]
        for cob, data in frames:
            bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
        deadline = time.monotonic() + 0.2
        while not master.complete() and time.monotonic() < deadline:
            msg = bus.recv(0.01)
            if msg is not None:
                master.feed(msg.arbitration_id, bytes(msg.data), time.monotonic())
        while (msg := bus.recv(0)) is not None:
            master.feed(msg.arbitration_id, bytes(msg.data), time.monotonic())


def _faults_clear(
    master: Cia402Master, bus: can.BusABC, u: np.ndarray, enabled: bool, within: float = 2.0
) -> dict[str, str]:
    """The master's faults once they have cleared, or those left after `within` seconds of
    periods: a heartbeat that a loaded machine delivers late is a fault until the next one."""
    deadline = time.monotonic() + within
    faults = master.faults(time.monotonic())
    while faults and time.monotonic() < deadline:
        _loop(master, bus, u, enabled, 1)
        faults = master.faults(time.monotonic())
    return faults


def test_master_and_emulated_drives_reach_operation_enabled_and_exchange_si(
    channel: str, network: canopen.Network, loop_bus: can.BusABC
) -> None:
    drives = Cia402Drives(IDS)
    pump = SlavePump(channel, drives)
    try:
        master = Cia402Master([DriveConfig(n, i) for n, i in IDS.items()], heartbeat_ms=50)
        master.start(network, timeout=0.5)
        _drain(loop_bus)
        for d in drives.drives:
            assert d.state == Cia402State.SWITCHED_ON and d.operational
            assert d._raw(p.MODES_OF_OPERATION) == p.MODE_CST
            assert d._raw(p.PRODUCER_HEARTBEAT) == 50
            assert d._raw(p.CONSUMER_HEARTBEAT, 1) == (1 << 16) | 300
        assert master.scaling("yaw").rated_torque == pytest.approx(2.0)  # read from the drive
        assert master.scaling("mass_x").rated_torque == pytest.approx(10.0)
        assert drives.brakes()[1:].all()  # switched on: every brake holds
        u = np.array([0.123, 12.34, -56.78, 1.0, -2.0, 3.0, -4.0, 5.0, -6.0, 7.01])
        bus = loop_bus  # the daemon's loop reads its own bus, not the start-up's
        _loop(master, bus, u, True, 5)
        assert all(d.state == Cia402State.OPERATION_ENABLED for d in drives.drives)
        assert not drives.brakes().any()
        # the command arrives at 0.01 N / N m (0.002 N m yaw) resolution, quantised once
        np.testing.assert_allclose(
            pump.applied[-1], [0.124, 12.34, -56.78, 1, -2, 3, -4, 5, -6, 7.01], atol=1e-9
        )
        q, qd, e = master.vectors()
        np.testing.assert_allclose(q, 0.1 * (np.arange(10) + 1), atol=1e-6)
        np.testing.assert_allclose(qd, -0.1 * (np.arange(10) + 1), atol=1e-6)
        np.testing.assert_allclose(e, pump.applied[-1], atol=1e-9)
        assert _faults_clear(master, bus, u, True) == {}
        # disabled commands: back to switched on, brakes on, zero torque
        _loop(master, bus, u, False, 3)
        assert all(d.state == Cia402State.SWITCHED_ON for d in drives.drives)
        assert drives.brakes()[1:].all() and not pump.applied[-1].any()
        # quick stop: switch on disabled, then the loop walks them back on enabled commands
        master.quick_stop(True)
        _loop(master, bus, u, True, 2)
        assert all(d.state == Cia402State.SWITCH_ON_DISABLED for d in drives.drives)
        master.quick_stop(False)
        _loop(master, bus, u, True, 6)
        assert all(d.state == Cia402State.OPERATION_ENABLED for d in drives.drives)
        # an EMCY from the plant: drive fault + EMCY named; the fault reset brings it back
        drives.emcy("arm_j2", 0x5530)
        _loop(master, bus, u, True, 2)
        faults = master.faults(time.monotonic())
        assert {"drive_emcy:arm_j2", "drive_fault:arm_j2"} <= set(faults)
        assert not [f for f in faults if f.startswith("drive_") and not f.endswith(":arm_j2")]
        assert "0x5530" in faults["drive_emcy:arm_j2"]
        assert pump.applied[-1][4] == 0.0 and drives.brakes()[4]
        drives.clear("arm_j2")
        _loop(master, bus, u, True, 8)
        assert drives.drive("arm_j2").state == Cia402State.OPERATION_ENABLED
        assert _faults_clear(master, bus, u, True) == {}
    finally:
        pump.close()


def test_master_names_a_lost_heartbeat_and_missing_tpdos(
    channel: str, network: canopen.Network, loop_bus: can.BusABC
) -> None:
    ids = {"mass_x": 0x31, "mass_y": 0x32}
    drives = Cia402Drives(ids)
    pump = SlavePump(channel, drives)
    master = Cia402Master([DriveConfig(n, i) for n, i in ids.items()], heartbeat_ms=50)
    try:
        master.start(network, timeout=0.5)
        _drain(loop_bus)
        bus = loop_bus  # the daemon's loop reads its own bus, not the start-up's
        _loop(master, bus, np.zeros(10), True, 3)
        assert master.faults(time.monotonic()) == {}
    finally:
        pump.close()  # the drives fall silent
    _loop(master, bus, np.zeros(10), True, 4)
    time.sleep(0.35)
    faults = master.faults(time.monotonic())
    assert {"node_lost:mass_x", "pdo_missing:mass_x", "node_lost:mass_y"} <= set(faults)
    assert faults["pdo_missing:mass_x"] == "no TPDO for 3 SYNCs"  # the 4th is in flight


def test_emulated_drive_faults_when_the_master_heartbeat_stops(
    channel: str, network: canopen.Network, loop_bus: can.BusABC
) -> None:
    ids = {"yaw": 0x41}
    drives = Cia402Drives(ids)
    pump = SlavePump(channel, drives)
    try:
        master = Cia402Master([DriveConfig("yaw", 0x41)], consumer_ms=100)
        master.start(network, timeout=0.5)
        _drain(loop_bus)
        bus = loop_bus  # the daemon's loop reads its own bus, not the start-up's
        _loop(master, bus, np.ones(10), True, 3)
        assert drives.drive("yaw").state == Cia402State.OPERATION_ENABLED
        t0 = time.monotonic()
        while drives.drive("yaw").fault_code is None and time.monotonic() - t0 < 1.0:
            time.sleep(0.01)  # no master heartbeat from now on
        assert drives.drive("yaw").fault_code == EMCY_HEARTBEAT
        assert 0.1 <= time.monotonic() - t0 < 0.3
        assert drives.output()[0] == 0.0
    finally:
        pump.close()


def _plain_slave(network: canopen.Network, node_id: int) -> canopen.LocalNode:
    """canopen's own LocalNode on the EDS, with the least a drive needs: boot-up on reset,
    and a statusword that follows the controlword."""
    node = canopen.LocalNode(node_id, str(p.EDS_PATH))
    network.add_node(node)
    sw = {0x06: 0x0031, 0x07: 0x0033, 0x0F: 0x0037, 0x00: 0x0040}
    node.sdo[p.STATUSWORD].raw = 0x0040

    def on_write(index: int, subindex: int, od: object, data: bytes) -> None:
        if index == p.CONTROLWORD:
            cw = int.from_bytes(data, "little")
            node.data_store.setdefault(p.STATUSWORD, {})[0] = struct.pack("<H", sw.get(cw, 0x40))

    node.add_write_callback(on_write)
    orig = node.nmt.on_command

    def on_command(can_id: int, data: bytearray, ts: float) -> None:
        orig(can_id, data, ts)
        if data[0] in (p.NMT_RESET_NODE, p.NMT_RESET_COMM) and data[1] in (0, node_id):
            network.send_message(p.HEARTBEAT_BASE + node_id, bytes([0]))

    network.unsubscribe(0, orig)
    network.subscribe(0, on_command)
    return node


def test_master_configures_canopen_localnode_slaves(channel: str, network: canopen.Network) -> None:
    slave_net = canopen.Network()
    slave_net.connect(interface="virtual", channel=channel)
    try:
        nodes = {n: _plain_slave(slave_net, i) for n, i in (("mass_x", 0x51), ("arm_j3", 0x52))}
        nodes["arm_j3"].sdo[p.RATED_TORQUE].raw = 25_000
        master = Cia402Master([DriveConfig(n, nd.id) for n, nd in nodes.items()], heartbeat_ms=80)
        master.start(network, timeout=0.5)
        for nd in nodes.values():  # what the master wrote, read back from canopen's OD store
            assert nd.sdo[p.TPDO1_MAP][0].raw == 3
            assert nd.sdo[p.TPDO1_MAP][3].raw == 0x60640020
            assert nd.sdo[p.TPDO2_MAP][1].raw == 0x606C0020
            assert nd.sdo[p.RPDO1_MAP][2].raw == 0x60710010
            assert nd.sdo[p.TPDO1_COMM][2].raw == 1
            assert nd.sdo[p.PRODUCER_HEARTBEAT].raw == 80
            assert nd.sdo[p.MODES_OF_OPERATION].raw == p.MODE_CST
            assert nd.sdo[p.STATUSWORD].raw == 0x0033  # switched on
            assert nd.nmt.state == "OPERATIONAL"
        assert master.scaling("arm_j3").rated_torque == pytest.approx(25.0)
        # canopen's own PDO encoder packs what the master unpacks
        j3 = nodes["arm_j3"]
        j3.tpdo.read(from_od=False)
        j3.tpdo[1]["Statusword"].raw = 0x0037
        j3.tpdo[1]["Torque actual value"].raw = -400
        j3.tpdo[1]["Position actual value"].raw = 1_234_567
        master.feed(0x180 + 0x52, bytes(j3.tpdo[1].data), 0.0)
        st = master.status("arm_j3")
        assert st.state == Cia402State.OPERATION_ENABLED
        assert st.effort == pytest.approx(-10.0) and st.position == pytest.approx(1.234567)
    finally:
        slave_net.disconnect()


def test_emulated_drives_against_canopen_basenode402(
    channel: str, network: canopen.Network
) -> None:
    drives = Cia402Drives({"mass_y": 0x61})
    pump = SlavePump(channel, drives, heartbeat=0.02)
    try:
        node = BaseNode402(0x61, str(p.EDS_PATH))
        network.add_node(node)
        booted = threading.Event()  # registered first: the answer may beat wait_for_bootup
        node.nmt.add_heartbeat_callback(lambda state: booted.set() if state == 0 else None)
        node.nmt.state = "RESET COMMUNICATION"
        assert booted.wait(1.0)
        node.sdo[p.PRODUCER_HEARTBEAT].raw = 20
        node.setup_402_state_machine(read_pdos=True)
        assert node.sdo[p.DEVICE_TYPE].raw & 0xFFFF == 402
        node.nmt.state = "OPERATIONAL"
        assert node.nmt.wait_for_heartbeat(1.0) == "OPERATIONAL"  # heartbeat seen
        network.sync.start(0.01)
        node.rpdo[1].start(0.01)
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED"
        assert drives.drive("mass_y").state == Cia402State.OPERATION_ENABLED
        node.rpdo[1]["Target torque"].raw = 1234  # per mille of 10 N
        time.sleep(0.1)
        assert drives.output()[2] == pytest.approx(12.34)
        assert node.tpdo_values[p.TORQUE_ACTUAL] == 1234
        assert node.tpdo_values[p.POSITION_ACTUAL] == 300_000  # 0.3 m in 1 um increments
        node.state = "SWITCHED ON"
        assert drives.brakes()[2]
        network.sync.stop()
        node.rpdo[1].stop()
    finally:
        pump.close()


def test_a_wrong_node_id_fails_start_up_in_one_line(channel: str, network: canopen.Network) -> None:
    drives = Cia402Drives({"mass_x": 0x21})
    pump = SlavePump(channel, drives)
    try:
        master = Cia402Master([DriveConfig("mass_x", 0x22)])
        with pytest.raises(StartupError) as err:
            master.start(network, timeout=0.2)
        assert str(err.value) == (
            "drive mass_x (node 34): no boot-up within 0.2 s after NMT reset "
            "(a wrong node id, or the drive is not on the bus)"
        )
    finally:
        pump.close()


def test_a_drive_that_never_enables_is_a_named_fault(
    channel: str, network: canopen.Network, loop_bus: can.BusABC
) -> None:
    drives = Cia402Drives({"arm_j1": 0x71})
    pump = SlavePump(channel, drives)
    try:
        master = Cia402Master([DriveConfig("arm_j1", 0x71)])
        master.start(network, timeout=0.5)
        _drain(loop_bus)
        drives.drive("arm_j1").apply_controlword = lambda cw: None  # type: ignore[method-assign]
        bus = loop_bus  # the daemon's loop reads its own bus, not the start-up's
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.7:
            _loop(master, bus, np.ones(10), True, 1)
        faults = master.faults(time.monotonic())
        assert list(faults) == ["drive_not_enabled:arm_j1"]
        assert faults["drive_not_enabled:arm_j1"].startswith("in switched on (statusword 0x0033)")
    finally:
        pump.close()


def test_start_up_refuses_a_drive_stuck_in_fault(channel: str, network: canopen.Network) -> None:
    drives = Cia402Drives({"yaw": 0x72})
    drives.drive("yaw").fault(0x2310)  # the cause stays: a reset cannot clear it
    pump = SlavePump(channel, drives)
    try:
        with pytest.raises(StartupError, match=r"drive yaw \(node 114\): stays in fault"):
            Cia402Master([DriveConfig("yaw", 0x72)]).start(network, timeout=0.1)
    finally:
        pump.close()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.replace("[6071]", "[6999]"), "object 0x6071:00 is missing"),
        (
            lambda t: t.replace(
                "ParameterName=Target torque\nObjectType=0x7\nDataType=0x0003",
                "ParameterName=Target torque\nObjectType=0x7\nDataType=0x0004",
            ),
            "object 0x6071:00 has data type 0x4, the loop needs 0x0003",
        ),
        (lambda t: "garbage\n[1000\n" + t, "not a readable EDS file"),
    ],
)
def test_bad_eds_files_are_refused_in_one_line(tmp_path: Path, edit, message: str) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.eds"
    bad.write_text(edit(p.EDS_PATH.read_text()))
    with pytest.raises(EdsError) as err:
        Cia402Master([DriveConfig("mass_x", 0x21, bad)])
    assert message in str(err.value) and "\n" not in str(err.value)


def test_config_errors_of_the_drive_set() -> None:
    with pytest.raises(EdsError, match="node ids clash"):
        Cia402Master([DriveConfig("mass_x", 1)])  # the master's own id
    with pytest.raises(EdsError, match="not a CANopen node id"):
        Cia402Master([DriveConfig("mass_x", 200)])
    with pytest.raises(EdsError, match="unknown drive 'mass_z'"):
        Cia402Master([DriveConfig("mass_z", 3)])
    with pytest.raises(EdsError, match=r"no such EDS file"):
        Cia402Master([DriveConfig("mass_x", 3, Path("/nonexistent.eds"))])


def test_a_candump_log_decodes_with_canopen(
    channel: str, network: canopen.Network, loop_bus: can.BusABC, tmp_path: Path
) -> None:
    """A bus log in candump's format (python-can's CanutilsLogWriter) read back, its PDOs
    decoded by canopen's own PDO maps of the EDS."""
    drives = Cia402Drives({"mass_x": 0x21})
    pump = SlavePump(channel, drives)
    log = tmp_path / "bus.log"
    tap = can.Bus(interface="virtual", channel=channel)
    writer = can.CanutilsLogWriter(str(log), channel="vcan0")
    try:
        master = Cia402Master([DriveConfig("mass_x", 0x21)])
        master.start(network, timeout=0.5)
        _drain(loop_bus)
        bus = loop_bus  # the daemon's loop reads its own bus, not the start-up's
        _loop(master, bus, np.array([0, 4.56, 0, 0, 0, 0, 0, 0, 0, 0]), True, 4)
        time.sleep(0.05)
        while (msg := tap.recv(0)) is not None:
            writer.on_message_received(msg)
    finally:
        writer.stop()
        tap.shutdown()
        pump.close()
    lines = log.read_text().splitlines()
    assert any(ln.split()[2] == "080#" for ln in lines)  # SYNC, as candump -L writes it
    node = canopen.RemoteNode(0x21, str(p.EDS_PATH))
    od_node = canopen.LocalNode(0x21, str(p.EDS_PATH))
    canopen.Network().add_node(od_node)  # a PDO map needs a network, never connected
    od_node.tpdo.read(from_od=True)
    od_node.rpdo.read(from_od=True)
    tpdo, rpdo = od_node.tpdo[1], od_node.rpdo[1]
    seen_t = seen_r = 0
    for msg in can.CanutilsLogReader(str(log)):
        if msg.arbitration_id == 0x1A1:
            tpdo.on_message(msg.arbitration_id, msg.data, msg.timestamp)
            seen_t += 1
        elif msg.arbitration_id == 0x221:
            rpdo.on_message(msg.arbitration_id, msg.data, msg.timestamp)
            seen_r += 1
    assert seen_t >= 4 and seen_r == 4
    assert tpdo["Statusword"].raw == 0x0037
    assert tpdo["Torque actual value"].raw == 456  # 4.56 N in per mille of 10 N
    assert tpdo["Position actual value"].raw == 200_000  # 0.2 m
    assert rpdo["Controlword"].raw == 0x000F and rpdo["Target torque"].raw == 456
    del node
