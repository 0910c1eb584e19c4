"""CiA 402 start-up by SDO: each drive configured for the loop and brought to Switched On."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import canopen

from drivers.canopen import profile as p
from drivers.canopen.drives import Drive, drive_label
from drivers.canopen.profile import Cia402State, DriveScaling, EdsError, PdoLayout


class StartupError(RuntimeError):
    """A drive that does not start (one line: which drive, which step, what it answered)."""


class DriveStartup:
    """What `Cia402Master.start <drivers.canopen.master.Cia402Master.start>` does per drive.

    Parameters
    ----------
    master_id
        The master's own node id (the drives consume its heartbeat).
    heartbeat_ms
        The drives' heartbeat period, written to 0x1017 [ms].
    consumer_ms
        The drives' timeout on the master's heartbeat, written to 0x1016:01 [ms].
    clock
        Monotonic clock [s].
    """

    def __init__(
        self, master_id: int, heartbeat_ms: int, consumer_ms: int, clock: Callable[[], float]
    ) -> None:
        self.master_id = master_id
        self.heartbeat_ms = heartbeat_ms
        self.consumer_ms = consumer_ms
        self.clock = clock

    def start(self, network: canopen.Network, drives: Sequence[Drive], timeout: float) -> None:
        """Bring every drive to Switched On, configured for the loop (see
        :mod:`drivers.canopen.master`).

        Parameters
        ----------
        network
            A connected ``canopen.Network`` (its notifier running) on the drives' bus.
        drives
            The drives, started in this order.
        timeout
            Each step's limit (a boot-up, an SDO answer, a state change) [s].

        Raises
        ------
        StartupError
            One line naming the drive, its node id, the step and what the drive answered.
        """
        for drv in drives:
            try:
                self._start_drive(network, drv, timeout)
            except StartupError:
                raise
            except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as exc:
                raise StartupError(f"{drive_label(drv)}: SDO failed: {exc}") from None
            except canopen.nmt.NmtError as exc:
                raise StartupError(f"{drive_label(drv)}: {exc}") from None

    def _start_drive(self, network: canopen.Network, drv: Drive, timeout: float) -> None:
        n = drv.cfg.node_id
        node = canopen.RemoteNode(n, drv.od)
        network.add_node(node)
        try:
            node.sdo.RESPONSE_TIMEOUT = timeout
            node.sdo.MAX_RETRIES = 0
            booted = threading.Event()  # set before the reset: the answer may come at once
            node.nmt.add_heartbeat_callback(lambda state: booted.set() if state == 0 else None)
            node.nmt.send_command(p.NMT_RESET_COMM)
            if not booted.wait(timeout):
                raise StartupError(
                    f"{drive_label(drv)}: no boot-up within {timeout:g} s after NMT reset "
                    "(a wrong node id, or the drive is not on the bus)"
                ) from None
            sdo = node.sdo
            device_type = sdo[p.DEVICE_TYPE].raw
            if device_type & 0xFFFF != p.PROFILE_402:
                raise StartupError(
                    f"{drive_label(drv)}: device type 0x{device_type:08X} is not a CiA 402 drive"
                )
            if p.SUPPORTED_MODES in drv.od and not sdo[p.SUPPORTED_MODES].raw & p.SUPPORTS_CST:
                raise StartupError(f"{drive_label(drv)}: no cyclic synchronous torque (0x6502)")
            try:
                drv.scaling = DriveScaling.from_values(
                    sdo[p.ENCODER_RESOLUTION][1].raw,
                    sdo[p.ENCODER_RESOLUTION][2].raw,
                    sdo[p.FEED_CONSTANT][1].raw,
                    sdo[p.FEED_CONSTANT][2].raw,
                    sdo[p.RATED_TORQUE].raw,
                )
            except EdsError as exc:
                raise StartupError(f"{drive_label(drv)}: {exc}") from None
            self._map(sdo, p.RPDO1_COMM, p.RPDO1_MAP, p.RPDO1_BASE + n, drv.rpdo)
            self._map(sdo, p.TPDO1_COMM, p.TPDO1_MAP, p.TPDO1_BASE + n, drv.tpdo1)
            self._map(sdo, p.TPDO2_COMM, p.TPDO2_MAP, p.TPDO2_BASE + n, drv.tpdo2)
            sdo[p.PRODUCER_HEARTBEAT].raw = self.heartbeat_ms
            sdo[p.CONSUMER_HEARTBEAT][1].raw = (self.master_id << 16) | self.consumer_ms
            sdo[p.QUICK_STOP_OPTION].raw = p.QUICK_STOP_THEN_DISABLED
            sdo[p.MODES_OF_OPERATION].raw = p.MODE_CST
            node.nmt.send_command(p.NMT_START)
            self._switch_on(sdo, drv, timeout)
            # alive and operational as of now (its heartbeats were the notifier's till now)
            drv.status.heartbeat_at, drv.status.nmt_state = self.clock(), p.NMT_OPERATIONAL
        finally:
            network.pop(n, None)

    @staticmethod
    def _map(sdo: Any, comm: int, mapidx: int, cob: int, lay: PdoLayout) -> None:
        """Write one PDO's mapping: disable it, map, enable it synchronous (type 1)."""
        sdo[comm][1].raw = cob | 0x8000_0000
        sdo[mapidx][0].raw = 0
        for k, entry in enumerate(lay.map_entries(), start=1):
            sdo[mapidx][k].raw = entry
        sdo[mapidx][0].raw = len(lay.mapping)
        sdo[comm][2].raw = 1  # synchronous, every SYNC
        sdo[comm][1].raw = cob

    def _switch_on(self, sdo: Any, drv: Drive, timeout: float) -> None:
        """Power state machine to Switched On by SDO (fault reset on the way)."""
        deadline = self.clock() + 4 * timeout
        toggle = False
        while True:
            sw = sdo[p.STATUSWORD].raw
            state = p.state_of(sw)
            drv.status.statusword, drv.status.state = sw, state
            if state == Cia402State.SWITCHED_ON:
                return
            if self.clock() > deadline:
                raise StartupError(
                    f"{drive_label(drv)}: stays in {state.value if state else 'no state'} "
                    f"(statusword 0x{sw:04X}); it does not reach switched on"
                )
            cw = p.next_controlword(state, enable=False)
            if cw == p.CW_FAULT_RESET:
                toggle = not toggle
                cw = p.CW_FAULT_RESET if toggle else p.CW_DISABLE_VOLTAGE
            sdo[p.CONTROLWORD].raw = cw
            time.sleep(0.002)
