"""`hil plant`: the virtual plant as a process that plays the hardware over the real buses.

It runs the MuJoCo plant, takes the commands from CAN (as the drives would), applies them,
publishes the drives' feedback frames and heartbeats, and acts as the platform's MAVLink IMU.
Two timing modes:

- ``realtime``: paced by the wall clock; the newest complete command is held (zero-order hold)
  and drives output zero when commands are older than their timeout.
- ``lockstep``: the plant publishes the sample of step k (feedback seq k mod 256, one IMU
  message stamped with the simulated time) and advances one control period only once the
  complete command with seq k has arrived, as PX4's lockstep simulation does; it resends the
  sample when no command comes back in time (a lost frame), so it is deterministic and free to
  run faster than real time. In lockstep the IMU sends one message per control period, stamped
  with the step's simulated time (the daemon matches it to the feedback by that stamp), and
  the transport latency setting is ignored.

The plant writes its own ground truth to ``plant_log.csv`` (description.state_log), with a last
column ``brakes``: the bit mask of the engaged brakes (bit i for u's entry i). A fault script
(sim_bridge.faults) acts on what the plant sends and receives and on its physics.

The loop has the process to itself and reads its socket itself (no reader thread). While no
fault acts, frames go between the bus and the drives without a ``can.Message`` each
(`CanEndpoint.poll_frames`, `CanEndpoint.send_data`); a fault script works on messages, so
while one of its events acts the message path is taken. The plant's state is read once per use
into preallocated arrays, the brakes are set only when the drives change them, and the log row
is filled in place (lockstep formats the log in blocks). In real time a plant that falls
behind says so: a warning when periods are lost (then at most every 10 s), and the count with
its share of the wall clock's periods in the last line, a warning then.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import can
import numpy as np
from numpy.typing import NDArray

from description.names import QM, QR
from description.params import SystemParams
from description.state_log import LOG_EXTRA, LOG_Q, LOG_QDOT, LOG_U, LOG_XC, StateLogWriter
from drivers.can.bus import CanEndpoint
from drivers.can.errors import BusError
from drivers.can.frames import Node
from drivers.can.message import to_messages
from drivers.can.protocol import CanProtocol
from drivers.can.sequence import wrap_seq
from drivers.mavlink.errors import MavlinkError
from drivers.mavlink.sender import ImuSender
from drivers.realtime import PeriodGrid, RealtimeSettings, apply_realtime
from sim_bridge.drive_nodes import DRIVE_NODES, DriveNodes
from sim_bridge.errors import PlantError
from sim_bridge.faults import FaultEvent, FaultInjector
from sim_bridge.imu import ImuEmulator, ImuErrorModel, ImuSample
from sim_bridge.plant import MujocoPlant, steps_per_period

log = logging.getLogger("hil.plant")

#: Real time: periods a late plant catches up in a burst before it loses them.
CATCH_UP_PERIODS = 5

#: Lockstep: rows of the ground-truth log formatted and written at once. 256 rows are 1.28 s
#: simulated at 200 Hz (a quarter of a second of wall time at 5x real time): what a plant that
#: is killed (SIGKILL, no flush) loses at most beside the file's own buffer; formatting in
#: blocks of 256 costs per row what blocks of 4096 do.
LOCKSTEP_LOG_BLOCK = 256

Vector = NDArray[np.float64]


@dataclass(frozen=True)
class PlantSettings:
    """Everything the plant process needs (hil builds it from the configuration).

    Attributes
    ----------
    params
        The plant's true physical parameters.
    period
        Control period [s]: the lockstep step, and the pace of the real-time loop.
    mode
        ``"realtime"`` or ``"lockstep"``.
    duration
        Stop after this much simulated time [s]; None runs until stopped.
    initial_q : (12,)
        Initial state (at rest).
    can_interface, can_channel, can_bitrate, can_fd, can_options
        The python-can bus.
    mavlink_url
        Where the IMU sends (a pymavlink connection string, e.g. ``udpout:127.0.0.1:14550``).
    mavlink_signing_key
        32-byte MAVLink 2 key the IMU signs every message with (None: unsigned).
    imu_rate_hz, imu_message, imu_errors
        IMU output rate, message kind (attitude, quaternion, both) and error model.
    feedback_rate_hz
        Rate of the drives' feedback frames in real time [Hz].
    heartbeat_rate_hz
        Rate of the nodes' heartbeats [Hz].
    command_timeout_s
        The drives output zero when the newest command is older than this [s].
    controller_timeout_s
        ... or when the controller's heartbeat is older than this [s].
    lockstep_resend_s
        Lockstep: resend the sample after this long without the matching command [s].
    joint_damping
        Viscous damping on every joint (model error the controller does not know) [SI].
    log_path, log_decimation
        Ground-truth log and its decimation (every n-th control period).
    faults, fault_seed
        The fault script (sim_bridge.faults) and the seed of its random choices.
    brake_engage_s
        Delay between a drive asking for its brake and the brake holding [s] (simulated).
    realtime
        How the process asks to be scheduled (`drivers.realtime`; time-sharing by default).
    """

    params: SystemParams
    period: float
    mode: Literal["realtime", "lockstep"]
    duration: float | None
    initial_q: tuple[float, ...] = (0.0,) * 12
    can_interface: str = "socketcan"
    can_channel: str | None = "vcan0"
    can_bitrate: int | None = 1_000_000
    can_fd: bool = False
    can_options: dict[str, Any] = field(default_factory=dict)
    mavlink_url: str = "udpout:127.0.0.1:14550"
    mavlink_signing_key: bytes | None = field(default=None, repr=False)
    imu_rate_hz: float = 200.0
    imu_message: Literal["attitude", "quaternion", "both"] = "both"
    imu_errors: ImuErrorModel = field(default_factory=ImuErrorModel)
    feedback_rate_hz: float = 200.0
    heartbeat_rate_hz: float = 10.0
    command_timeout_s: float = 0.1
    controller_timeout_s: float = 0.3
    lockstep_resend_s: float = 0.05
    joint_damping: float = 0.0
    log_path: Path | None = None
    log_decimation: int = 1
    faults: tuple[FaultEvent, ...] = ()
    fault_seed: int = 1
    brake_engage_s: float = 0.02
    realtime: RealtimeSettings = field(default_factory=RealtimeSettings)


@dataclass
class PlantStats:
    """What the plant process counted."""

    steps: int = 0
    samples_sent: int = 0
    resends: int = 0
    overruns: int = 0  # real time: periods started more than a period late (caught up)
    lost_periods: int = 0  # real time: periods skipped, far behind (simulated time lags)
    imu_messages: int = 0
    frames_received: int = 0


class PlantProcess:
    """The plant loop; `run()` blocks until the duration is reached or `stop()` is called.

    Raises
    ------
    PlantError
        The fault script names a fault or node of another drive profile (one line).
    """

    #: The drives' protocol this plant speaks (``can.profile``).
    DRIVE_PROFILE = "pendulum-hil"

    def __init__(self, settings: PlantSettings) -> None:
        self.s = settings
        self.n_sub = steps_per_period(settings.period)
        self.plant = MujocoPlant(
            settings.params,
            joint_damping=settings.joint_damping,
            brake_engage_s=settings.brake_engage_s,
        )
        self.faults = FaultInjector(settings.faults, seed=settings.fault_seed)
        if self.DRIVE_PROFILE == "pendulum-hil":
            self.faults.check_profile(
                self.DRIVE_PROFILE, {n.name: 0x700 + int(n) for n in DRIVE_NODES}
            )
        self.plant.reset(np.asarray(settings.initial_q, dtype=float))
        self.protocol = CanProtocol()
        # In lockstep the drives judge the controller by its commands: one arrives for every
        # step by construction, and wall-clock heartbeat timing would make runs depend on how
        # fast the machine is. In real time the protocol's heartbeat rule applies.
        self.nodes = DriveNodes(
            self.protocol,
            command_timeout=settings.command_timeout_s,
            controller_timeout=(
                math.inf if settings.mode == "lockstep" else settings.controller_timeout_s
            ),
            heartbeat_period=1.0 / settings.heartbeat_rate_hz,
        )
        errors = settings.imu_errors
        if settings.mode == "lockstep" and errors.latency > 0:
            # A lockstep sample belongs to its step (the daemon matches them by time), so
            # transport latency is a real-time feature only.
            log.warning("imu latency %.3f s is ignored in lockstep", errors.latency)
            errors = replace(errors, latency=0.0)
        self.imu = ImuEmulator(errors)
        self.stats = PlantStats()
        self._stop = threading.Event()
        self._endpoint: CanEndpoint | None = None
        self._sender: ImuSender | None = None
        self._log: StateLogWriter | None = None
        self._applied = np.zeros(10)
        self._brakes_asked = np.zeros(10, dtype=bool)
        self._wrench = (np.zeros(3), np.zeros(3))  # the external wrench last set on the plant
        self._wrench_on = False  # ... and whether it is not zero
        # The plant's state, read once per use into these (no allocation per period).
        self._q = np.zeros(12)
        self._qdot = np.zeros(12)
        self._last_imu_heartbeat = -math.inf
        self._pending_imu: ImuSample | None = None

    # ---- lifecycle ------------------------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to end (thread- and signal-safe)."""
        self._stop.set()

    def open(self) -> None:
        """Open the CAN bus and the MAVLink link (raises PlantError with one line)."""
        s = self.s
        try:
            self._endpoint = CanEndpoint.open(
                s.can_interface,
                s.can_channel,
                own_ids=self._own_ids(),
                bitrate=s.can_bitrate,
                fd=s.can_fd,
                **s.can_options,
            )
        except BusError as exc:
            raise PlantError(f"cannot open the CAN bus: {exc}") from None
        try:
            self._sender = ImuSender(s.mavlink_url, signing_key=s.mavlink_signing_key)
        except MavlinkError as exc:
            self._endpoint.close()
            raise PlantError(f"cannot open the IMU link {s.mavlink_url}: {exc}") from None
        if s.log_path is not None:
            # Lockstep writes the log in large blocks (a run's speed is its throughput); real
            # time a row per period, so that no period pays for formatting a block.
            self._log = StateLogWriter(
                s.log_path,
                decimation=s.log_decimation,
                extra_columns=("brakes",),
                block_rows=LOCKSTEP_LOG_BLOCK if s.mode == "lockstep" else 1,
            )

    def _own_ids(self) -> frozenset[int]:
        """The ids the plant's drives send (its endpoint drops them when they come back)."""
        return self.nodes.own_ids

    def _drive_brakes(self) -> NDArray[np.bool_]:
        """Which entries of u the drives brake now (10,)."""
        return self.nodes.brakes()

    def close(self) -> None:
        """Close buses and flush the log."""
        if self._log is not None:
            self._log.close()
        if self._sender is not None:
            self._sender.close()
        if self._endpoint is not None:
            self._endpoint.close()

    # ---- I/O helpers ----------------------------------------------------------------
    def _receive(self, timeout: float) -> None:
        """Wait up to `timeout` [s] for a frame, then take everything already queued.

        The burst is fed to the drives at one time, when it was received.
        """
        assert self._endpoint is not None
        faults = self.faults
        if faults.active:  # the script filters the frames as they came (can.Message)
            msgs = self._endpoint.poll(timeout)
            if not msgs:
                return
            now = time.monotonic()
            self.stats.frames_received += len(msgs)
            self.nodes.feed_all([m for m in msgs if faults.rx(m)], now)
            return
        # no fault acts: decoded straight from the bus (no can.Message per frame on the bench)
        frames, rejected = self._endpoint.poll_frames(self.protocol, timeout)
        if not frames and not rejected:
            return
        now = time.monotonic()
        self.stats.frames_received += len(frames) + len(rejected)
        self.nodes.feed_frames(frames, now, rejected=len(rejected))

    def _send(self, frames: list[can.Message]) -> None:
        """Send through the fault script (frames may be lost, corrupted or held)."""
        assert self._endpoint is not None
        out = self.faults.tx(frames, time.monotonic())
        if out:
            self._endpoint.send(out)

    def _send_feedback(self, seq: int) -> None:
        assert self._endpoint is not None
        p, u, q, qd = self.plant, self._applied, self._q, self._qdot
        p.read_state(q, qd)
        if self.faults.active:  # the script acts on can.Message frames
            frames = self.protocol.encode_feedback(
                q[QM], qd[QM], u[1:3], q[QR], qd[QR], u[3:10], wrap_seq(seq)
            )
            self._send(to_messages(frames))
        else:
            self._endpoint.send_data(
                self.protocol.encode_feedback(
                    q[QM], qd[QM], u[1:3], q[QR], qd[QR], u[3:10], wrap_seq(seq)
                )
            )
        self.stats.samples_sent += 1
        forger = self.faults.second_sender()
        if forger is not None:
            node, offset = forger
            qm, qr = p.mass_positions(), p.arm_positions()
            if node.startswith("MASS"):
                qm = qm + offset
            else:
                qr = qr + offset
            forged = self.protocol.encode_feedback(
                qm, p.mass_velocities(), u[1:3], qr, p.arm_velocities(), u[3:10], wrap_seq(seq)
            )
            ids = set(self.protocol.transmit_ids(Node[node])) - {0x700 + int(Node[node])}
            mine = [f for f in forged if f[0] in ids]
            self._endpoint.send_data(mine)  # another sender: not through this node's faults
            self.faults.count_forged(len(mine))

    def _send_imu(self, measured: ImuSample) -> None:
        assert self._sender is not None
        sample = self.faults.imu(measured)
        if sample is None:
            return
        kind = self.s.imu_message
        if kind in ("attitude", "both"):
            self._sender.send_attitude(sample.time_boot_ms, sample.rotation, sample.omega_body)
        if kind in ("quaternion", "both"):
            self._sender.send_attitude_quaternion(
                sample.time_boot_ms, sample.rotation, sample.omega_body
            )
        self.stats.imu_messages += 1

    def _housekeeping(self, now: float) -> None:
        """Heartbeats of the drive nodes (CAN) and of the IMU (MAVLink, 1 Hz)."""
        assert self._endpoint is not None and self._sender is not None
        frames = self.nodes.heartbeats(now)
        if frames:
            self._send(frames)
        late = self.faults.due(now)
        if late:
            self._endpoint.send(late)
        if now - self._last_imu_heartbeat >= 1.0:
            self._last_imu_heartbeat = now
            self._sender.send_heartbeat()

    def _apply(self, u: Vector) -> None:
        p, faults = self.plant, self.faults
        t = p.time
        faults.advance(t)
        if faults.active or self._wrench_on:
            force, torque = faults.wrench()  # zero once the last gust has ended
            self._set_wrench(force, torque)
        payload = faults.payload_change()
        if payload:
            p.add_arm_payload(payload)
        brakes = self._drive_brakes()
        if brakes is not self._brakes_asked:  # the same object while the brakes stay as asked
            if not np.array_equal(brakes, self._brakes_asked):
                held = [n.name.lower() for n, idx in DRIVE_NODES.items() if brakes[idx[0]]]
                log.info(
                    "brakes at t = %.3f s (monotonic %.3f s): %s",
                    t,
                    time.monotonic(),
                    ", ".join(held) or "released",
                )
            self._brakes_asked = brakes
            p.set_brakes(brakes)
        self._applied = p.apply(u)
        q, qd = self._q, self._qdot
        p.read_state(q, qd)
        limit = p.params.rail_travel - 1e-3
        qm_x, qm_y = q[QM].tolist()
        self.nodes.set_end_stop(Node.MASS_DRIVE_X, abs(qm_x) >= limit)
        self.nodes.set_end_stop(Node.MASS_DRIVE_Y, abs(qm_y) >= limit)
        if self._log is not None:
            row = self._log.next_row()
            if row is not None:
                row[0] = t
                row[LOG_Q] = q
                row[LOG_XC] = p.data.subtree_com[0, :2]
                row[LOG_QDOT] = qd
                row[LOG_U] = self._applied
                row[LOG_EXTRA] = p.brake_mask

    def _set_wrench(self, force: Vector, torque: Vector) -> None:
        """Put the external wrench on the platform when it differs from the one it has."""
        old_force, old_torque = self._wrench
        if not (np.array_equal(force, old_force) and np.array_equal(torque, old_torque)):
            self.plant.set_external_wrench(force, torque)
            self._wrench = (np.array(force, dtype=float), np.array(torque, dtype=float))
            self._wrench_on = bool(self._wrench[0].any() or self._wrench[1].any())

    def _until_due(self) -> float:
        """Seconds until the next delayed frame is due (0.01 when none)."""
        nxt = self.faults.next_due()
        return 0.01 if nxt is None else max(0.0, nxt - time.monotonic())

    def _done(self) -> bool:
        d = self.s.duration
        return self._stop.is_set() or (d is not None and self.plant.time >= d - 1e-9)

    # ---- loops ----------------------------------------------------------------------
    def run(self) -> PlantStats:
        """Open, run the configured mode until done, close; returns the counters."""
        self.open()
        # The plant's loop has the process to itself (no reader threads): the scheduler's
        # settings, the start-up heap frozen out of later collections (a full collection of a
        # big heap pauses a 1 kHz loop for many periods).
        apply_realtime(self.s.realtime, log)
        try:
            log.info(
                "plant running: %s, %.0f Hz control, CAN %s, IMU -> %s",
                self.s.mode,
                1.0 / self.s.period,
                self._endpoint.label if self._endpoint else "?",
                self.s.mavlink_url,
            )
            if self.s.mode == "lockstep":
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            self.close()
        st = self.stats
        log.log(
            logging.WARNING if st.lost_periods else logging.INFO,
            "plant stopped at t = %.3f s: %d steps, %d resends, %d overruns, %d lost periods "
            "(%.2f %% of the wall clock's), %d clamps",
            self.plant.time,
            st.steps,
            st.resends,
            st.overruns,
            st.lost_periods,
            100.0 * st.lost_periods / max(1, st.steps + st.lost_periods),
            self.plant.saturation.total,
        )
        if self.faults.events:
            done = asdict(self.faults.counters)
            log.info("faults injected: %s", " ".join(f"{k}={v}" for k, v in done.items()))
        return self.stats

    def _run_lockstep(self) -> None:
        s, p = self.s, self.plant
        k = 0
        self._publish_lockstep(k)
        while not self._done():
            deadline = time.monotonic() + s.lockstep_resend_s
            command = None
            while command is None and not self._stop.is_set():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self.stats.resends += 1
                    self._publish_lockstep(k, resend=True)
                    deadline = time.monotonic() + s.lockstep_resend_s
                    continue
                self._receive(min(remaining, 0.01, self._until_due()))
                self._housekeeping(time.monotonic())
                command = self.nodes.command_for(wrap_seq(k))
            if command is None:
                break
            # The command of step k is fresh by construction: judged at the time it completed,
            # so a pause of this process cannot time it out (the run stays deterministic); the
            # drive rules (estop, enable, controller heartbeat) still apply.
            self._apply(
                self.nodes.output(
                    self.nodes.command_time, self.plant.saturation_mask(), self.plant.brakes_on
                )
            )
            p.step(self.n_sub)
            self.stats.steps += 1
            k += 1
            self._publish_lockstep(k)

    def _publish_lockstep(self, k: int, resend: bool = False) -> None:
        """Send the sample of step k: its IMU message, then its feedback frames.

        The IMU goes first: the daemon answers once the feedback set is complete, and then
        its IMU message is already there (it is not waited for, however loaded the machine).
        """
        if not resend:
            self.faults.advance(self.plant.time)
            self.imu.sample(self.plant)
            self._pending_imu = self.imu.due(self.plant.time)[-1]
        if self._pending_imu is not None:
            self._send_imu(self._pending_imu)
        self._send_feedback(k)

    def _substeps(
        self, step: int, imu_every: int, each: Callable[[int], None] | None = None
    ) -> int:
        """One control period of physics in real time: `n_sub` steps from physics step
        `step`, the IMU sampled every `imu_every` steps and its due samples sent, then
        `each(step)` after every step (the drives' feedback); returns the step count."""
        p = self.plant
        for _ in range(self.n_sub):
            p.step(1)
            step += 1
            if step % imu_every == 0:
                self.imu.sample(p)
            for sample in self.imu.due(p.time):
                self._send_imu(sample)
            if each is not None:
                each(step)
        return step

    def _run_realtime(self) -> None:
        s, p = self.s, self.plant
        feedback_every = max(1, round(1.0 / (s.feedback_rate_hz * p.timestep)))
        imu_every = max(1, round(1.0 / (s.imu_rate_hz * p.timestep)))
        # A few late periods are caught up in a burst (simulated time keeps pace with the
        # wall clock); far behind, the periods are lost: counted, and logged.
        grid = PeriodGrid(s.period, catch_up=CATCH_UP_PERIODS)
        step = 0
        seq = 0
        reported = 0  # lost periods already logged

        def feedback(step: int) -> None:
            nonlocal seq
            if step % feedback_every == 0:
                self._send_feedback(seq)
                seq += 1

        last_report = -math.inf
        while not self._done():
            now = grid.wait(self._stop)
            grid.started(now)
            lost = grid.counters.lost_periods
            if lost != reported and now - last_report >= 10.0:
                log.warning(
                    "plant cannot keep up at %.0f Hz: %d control periods lost so far "
                    "(simulated time falls behind the wall clock)",
                    1.0 / s.period,
                    lost,
                )
                reported, last_report = lost, now
            self.stats.overruns = grid.counters.late_starts
            self.stats.lost_periods = lost
            self._receive(0.0)
            self._housekeeping(now)
            self._apply(self.nodes.output(now, self.plant.saturation_mask(), self.plant.brakes_on))
            step = self._substeps(step, imu_every, feedback)
            self.stats.steps += 1
