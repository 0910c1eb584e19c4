"""The emulated CiA 402 drives of the virtual plant: CANopen slaves on the drives' EDS.

Each drive is a ``canopen.LocalNode`` on the object dictionary of the same EDS the master
reads (its SDO server answers the master's configuration), plus what LocalNode lacks: NMT
reset with its boot-up message, TPDOs sent on SYNC with the mapping the master wrote, the
power state machine driven by the controlword (0x6040, by SDO or in the RPDO), the quick
stop option 0x605A, the consumer of the master's heartbeat (0x1016: its loss is a fault
with EMCY 0x8130), EMCY frames on the plant's faults, and the holding brake, applied in
every state but Operation Enabled. The drives apply the targets of the RPDOs received before
a SYNC at that SYNC; in lockstep the SYNC is the plant's step.

No thread: the plant's loop hands every received frame to `Cia402Drives.feed` and sends what
`take_outbox`, `tpdos` and `heartbeats` give it; a heartbeat is a frame the loop sends on its
own grid, so that lockstep runs do not depend on a timer thread.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import canopen
import numpy as np
from canopen.nmt import NmtBase, NmtSlave
from numpy.typing import NDArray

from drivers.canopen import profile as p
from drivers.canopen.master import DRIVE_NAMES
from drivers.canopen.profile import Cia402State, DriveScaling, PdoLayout

log = logging.getLogger("hil.plant")

Vector = NDArray[np.float64]

#: EMCY error codes (CiA 301 / 402) the emulated drives send.
EMCY_HEARTBEAT = 0x8130  # life guard or heartbeat error
EMCY_GENERIC = 0x1000

#: The emulated drives' rated torque 0x6076 [mN m, mN]: one per mille is 0.01 N m or 0.01 N
#: (the DBC's command resolution), 0.002 N m for the yaw ESC (the light yaw axis needs it).
RATED_MILLI = {"yaw": 2_000, **{n: 10_000 for n in DRIVE_NAMES if n != "yaw"}}


class _Nmt(NmtSlave):
    """NMT of an emulated drive: a reset sends the boot-up and enters pre-operational;
    the heartbeat's period is kept for the loop, which sends the heartbeats itself."""

    def on_command(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) >= 2 and data[1] in (0, self.id):
            self.send_command(data[0])

    def send_command(self, code: int) -> None:
        NmtBase.send_command(self, code)
        if self._state == 0:
            self.network.send_message(p.HEARTBEAT_BASE + self.id, bytes([p.NMT_BOOTUP]))
            self._state = p.NMT_PRE_OPERATIONAL
            self._local_node.on_reset()

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._heartbeat_time_ms = heartbeat_time_ms

    def stop_heartbeat(self) -> None:
        self._heartbeat_time_ms = 0

    def update_heartbeat(self) -> None:
        pass


class EmulatedDrive(canopen.LocalNode):
    """One CiA 402 torque drive (see the module).

    Parameters
    ----------
    name
        Its name (`drivers.canopen.master.DRIVE_NAMES`).
    node_id
        Its node id.
    od
        Its object dictionary (from the EDS).
    rated_milli
        Its rated torque 0x6076 [mN m or mN].
    """

    def __init__(
        self, name: str, node_id: int, od: canopen.ObjectDictionary, rated_milli: int
    ) -> None:
        super().__init__(node_id, od)
        self._write_callbacks.remove(self.nmt.on_write)
        self.nmt = _Nmt(node_id, self)
        self._write_callbacks.append(self.nmt.on_write)
        self._write_callbacks.append(self._on_write)
        self._read_callbacks.append(self._on_read)
        self.name = name
        self.node_id = node_id
        self.index = DRIVE_NAMES.index(name)
        self.rated_milli = rated_milli
        self.state = Cia402State.SWITCH_ON_DISABLED
        self.controlword = 0
        self.target_raw = 0  # target torque latched at the last SYNC [per mille]
        self._rpdo_target: tuple[int, int] | None = None  # (controlword, torque) received
        self.fault_code: int | None = None  # the cause of Fault while it holds
        self.master_seen = -math.inf  # the master's newest heartbeat [s]
        self._layouts: list[tuple[int, PdoLayout]] = []  # enabled TPDOs (COB-ID, layout)
        self._rpdo: tuple[int, PdoLayout] | None = None
        self.data_store.setdefault(p.RATED_TORQUE, {})[0] = struct.pack("<I", rated_milli)
        self.on_reset()

    # ---- object dictionary ----------------------------------------------------------
    def on_reset(self) -> None:
        """NMT reset: the drive's power stage off, its PDOs to be read again."""
        self.state = (
            Cia402State.SWITCH_ON_DISABLED if self.fault_code is None else (Cia402State.FAULT)
        )
        self._layouts, self._rpdo = [], None

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        if index == p.STATUSWORD:
            return p.STATUSWORD_OF[self.state]
        if index == p.MODES_DISPLAY:
            return self._u8(p.MODES_OF_OPERATION, signed=True)
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == p.CONTROLWORD:
            self.apply_controlword(int.from_bytes(data, "little"))

    def _raw(self, index: int, sub: int = 0) -> int:
        obj = self.object_dictionary[index]
        var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[sub]
        return int(var.decode_raw(self.get_data(index, sub)))

    def _u8(self, index: int, signed: bool = False) -> int:
        return self._raw(index)

    @property
    def scaling(self) -> DriveScaling:
        """The drive's SI factors (its object dictionary's values)."""
        return DriveScaling.from_values(
            self._raw(p.ENCODER_RESOLUTION, 1),
            self._raw(p.ENCODER_RESOLUTION, 2),
            self._raw(p.FEED_CONSTANT, 1),
            self._raw(p.FEED_CONSTANT, 2),
            self._raw(p.RATED_TORQUE),
        )

    # ---- the power state machine ----------------------------------------------------
    def apply_controlword(self, cw: int) -> None:
        """One controlword (CiA 402 device control), applied now."""
        rising_reset = bool(cw & 0x80) and not self.controlword & 0x80
        self.controlword = cw
        s, S = self.state, Cia402State
        cmd = p.command_of(cw)
        if s == S.FAULT:
            if rising_reset and self.fault_code is None:
                self.state = S.SWITCH_ON_DISABLED
            return
        if cmd == "disable_voltage" or cmd == "fault_reset":
            self.state = S.SWITCH_ON_DISABLED
        elif cmd == "quick_stop":
            # 0x605A = 2 (and any other option here): stop, then Switch On Disabled
            self.state = S.SWITCH_ON_DISABLED
        elif cmd == "shutdown":
            if s in (S.SWITCH_ON_DISABLED, S.SWITCHED_ON, S.OPERATION_ENABLED):
                self.state = S.READY_TO_SWITCH_ON
        elif cmd == "switch_on":
            if s in (S.READY_TO_SWITCH_ON, S.OPERATION_ENABLED):
                self.state = S.SWITCHED_ON
        elif cmd == "enable_operation" and s in (S.SWITCHED_ON, S.QUICK_STOP_ACTIVE):
            self.state = S.OPERATION_ENABLED

    def fault(self, code: int) -> bytes:
        """Enter Fault with EMCY `code` (torque off, brake on); the EMCY frame's data."""
        self.fault_code = code
        self.state = Cia402State.FAULT
        self.data_store.setdefault(p.ERROR_CODE, {})[0] = struct.pack("<H", code)
        return struct.pack("<HB5x", code, 0x01)

    def clear_fault(self) -> bytes:
        """The cause is gone (a fault reset may leave Fault now); the EMCY 'no error' data."""
        self.fault_code = None
        return bytes(8)

    # ---- PDOs -----------------------------------------------------------------------
    def _read_pdos(self) -> None:
        """The PDO mapping in the object dictionary (as the master wrote it)."""
        layouts = []
        for comm, mapidx in ((p.TPDO1_COMM, p.TPDO1_MAP), (p.TPDO2_COMM, p.TPDO2_MAP)):
            cob = self._raw(comm, 1)
            n = self._raw(mapidx, 0)
            if cob & 0x8000_0000 or n == 0:
                continue
            entries = [self._raw(mapidx, k) for k in range(1, n + 1)]
            mapping = [(e >> 16, (e >> 8) & 0xFF, e & 0xFF) for e in entries]
            layouts.append((cob & 0x7FF, PdoLayout(mapping, self.object_dictionary)))
        self._layouts = layouts
        cob = self._raw(p.RPDO1_COMM, 1)
        n = self._raw(p.RPDO1_MAP, 0)
        self._rpdo = None
        if not cob & 0x8000_0000 and n:
            entries = [self._raw(p.RPDO1_MAP, k) for k in range(1, n + 1)]
            mapping = [(e >> 16, (e >> 8) & 0xFF, e & 0xFF) for e in entries]
            self._rpdo = (cob & 0x7FF, PdoLayout(mapping, self.object_dictionary))

    @property
    def operational(self) -> bool:
        """NMT operational."""
        return self.nmt._state == p.NMT_OPERATIONAL

    def rpdo_id(self) -> int | None:
        """The COB-ID of its RPDO (None: not mapped or not operational)."""
        if self.operational and self._rpdo is None:
            self._read_pdos()
        return self._rpdo[0] if self._rpdo is not None and self.operational else None

    def on_rpdo(self, data: bytes) -> None:
        """An RPDO: its values are applied at the next SYNC."""
        if self._rpdo is None or len(data) != self._rpdo[1].size:
            return
        values = dict(
            zip(
                (m[0] for m in self._rpdo[1].mapping),
                self._rpdo[1].struct.unpack(data),
                strict=True,
            )
        )
        self._rpdo_target = (
            values.get(p.CONTROLWORD, self.controlword),
            values.get(p.TARGET_TORQUE, 0),
        )

    def on_sync(self) -> None:
        """SYNC: apply the RPDO received before it."""
        if self._rpdo_target is not None:
            cw, torque = self._rpdo_target
            self._rpdo_target = None
            if cw != self.controlword or cw & 0x80:
                self.apply_controlword(cw)
            self.target_raw = torque

    def tpdos(self, position: float, velocity: float, effort: float) -> list[tuple[int, bytes]]:
        """Its TPDOs for the state sampled at this SYNC [SI units]."""
        if not self.operational:
            return []
        if not self._layouts:
            self._read_pdos()
        sc = self.scaling
        values = {
            p.STATUSWORD: p.STATUSWORD_OF[self.state],
            p.TORQUE_ACTUAL: sc.torque_raw(effort),
            p.POSITION_ACTUAL: sc.position_raw(position),
            p.VELOCITY_ACTUAL: sc.position_raw(velocity),
            p.MODES_DISPLAY: self._raw(p.MODES_OF_OPERATION),
        }
        return [
            (cob, lay.struct.pack(*(values.get(m[0], 0) for m in lay.mapping)))
            for cob, lay in self._layouts
        ]

    def output(self) -> float:
        """The torque [N m] or force [N] it applies: the target in Operation Enabled (clamped
        to its max torque 0x6072), else 0."""
        if self.state != Cia402State.OPERATION_ENABLED or not self.operational:
            return 0.0
        return self.torque_of(self.target_raw)

    def torque_of(self, target_raw: int) -> float:
        """The torque [N m] or force [N] of a target torque 0x6071 [per mille], clamped to
        its max torque 0x6072 (what it applies in Operation Enabled)."""
        limit = self._raw(p.MAX_TORQUE)
        raw = max(-limit, min(limit, target_raw))
        return raw * self.rated_milli * 1e-6

    @property
    def braked(self) -> bool:
        """Its holding brake holds (every state but Operation Enabled)."""
        return self.state != Cia402State.OPERATION_ENABLED or not self.operational

    def consumer_timeout(self) -> tuple[int, float] | None:
        """(master id, timeout [s]) of 0x1016:01, None when off."""
        v = self._raw(p.CONSUMER_HEARTBEAT, 1)
        ms = v & 0xFFFF
        return ((v >> 16) & 0x7F, ms / 1000.0) if ms else None


class _Outbox(canopen.Network):
    """A canopen network without a bus of its own: what the nodes send is collected."""

    def __init__(self) -> None:
        super().__init__(None)
        self.outbox: list[tuple[int, bytes]] = []

    def send_message(self, can_id: int, data: Any, remote: bool = False) -> None:
        self.outbox.append((can_id, bytes(data)))


class Cia402Drives:
    """The platform's emulated CiA 402 drives, fed and read by one loop (see the module).

    Parameters
    ----------
    node_ids
        Node id of each drive, by name (`drivers.canopen.master.DRIVE_NAMES`).
    eds
        The EDS file.
    rated_milli
        Rated torque per drive [mN m or mN]; `RATED_MILLI` by default.
    """

    def __init__(
        self,
        node_ids: dict[str, int],
        eds: str | Path = p.EDS_PATH,
        rated_milli: dict[str, int] | None = None,
    ) -> None:
        rated = RATED_MILLI if rated_milli is None else rated_milli
        self.network = _Outbox()
        self.drives: list[EmulatedDrive] = []
        for name, nid in node_ids.items():
            drive = EmulatedDrive(name, nid, p.load_eds(eds, nid), rated[name])
            self.network.add_node(drive)
            self.drives.append(drive)
        self._by_rpdo: dict[int, EmulatedDrive] = {}
        self._next_hb = -math.inf
        self.syncs = 0
        self.emcys_sent = 0
        for d in self.drives:  # power-up: each drive boots into pre-operational
            d.nmt.send_command(p.NMT_RESET_NODE)

    def drive(self, name: str) -> EmulatedDrive:
        """The drive named `name`."""
        for d in self.drives:
            if d.name == name:
                return d
        raise KeyError(name)

    def feed(self, can_id: int, data: bytes, now: float) -> bool:
        """Take one received frame at `now` [s]; True if it was a SYNC (a step's start)."""
        if can_id == p.SYNC_ID:
            before = [d.state for d in self.drives]
            for d in self.drives:
                if d.operational:
                    d.on_sync()
            self.syncs += 1
            self._log_changes(before)
            return True
        drive = self._by_rpdo.get(can_id)
        if drive is None:
            self._by_rpdo = {cob: d for d in self.drives if (cob := d.rpdo_id()) is not None}
            drive = self._by_rpdo.get(can_id)
        if drive is not None and drive.operational:
            drive.on_rpdo(data)
            return False
        if p.HEARTBEAT_BASE < can_id < p.HEARTBEAT_BASE + 0x80:
            for d in self.drives:
                ct = d.consumer_timeout()
                if ct is not None and ct[0] == can_id - p.HEARTBEAT_BASE:
                    d.master_seen = now
        self.network.notify(can_id, bytearray(data), now)
        if can_id == p.NMT_ID:
            self._by_rpdo = {}
        return False

    def _log_changes(self, before: list[Cia402State]) -> None:
        """One line per new power state the RPDOs of this SYNC brought, with its command."""
        moved: dict[tuple[str, str], list[str]] = {}
        for d, was in zip(self.drives, before, strict=True):
            if d.state != was:
                key = (d.state.value, p.command_of(d.controlword))
                moved.setdefault(key, []).append(d.name)
        for (state, command), names in moved.items():
            log.info("drives %s: %s (%s) at SYNC %d", ", ".join(names), state, command, self.syncs)

    def check(self, now: float) -> None:
        """The drives' own supervision at `now` [s]: the master's heartbeat (0x1016)."""
        for d in self.drives:
            ct = d.consumer_timeout()
            if ct is None or not d.operational or d.fault_code is not None:
                continue
            # consumption starts with the master's first heartbeat (CiA 301)
            if d.master_seen != -math.inf and now - d.master_seen > ct[1]:
                self.emcy(d.name, EMCY_HEARTBEAT)

    def emcy(self, name: str, code: int = EMCY_GENERIC) -> None:
        """Drive `name` faults with EMCY `code` (the frame goes to the outbox)."""
        d = self.drive(name)
        self.network.outbox.append((p.EMCY_BASE + d.node_id, d.fault(code)))
        self.emcys_sent += 1

    def clear(self, name: str) -> None:
        """The cause of drive `name`'s fault is gone (EMCY 'no error' to the outbox)."""
        d = self.drive(name)
        if d.fault_code is not None:
            self.network.outbox.append((p.EMCY_BASE + d.node_id, d.clear_fault()))

    def take_outbox(self) -> list[tuple[int, bytes]]:
        """Frames the drives produced since (SDO answers, boot-ups, EMCY)."""
        out, self.network.outbox = self.network.outbox, []
        return out

    def tpdos(
        self, q: Sequence[float], qd: Sequence[float], e: Sequence[float]
    ) -> list[tuple[int, bytes]]:
        """Every operational drive's TPDOs for the state (q, qd, effort), each (10,) in u's
        order [SI]."""
        out: list[tuple[int, bytes]] = []
        for d in self.drives:
            i = d.index
            out += d.tpdos(float(q[i]), float(qd[i]), float(e[i]))
        return out

    def heartbeats(self, now: float, period: float | None = None) -> list[tuple[int, bytes]]:
        """The drives' heartbeats if due at `now` [s] (period: their 0x1017, or `period`)."""
        ms = [d.nmt._heartbeat_time_ms for d in self.drives if d.nmt._heartbeat_time_ms]
        per = period if period is not None else (min(ms) / 1000.0 if ms else 0.0)
        if per <= 0 or now < self._next_hb:
            return []
        self._next_hb = now + per if now - self._next_hb > per else self._next_hb + per
        return [(p.HEARTBEAT_BASE + d.node_id, bytes([d.nmt._state])) for d in self.drives]

    def output(self) -> Vector:
        """The torques and forces the drives apply (10,) in u's order [N m, N]."""
        u = np.zeros(10)
        for d in self.drives:
            u[d.index] = d.output()
        return u

    def brakes(self) -> NDArray[np.bool_]:
        """Which entries of u (10,) are braked (the yaw ESC has no brake)."""
        b = np.zeros(10, dtype=bool)
        for d in self.drives:
            b[d.index] = d.braked and d.name != "yaw"
        return b

    @property
    def own_ids(self) -> frozenset[int]:
        """The ids the drives send: TPDOs, SDO answers, heartbeats, EMCY."""
        ids: set[int] = set()
        for d in self.drives:
            n = d.node_id
            ids |= {p.TPDO1_BASE + n, p.TPDO2_BASE + n, p.SDO_TX_BASE + n}
            ids |= {p.HEARTBEAT_BASE + n, p.EMCY_BASE + n}
        return frozenset(ids)
