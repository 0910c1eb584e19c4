"""The plant process on the CiA 402 profile: the MuJoCo plant behind emulated CANopen drives.

`Cia402PlantProcess` is `sim_bridge.process.PlantProcess` with its DBC drive nodes replaced by
`sim_bridge.cia402_nodes.Cia402Drives` (the same EDS as the master's); the physics, the IMU,
the fault script's physics and IMU events and the ground-truth log are the same. The loop
serves every frame the drives get (NMT, SDO, RPDOs, SYNC, the master's heartbeat) and sends
what they produce (SDO answers, boot-ups, EMCY, heartbeats).

- ``lockstep``: SYNC is the plant's step. The first SYNC samples the state the run starts
  from: the plant sends its IMU message and every drive's TPDOs, without a step. At each SYNC
  after it the drives apply the RPDOs received before it, the plant advances one control
  period and sends the step's IMU message (stamped with its simulated time) and then every
  drive's TPDOs: the master answers the TPDOs of SYNC k with the RPDOs of SYNC k + 1, and the
  plant's step k is the command that answered sample k, as in the offline loop (``hil
  simulate --wire``). Without a SYNC for ``lockstep_resend_s`` the plant resends the last
  sample (a lost frame).
- ``realtime``: paced by the wall clock; each drive holds its newest target, and a SYNC is
  answered at once with the TPDOs of the state at that moment.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import can
import numpy as np
from numpy.typing import NDArray

from description.names import QM, QR
from drivers.canopen import profile as cp
from drivers.canopen.profile import EdsError
from drivers.realtime import PeriodGrid
from sim_bridge.cia402_nodes import Cia402Drives
from sim_bridge.errors import PlantError
from sim_bridge.process import CATCH_UP_PERIODS, PlantProcess, PlantSettings

log = logging.getLogger("hil.plant")

Vector = NDArray[np.float64]


def _messages(frames: list[tuple[int, bytes]]) -> list[can.Message]:
    return [
        can.Message(arbitration_id=cob, is_extended_id=False, dlc=len(data), data=data)
        for cob, data in frames
    ]


class Cia402PlantProcess(PlantProcess):
    """The plant loop with CiA 402 drives; `run()` as `PlantProcess.run`.

    Parameters
    ----------
    settings
        As for `PlantProcess` (``feedback_rate_hz``, ``command_timeout_s`` and
        ``controller_timeout_s`` do not apply: the drives answer SYNC and judge the master by
        its heartbeat, 0x1016).
    node_ids
        Node id of each drive, by name (`drivers.canopen.master.DRIVE_NAMES`).
    eds
        The drives' EDS file.

    Raises
    ------
    PlantError
        The EDS cannot serve the drives, or the fault script names a fault or node of the DBC
        profile (one line).
    """

    DRIVE_PROFILE = "cia402"

    def __init__(
        self, settings: PlantSettings, node_ids: dict[str, int], eds: str | Path = cp.EDS_PATH
    ) -> None:
        super().__init__(settings)
        # one line per SDO transfer at INFO (the master's start-up): not the plant's business
        logging.getLogger("canopen").setLevel(logging.WARNING)
        try:
            self.drives = Cia402Drives(node_ids, eds)
        except EdsError as exc:
            raise PlantError(f"emulated CiA 402 drives: {exc}") from None
        self.faults.check_profile(
            self.DRIVE_PROFILE,
            {d.name: cp.HEARTBEAT_BASE + d.node_id for d in self.drives.drives},
        )
        self._faulted: dict[str, int] = {}  # drives the script holds in Fault, their EMCY code
        self._syncs_seen = 0
        self._last_sample: list[tuple[int, bytes]] = []

    # ---- the hooks of PlantProcess --------------------------------------------------
    def _own_ids(self) -> frozenset[int]:
        return self.drives.own_ids

    def _drive_brakes(self) -> NDArray[np.bool_]:
        return self.drives.brakes()

    def _receive(self, timeout: float) -> None:
        """Wait up to `timeout` [s] for frames and feed every one to the drives (through the
        fault script); a SYNC in real time is answered at once."""
        assert self._endpoint is not None
        msgs = self._endpoint.poll(timeout)
        if not msgs:
            return
        now = time.monotonic()
        self.stats.frames_received += len(msgs)
        faults = self.faults
        for m in msgs:
            if faults.active and not faults.rx(m):
                continue
            if self.drives.feed(m.arbitration_id, bytes(m.data), now):
                self._syncs_seen += 1
                if self.s.mode == "realtime":
                    self._send_tpdos()
        self._flush_outbox()

    def _drive_fault_script(self) -> None:
        """The script's drive faults at the plant's time: a drive whose fault starts goes to
        Fault (its EMCY frame, unless the code is 0), one whose fault ended has its cause
        cleared (EMCY 'no error'); called before the drives' output is applied."""
        if not self.faults.events:
            return
        self.faults.advance(self.plant.time)
        now = {ev.node: ev.code for ev in self.faults.of("drive_fault")}
        for name, code in now.items():
            if name not in self._faulted:
                self._faulted[name] = code
                if code:
                    self.drives.emcy(name, code)
                else:
                    self.drives.drive(name).fault(0)  # the statusword alone shows it
        for name in [n for n in self._faulted if n not in now]:
            del self._faulted[name]
            self.drives.clear(name)
        self._flush_outbox()

    def _flush_outbox(self) -> None:
        out = self.drives.take_outbox()
        if out:
            self._send(_messages(out))

    def _send_tpdos(self) -> None:
        q, qd = self._q, self._qdot
        self.plant.read_state(q, qd)
        pos, vel = np.zeros(10), np.zeros(10)
        pos[0], vel[0] = q[2], qd[2]  # yaw: the propeller turns the platform
        pos[1:3], vel[1:3] = q[QM], qd[QM]
        pos[3:10], vel[3:10] = q[QR], qd[QR]
        frames = self.drives.tpdos(pos.tolist(), vel.tolist(), self._applied.tolist())
        self._last_sample = frames
        if frames:
            self._send(_messages(frames))
            self.stats.samples_sent += 1

    def _housekeeping(self, now: float) -> None:
        """The drives' supervision and heartbeats (CAN), the IMU's heartbeat (MAVLink, 1 Hz)."""
        assert self._endpoint is not None and self._sender is not None
        self.drives.check(now)
        self._flush_outbox()
        beats = self.drives.heartbeats(now, 1.0 / self.s.heartbeat_rate_hz)
        if beats:
            self._send(_messages(beats))
        late = self.faults.due(now)
        if late:
            self._endpoint.send(late)
        if now - self._last_imu_heartbeat >= 1.0:
            self._last_imu_heartbeat = now
            self._sender.send_heartbeat()

    # ---- loops ----------------------------------------------------------------------
    def _run_lockstep(self) -> None:
        s, p = self.s, self.plant
        self._publish_sample()  # the IMU of the state before the first SYNC
        last = time.monotonic()
        sampled = False  # the first SYNC came (and was answered with the initial state)
        while not self._done():
            seen = self._syncs_seen
            self._receive(min(0.01, self._until_due()))
            now = time.monotonic()
            self._housekeeping(now)
            if self._syncs_seen == seen:
                if now - last > s.lockstep_resend_s and self._last_sample:
                    self.stats.resends += 1
                    self._publish_sample(resend=True)
                    last = now
                continue
            if not sampled:
                # The first SYNC samples the state the run starts from (as the DBC's sample 0):
                # the daemon's first command answers it, the plant's first step is that
                # command's, as offline (`hil simulate`).
                sampled = True
                self._publish_sample(resend=True, fresh_tpdos=True)
                last = time.monotonic()
                continue
            # one step per SYNC, however many came in this read
            self._drive_fault_script()
            self._apply(self.drives.output())
            p.step(self.n_sub)
            self.stats.steps += 1
            self._publish_sample()
            last = time.monotonic()

    def _publish_sample(self, resend: bool = False, fresh_tpdos: bool = False) -> None:
        """The step's IMU message, then the drives' TPDOs (the master waits on those); a
        `resend` sends the same IMU message and TPDOs again (`fresh_tpdos`: TPDOs sampled
        now, for a SYNC)."""
        if not resend:
            self.faults.advance(self.plant.time)
            self.imu.sample(self.plant)
            self._pending_imu = self.imu.due(self.plant.time)[-1]
        if self._pending_imu is not None and self._sender is not None:
            self._send_imu(self._pending_imu)
        if resend and self._last_sample and not fresh_tpdos:
            self._send(_messages(self._last_sample))
        elif self._endpoint is not None:
            self._send_tpdos()

    def _run_realtime(self) -> None:
        s, p = self.s, self.plant
        imu_every = max(1, round(1.0 / (s.imu_rate_hz * p.timestep)))
        grid = PeriodGrid(s.period, catch_up=CATCH_UP_PERIODS)
        step = 0
        while not self._done():
            now = grid.wait(self._stop)
            grid.started(now)
            self.stats.overruns = grid.counters.late_starts
            self.stats.lost_periods = grid.counters.lost_periods
            self._receive(0.0)
            self._housekeeping(now)
            self._drive_fault_script()
            self._apply(self.drives.output())
            step = self._substeps(step, imu_every)
            self.stats.steps += 1
