"""The daemon's side of the CiA 402 profile: the CANopen master of the platform's drives.

Start-up (`Cia402Master.start`, blocking, before the loop, on a ``canopen.Network`` with its
notifier thread, since SDO is request and answer): per drive NMT reset communication and its
boot-up, the device type (profile 402) and its support of cyclic synchronous torque, its
factors (0x608F, 0x6092, 0x6076) read by SDO, the loop's PDO mapping written by SDO (one
RPDO, two TPDOs, all synchronous), the heartbeat producer 0x1017 and the consumer of the
master's heartbeat 0x1016, quick stop option 0x605A and the mode 0x6060 = CST, NMT start,
then the power state machine to Switched On (fault reset when the drive is in Fault). The
last step, Enable Operation, comes with the loop's first enabled command: a drive in
Operation Enabled has released its holding brake, and the brake is released only on an
enabled command (docs/can-protocol.md, "Holding brakes").

Each period (`Cia402Master.period`, no thread): every drive's RPDO (controlword, target
torque in per mille of its rated torque), then SYNC; the drives sample and answer with their
TPDOs (statusword, torque, position; velocity), which `feed` takes, with the heartbeats and
EMCY frames. `faults` names what is wrong: a lost heartbeat, an EMCY, a statusword in Fault,
a TPDO missing for a SYNC, a drive that does not reach Operation Enabled.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import canopen
import numpy as np
from numpy.typing import NDArray

from drivers.canopen import profile as p
from drivers.canopen.drives import DRIVE_NAMES as DRIVE_NAMES
from drivers.canopen.drives import Drive
from drivers.canopen.drives import DriveConfig as DriveConfig
from drivers.canopen.drives import DriveStatus as DriveStatus
from drivers.canopen.profile import Cia402State, DriveScaling, EdsError, PdoLayout
from drivers.canopen.startup import DriveStartup
from drivers.canopen.startup import StartupError as StartupError

Vector = NDArray[np.float64]

#: Enabled commands for this long without the drive in Operation Enabled: a fault [s].
ENABLE_TIMEOUT_S = 0.5
#: SYNCs in a row without a drive's TPDOs before that is a fault.
TPDO_MISSED_LIMIT = 3


class Cia402Master:
    """The CANopen master of the CiA 402 drives named in `drives`.

    Parameters
    ----------
    drives
        The drives (each name of `DRIVE_NAMES` at most once; node ids distinct).
    master_id
        The master's own node id (its heartbeat 0x700 + id, which the drives consume).
    heartbeat_ms
        The drives' heartbeat period, written to 0x1017 [ms].
    consumer_ms
        The drives' timeout on the master's heartbeat, written to 0x1016:01 [ms].
    node_timeout_s
        A drive's heartbeat older than this: the drive is lost [s].
    clock
        Monotonic clock [s].

    Raises
    ------
    EdsError
        A drive's EDS cannot serve the loop, or the drives' names or ids clash.
    """

    def __init__(
        self,
        drives: Sequence[DriveConfig],
        master_id: int = 1,
        heartbeat_ms: int = 100,
        consumer_ms: int = 300,
        node_timeout_s: float = 0.3,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        names = [d.name for d in drives]
        ids = [d.node_id for d in drives] + [master_id]
        unknown = sorted(set(names) - set(DRIVE_NAMES))
        if unknown:
            raise EdsError(f"unknown drive {unknown[0]!r} (the drives: {', '.join(DRIVE_NAMES)})")
        if len(set(names)) != len(names):
            raise EdsError("a drive is named twice")
        if len(set(ids)) != len(ids):
            raise EdsError(f"node ids clash: {sorted(ids)} (the master's is {master_id})")
        self.master_id = master_id
        self.heartbeat_ms = heartbeat_ms
        self.consumer_ms = consumer_ms
        self.node_timeout_s = node_timeout_s
        self.clock = clock
        self._drives: list[Drive] = []
        for d in drives:
            od = p.load_eds(d.eds, d.node_id)
            self._drives.append(
                Drive(
                    d,
                    DRIVE_NAMES.index(d.name),
                    od,
                    DriveScaling.from_od(od),
                    PdoLayout(p.RPDO1_MAPPING, od),
                    PdoLayout(p.TPDO1_MAPPING, od),
                    PdoLayout(p.TPDO2_MAPPING, od),
                )
            )
        self._by_cob: dict[int, tuple[int, Drive]] = {}
        for drv in self._drives:
            n = drv.cfg.node_id
            for kind, base in ((1, p.TPDO1_BASE), (2, p.TPDO2_BASE), (3, p.HEARTBEAT_BASE)):
                self._by_cob[base + n] = (kind, drv)
            self._by_cob[p.EMCY_BASE + n] = (4, drv)
        self.sync_count = 0
        self._rpdo_ids = [p.RPDO1_BASE + d.cfg.node_id for d in self._drives]
        self._quick_stop = False

    # ---- start-up -------------------------------------------------------------------
    @property
    def drives(self) -> tuple[str, ...]:
        """The drives' names."""
        return tuple(d.cfg.name for d in self._drives)

    def scaling(self, name: str) -> DriveScaling:
        """The SI factors of drive `name` (after `start`: as the drive reported them)."""
        return self._drive(name).scaling

    def status(self, name: str) -> DriveStatus:
        """What is known of drive `name`."""
        return self._drive(name).status

    def _drive(self, name: str) -> Drive:
        for d in self._drives:
            if d.cfg.name == name:
                return d
        raise KeyError(name)

    def start(self, network: canopen.Network, timeout: float = 1.0) -> None:
        """Bring every drive to Switched On, configured for the loop (see the module).

        Parameters
        ----------
        network
            A connected ``canopen.Network`` (its notifier running) on the drives' bus.
        timeout
            Each step's limit (a boot-up, an SDO answer, a state change) [s].

        Raises
        ------
        StartupError
            One line naming the drive, its node id, the step and what the drive answered.
        """
        startup = DriveStartup(self.master_id, self.heartbeat_ms, self.consumer_ms, self.clock)
        startup.start(network, self._drives, timeout)

    # ---- each period ----------------------------------------------------------------
    def quick_stop(self, on: bool) -> None:
        """Send Quick Stop in every RPDO from now on (`on`), or walk the drives back."""
        self._quick_stop = on

    def period(self, u: Sequence[float], enable: bool) -> list[tuple[int, bytes]]:
        """This period's frames: every drive's RPDO with its controlword and target torque
        for `u` (10,) [N m, N], then SYNC (the drives apply the RPDOs at it).

        `enable` False sends zero torque and keeps (or brings) the drives in Switched On,
        where their holding brakes hold; a quick stop (`quick_stop`) sends Quick Stop.
        """
        now = self.clock()
        out: list[tuple[int, bytes]] = []
        for drv, cob in zip(self._drives, self._rpdo_ids, strict=True):
            st = drv.status
            if self._quick_stop:
                cw = p.CW_QUICK_STOP
            else:
                cw = p.next_controlword(st.state, enable)
                if cw == p.CW_FAULT_RESET:
                    drv.reset_toggle = not drv.reset_toggle
                    cw = p.CW_FAULT_RESET if drv.reset_toggle else p.CW_DISABLE_VOLTAGE
            on = enable and not self._quick_stop
            if on and st.state != Cia402State.OPERATION_ENABLED:
                if st.enable_since is None:
                    st.enable_since = now
            else:
                st.enable_since = None
            torque = drv.scaling.torque_raw(float(u[drv.index])) if on else 0
            out.append((cob, drv.rpdo.struct.pack(cw, torque)))
            a, b = st.tpdo_sync
            if self.sync_count > 0 and (a != self.sync_count or b != self.sync_count):
                st.tpdo_missed += 1
            else:
                st.tpdo_missed = 0
        self.sync_count += 1
        out.append((p.SYNC_ID, b""))
        return out

    def heartbeat(self) -> tuple[int, bytes]:
        """The master's heartbeat frame (NMT state operational)."""
        return (p.HEARTBEAT_BASE + self.master_id, bytes([p.NMT_OPERATIONAL]))

    def feed(self, can_id: int, data: bytes, now: float) -> bool:
        """Take one received frame at `now` [s]; False if it is not a drive's."""
        hit = self._by_cob.get(can_id)
        if hit is None:
            return False
        kind, drv = hit
        st = drv.status
        if kind == 1 and len(data) == drv.tpdo1.size:
            sw, torque, pos = drv.tpdo1.struct.unpack(data)
            st.statusword, st.state = sw, p.state_of(sw)
            if st.emcy is not None and st.state == Cia402State.FAULT:
                st.emcy_faulted = True
            elif st.emcy_faulted and st.state == Cia402State.OPERATION_ENABLED:
                st.emcy, st.emcy_faulted = None, False  # reset and enabled again
            st.effort = drv.scaling.torque_si(torque)
            st.position = drv.scaling.position_si(pos)
            st.tpdo_sync = (self.sync_count, st.tpdo_sync[1])
            if st.state == Cia402State.OPERATION_ENABLED:
                st.enable_since = None
        elif kind == 2 and len(data) == drv.tpdo2.size:
            (vel,) = drv.tpdo2.struct.unpack(data)
            st.velocity = drv.scaling.position_si(vel)
            st.tpdo_sync = (st.tpdo_sync[0], self.sync_count)
        elif kind == 3 and len(data) >= 1:
            st.nmt_state = data[0] & 0x7F
            st.heartbeat_at = now
        elif kind == 4 and len(data) == 8:
            code = int.from_bytes(data[0:2], "little")
            if code == 0:  # error reset: the error is gone
                st.emcy, st.emcy_faulted = None, False
            else:
                st.emcy = (code, now)
        else:
            return False
        return True

    def complete(self) -> bool:
        """Every drive answered the newest SYNC with both TPDOs."""
        k = self.sync_count
        return all(d.status.tpdo_sync == (k, k) for d in self._drives)

    def vectors(self) -> tuple[Vector, Vector, Vector]:
        """(positions, velocities, efforts), each (10,) in u's order [m, rad; /s; N, N m]
        (NaN for an entry no drive reports)."""
        q, qd, e = np.full(10, math.nan), np.full(10, math.nan), np.full(10, math.nan)
        for d in self._drives:
            q[d.index], qd[d.index], e[d.index] = (
                d.status.position,
                d.status.velocity,
                d.status.effort,
            )
        return q, qd, e

    def faults(self, now: float) -> dict[str, str]:
        """The named faults of the drives now: ``node_lost:<drive>`` (no heartbeat within
        `node_timeout_s`, or not NMT operational), ``drive_emcy:<drive>``,
        ``drive_fault:<drive>`` (statusword Fault), ``pdo_missing:<drive>`` (no TPDOs for
        `TPDO_MISSED_LIMIT` SYNCs), ``drive_not_enabled:<drive>``; each with its detail."""
        out: dict[str, str] = {}
        for d in self._drives:
            st, name = d.status, d.cfg.name
            if now - st.heartbeat_at > self.node_timeout_s:
                out[f"node_lost:{name}"] = f"no heartbeat for {now - st.heartbeat_at:.3f} s"
            elif st.nmt_state != p.NMT_OPERATIONAL:
                out[f"node_lost:{name}"] = f"NMT state 0x{st.nmt_state or 0:02X}"
            if st.emcy is not None:
                out[f"drive_emcy:{name}"] = f"EMCY error code 0x{st.emcy[0]:04X}"
            if st.state in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE):
                out[f"drive_fault:{name}"] = f"statusword 0x{st.statusword:04X}"
            if st.tpdo_missed >= TPDO_MISSED_LIMIT:
                out[f"pdo_missing:{name}"] = f"no TPDO for {st.tpdo_missed} SYNCs"
            if st.enable_since is not None and now - st.enable_since > ENABLE_TIMEOUT_S:
                state = st.state.value if st.state else "no state"
                out[f"drive_not_enabled:{name}"] = (
                    f"in {state} (statusword 0x{st.statusword:04X}) after "
                    f"{now - st.enable_since:.2f} s of enabled commands"
                )
        return out

    @property
    def transmit_ids(self) -> frozenset[int]:
        """The ids the master sends: NMT, SYNC, the RPDOs, SDO requests, its heartbeat."""
        ids = {p.NMT_ID, p.SYNC_ID, p.HEARTBEAT_BASE + self.master_id, *self._rpdo_ids}
        ids |= {p.SDO_RX_BASE + d.cfg.node_id for d in self._drives}
        return frozenset(ids)
