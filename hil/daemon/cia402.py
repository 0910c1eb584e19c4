"""The daemon on the CiA 402 profile: its sensor hub with the CANopen master of the drives.

`cia402_hub` builds the `drivers.canopen.master.Cia402Master` of ``[can.cia402]`` and runs
its start-up before the loop, on a ``canopen.Network`` of its own (SDO needs its notifier
thread, which takes every frame of that connection): the network is disconnected before the
loop starts, and the loop reads the bus on its own endpoint, without threads, like the DBC's.
A bad EDS, a wrong node id or a drive that does not start is one line (`HilError`: exit 2).

`Cia402Hub` is `hil.daemon.sensors.SensorHub` with the master in place of the DBC's frames:
each period's RPDOs and SYNC (`Cia402Master.period`) instead of the command frames, the
master's heartbeat, the drives' TPDOs of the newest SYNC as the feedback sample (the
master's SI vectors), the master's named faults beside the safety rules', and quick stop for
the controlled stop's last commands.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from drivers.can.assembly import FeedbackSample
from drivers.can.bus import CanEndpoint, open_bus
from drivers.can.errors import BusError
from drivers.can.frames import NodeState
from drivers.can.protocol import CanProtocol
from drivers.canopen import profile as cp
from drivers.canopen.master import Cia402Master, DriveConfig, StartupError
from drivers.canopen.profile import EdsError
from drivers.mavlink.receiver import ReceiverConfig
from hil.config import CIA402_DRIVES, Config
from hil.daemon.can_link import CanSettings, FrameData
from hil.daemon.sensors import SensorHub
from hil.errors import HilError

log = logging.getLogger("hil.daemon")


def cia402_master(cfg: Config) -> Cia402Master:
    """The master of the drives of ``[can.cia402]`` (`HilError` for a bad EDS or id)."""
    c = cfg.can.cia402
    eds = Path(c.eds) if c.eds else cp.EDS_PATH
    drives = [DriveConfig(n, getattr(c.node_ids, n), eds) for n in CIA402_DRIVES]
    try:
        return Cia402Master(
            drives,
            master_id=c.master_id,
            heartbeat_ms=c.heartbeat_ms,
            consumer_ms=c.consumer_ms,
            node_timeout_s=c.node_timeout_s,
        )
    except EdsError as exc:
        raise HilError(f"can.cia402: {exc}") from None


def start_drives(master: Cia402Master, can_settings: CanSettings, timeout: float) -> None:
    """The master's start-up on a network of its own, disconnected when it is done.

    Raises
    ------
    HilError
        The bus does not open, or a drive does not start (one line).
    """
    import canopen

    # one line per SDO transfer at INFO: the start-up's own lines say what matters
    logging.getLogger("canopen").setLevel(max(logging.WARNING, log.getEffectiveLevel()))
    # the bus opened as the loop opens its own (drivers.can.bus.open_bus: the desk's bench bus
    # too, which python-can does not know by name), handed to canopen with its notifier
    try:
        bus = open_bus(
            can_settings.interface,
            can_settings.channel,
            can_settings.bitrate,
            can_settings.fd,
            **dict(can_settings.options),
        )
    except BusError as exc:
        raise HilError(f"CiA 402 start-up: cannot open {exc}") from None
    net = canopen.Network(bus)
    net.connect()
    try:
        master.start(net, timeout=timeout)
    except (StartupError, EdsError) as exc:
        raise HilError(f"CiA 402 start-up: {exc}") from None
    finally:
        net.disconnect()
    log.info("CiA 402 drives started: %s", ", ".join(master.drives))


def cia402_hub(
    cfg: Config, protocol: CanProtocol, can_settings: CanSettings, imu: ReceiverConfig
) -> Cia402Hub:
    """The daemon's hub on the CiA 402 profile, its drives started (see the module)."""
    master = cia402_master(cfg)
    start_drives(master, can_settings, cfg.can.cia402.startup_timeout_s)
    return Cia402Hub(protocol, can_settings, imu, master)


class Cia402Hub(SensorHub):
    """`SensorHub` whose drives are CiA 402 drives led by `master` (see the module)."""

    resends_commands = False

    def __init__(
        self,
        protocol: CanProtocol,
        can_settings: CanSettings,
        imu: ReceiverConfig,
        master: Cia402Master,
    ) -> None:
        self.master = master  # (before the hub: its own ids are the master's)
        # the master names its drives' lost heartbeats itself (node_lost:<drive>): the view
        # shows none of the DBC's drive nodes
        super().__init__(protocol, can_settings, imu, drive_nodes=())
        self._answered = 0  # the SYNC count of the newest feedback sample

    def _own_can_ids(self) -> frozenset[int]:
        return self.master.transmit_ids

    def _can_opened(self, endpoint: CanEndpoint) -> None:
        if self.master.sync_count == 0:
            # The drives sample on SYNC: the first (disabled, brakes on) asks for the first
            # sample, which a lockstep loop waits for before its first command.
            endpoint.send_data(self.master.period([0.0] * 10, False))

    def _read_can(self, endpoint: CanEndpoint) -> None:
        msgs = endpoint.poll(0.0)
        if not msgs:
            return
        at = self.clock()
        m = self.master
        for msg in msgs:
            if not m.feed(msg.arbitration_id, bytes(msg.data), at):
                self.can_bad_frames += 1
        if m.sync_count > self._answered and m.complete():
            self._answered = m.sync_count
            q, qd, e = m.vectors()
            sample = FeedbackSample(
                qm=q[1:3],
                qm_dot=qd[1:3],
                qm_force=e[1:3],
                qr=q[3:10],
                qr_dot=qd[3:10],
                qr_tau=e[3:10],
                seq=m.sync_count & 0xFF,
                node_seq={},
                t_oldest=at,
                t_newest=at,
            )
            self.drive.completed_sample(sample, at)

    def command_frames(self, u: NDArray[np.float64], seq: int, enable: bool) -> list[FrameData]:
        return self.master.period(u.tolist(), enable)

    def stop_frames(self, seq: int) -> list[FrameData]:
        self.master.quick_stop(True)
        return self.master.period([0.0] * 10, False)

    def heartbeat_frame(self, state: NodeState, counter: int) -> FrameData:
        return self.master.heartbeat()

    def drive_faults(self, now: float) -> list[str]:
        return sorted(self.master.faults(now))
