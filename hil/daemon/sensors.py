"""The daemon's inputs: CAN and MAVLink, read by the loop itself, as a snapshot.

The loop reads both sockets itself, with no reader threads and no hand-off between threads:
`SensorHub.poll` opens what is not open yet (`CanLink`, `ImuLink`: once a second, saying so,
while the bus or the endpoint is not there), waits with ``select`` on both descriptors, and
hands what arrives to its link (the IMU's samples) or decodes it for `DriveInputs` (feedback
sets, heartbeats, e-stops; a foreign command counted). The loop waits in
`SensorHub.wait_for_sample_set` (real time: until a complete sample set, so it computes the
moment the set is complete), `SensorHub.pump` (real time: until a given time) or
`SensorHub.wait_for_change` (lockstep: until anything new), all of which read the sockets
meanwhile, and takes a `SensorView` snapshot.
"""

from __future__ import annotations

import math
import select
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from drivers.can.assembly import FeedbackAssembler, FeedbackSample
from drivers.can.bus import CanEndpoint
from drivers.can.frames import Node, NodeState
from drivers.can.plausibility import FeedbackPlausibility
from drivers.can.protocol import CanProtocol
from drivers.mavlink.receiver import AttitudeSample, ReceiverConfig
from hil.config import Config
from hil.daemon.can_link import CanLink, CanSettings, FrameData
from hil.daemon.drive_inputs import DRIVE_NODES, DriveInputs
from hil.daemon.imu_link import ImuLink
from hil.daemon.safety import InputChecks
from hil.daemon.sensor_config import can_settings, feedback_plausibility, receiver_config

_NODE_NAMES = {n: n.name.lower() for n in Node}


@dataclass(frozen=True)
class SensorView:
    """A consistent snapshot of the inputs at one instant.

    Attributes
    ----------
    can_open, imu_open
        Whether each link is up.
    feedback
        Newest complete CAN feedback sample (None before the first).
    feedback_completed
        Monotonic time the newest sample completed [s].
    imu
        Newest accepted attitude sample (None before the first).
    imu_count
        Number of accepted attitude samples so far.
    node_seen
        Monotonic time of each drive node's last heartbeat [s] (None: never).
    node_states
        Each drive node's last reported state name.
    estop
        The ESTOP latch is set.
    checks
        What the plausibility checks found.
    """

    can_open: bool
    imu_open: bool
    feedback: FeedbackSample | None
    feedback_completed: float | None
    imu: AttitudeSample | None
    imu_count: int
    node_seen: dict[str, float | None]
    node_states: dict[str, str]
    estop: bool
    checks: InputChecks = field(default_factory=InputChecks)


def sensor_hub(cfg: Config, protocol: CanProtocol) -> SensorHub:
    """The daemon's `SensorHub` for `cfg` (fails fast on a permanent configuration error)."""
    if cfg.can.profile == "cia402":
        from hil.daemon.cia402 import cia402_hub

        return cia402_hub(cfg, protocol, can_settings(cfg), receiver_config(cfg))
    return SensorHub(
        protocol,
        can_settings(cfg),
        receiver_config(cfg),
        plausibility=feedback_plausibility(cfg, protocol),
    )


class SensorHub:
    """The daemon's inputs: its `CanLink`, `ImuLink` and `DriveInputs`, read by `poll`.

    Attributes
    ----------
    can, imu
        The links.
    drive
        What the drives' frames said (the feedback, the e-stop latch, foreign commands).
    """

    #: Whether a lockstep loop may resend its last commands (a DBC command set is idempotent;
    #: a CiA 402 SYNC is a step of the plant).
    resends_commands = True

    def __init__(
        self,
        protocol: CanProtocol,
        can: CanSettings,
        imu: ReceiverConfig,
        clock: Callable[[], float] = time.monotonic,
        plausibility: FeedbackPlausibility | None = None,
        drive_nodes: tuple[Node, ...] = DRIVE_NODES,
    ) -> None:
        self.protocol = protocol
        self.clock = clock
        # The loop's thread does all the reading; the lock keeps a snapshot consistent for a
        # reader in another thread (telemetry's status query reads the counters).
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.can = CanLink(can, protocol.stats, self._own_can_ids(), self._lock, clock)
        self.imu = ImuLink(imu, self._lock, clock)
        self.drive = DriveInputs(
            FeedbackAssembler(protocol, plausibility=plausibility), self._lock, drive_nodes, clock
        )
        self.can_bad_frames = 0
        self._events = 0  # links opened or lost (the drives' inputs count their own)
        self._used: tuple[int, float] = (0, -math.inf)  # the sample set the loop used
        self._named: dict[str, tuple[dict[Node, float], dict[str, float]]] = {}

    @property
    def can_waiting_reason(self) -> str | None:
        """Why the CAN bus is not open (None while it is)."""
        return self.can.wait.reason

    @property
    def imu_waiting_reason(self) -> str | None:
        """Why the IMU link is not open (None while it is)."""
        return self.imu.wait.reason

    def stop(self) -> None:
        """Close the links (a wait in progress in another thread returns)."""
        self._stop.set()
        self.can.close()
        self.imu.close()

    # ---- what the loop sends (the drive profile's frames) -----------------------------
    def send(self, frames: Sequence[FrameData]) -> bool:
        """Send CAN frames, (id, payload) pairs, if the bus is up; False when it is not.

        The protocol's newest encoded command is recorded for the foreign-command check.
        """
        if self.can.endpoint is None:
            return False
        self.drive.foreign.record(self.clock(), self.protocol.last_command)
        return self.can.send(frames)

    def command_frames(self, u: NDArray[np.float64], seq: int, enable: bool) -> list[FrameData]:
        """The frames of one period's command `u` (10,) [N m, N] with counter `seq`."""
        return self.protocol.encode_commands(u, seq, enable=enable)

    def stop_frames(self, seq: int) -> list[FrameData]:
        """The frames of the controlled stop's last commands (the drives brake)."""
        return self.protocol.encode_commands(np.zeros(10), seq, enable=False)

    def heartbeat_frame(self, state: NodeState, counter: int) -> FrameData:
        """The controller's heartbeat frame in `state`."""
        return self.protocol.encode_heartbeat(Node.CONTROLLER, state, counter)

    def drive_faults(self, now: float) -> list[str]:
        """Faults the drive profile names itself, beside the safety rules' (none here)."""
        return []

    # ---- the e-stop latch -------------------------------------------------------------
    @property
    def estop_latched(self) -> bool:
        """The daemon's e-stop latch is set (see `hil.daemon.estop.DaemonEstop`)."""
        return self.drive.estop.latched

    def operator_resume(self) -> None:
        """The operator resumed: release the daemon's e-stop latch."""
        with self._lock:
            self.drive.operator_resume()

    # ---- what the loop reads ----------------------------------------------------------
    @property
    def version(self) -> int:
        """Incremented on every new input; pass it to `wait_for_change`."""
        return self._events + self.drive.version

    def wait_for_change(self, seen: int, timeout: float) -> int:
        """Block until the version moves past `seen` or `timeout` [s]; returns the version.

        It reads the sockets meanwhile (`poll`).
        """
        self._poll_until(lambda: self.version != seen, timeout)
        return self.version

    def sample_set_used(self, view: SensorView) -> None:
        """The loop computed on `view`: `wait_for_sample_set` now waits for a newer set."""
        fb = view.feedback
        with self._lock:
            self._used = (view.imu_count, -math.inf if fb is None else fb.t_newest)

    def wait_for_sample_set(self, timeout: float) -> bool:
        """Wait up to `timeout` [s] for a complete sample set newer than the one used: a new
        IMU sample and a new feedback set of every node. It reads the sockets meanwhile
        (`poll`) and returns as soon as the set is complete; False when it is not."""
        return self._poll_until(self._sample_set_ready, timeout)

    def pump(self, seconds: float) -> None:
        """Read the sockets for `seconds` [s]: what arrives is taken as it arrives."""
        self._poll_until(lambda: False, seconds)

    def _poll_until(self, done: Callable[[], bool], timeout: float) -> bool:
        """Read the sockets (`poll`) until `done()` or `timeout` [s] passed or `stop`; the
        last `done()`."""
        deadline = self.clock() + timeout
        while not done():
            left = deadline - self.clock()
            if left <= 0 or self._stop.is_set():
                return False
            self.poll(left)
        return True

    def _sample_set_ready(self) -> bool:
        with self._lock:
            fb = self.drive.feedback
            return self.imu.count > self._used[0] and fb is not None and fb.t_oldest > self._used[1]

    def frame_seen(self, seq: int) -> float | None:
        """When the newest feedback frame with `seq` arrived [s] (its set complete or not,
        accepted or refused), among the last few sequence numbers; else None."""
        with self._lock:
            return self.drive.frame_seen(seq)

    def view(self) -> SensorView:
        """A snapshot of everything received so far.

        Its dicts are built when what they show changed, and shared between the snapshots
        until then (read-only, like the snapshot).
        """
        now = self.clock()
        drive, imu = self.drive, self.imu
        with self._lock:
            sample = imu.sample
            node_seen, node_states = drive.nodes()
            checks = InputChecks(
                now=now,
                imu_repeats=sample.repeats if sample is not None else 0,
                imu_clock_jump=imu.clock_jump,
                feedback_implausible=self._by_name("implausible", drive.assembler.implausible),
                feedback_conflict=self._by_name("conflict", drive.assembler.conflicts),
                foreign_command=self._by_name("foreign", drive.foreign.times),
            )
            return SensorView(
                can_open=self.can.endpoint is not None,
                imu_open=imu.receiver is not None,
                feedback=drive.feedback,
                feedback_completed=drive.completed,
                imu=sample,
                imu_count=imu.count,
                node_seen=node_seen,
                node_states=node_states,
                estop=drive.estop.latched,
                checks=checks,
            )

    def _by_name(self, what: str, times: dict[Node, float]) -> dict[str, float]:
        """`times` keyed by node name, rebuilt only when `times` changed (call under the lock)."""
        cached = self._named.get(what)
        if cached is not None and cached[0] == times:
            return cached[1]
        named = {_NODE_NAMES[n]: t for n, t in times.items()}
        self._named[what] = (dict(times), named)
        return named

    def counters(self) -> dict[str, int]:
        """All counters of both links and of the drives' inputs, flat, for telemetry."""
        return {
            **self.can.counters(),
            **self.imu.counters(),
            "can_bad_frames": self.can_bad_frames,
            **self.drive.counters(),
        }

    # ---- reading --------------------------------------------------------------------
    def _own_can_ids(self) -> frozenset[int]:
        """The ids the daemon sends, which its endpoint drops when they come back.

        ESTOP id 0 is ours, but it is read anyway: a clear on it from someone else (or our
        own echo on udp_multicast) is counted by the e-stop latch and releases nothing.
        """
        return frozenset(self.protocol.transmit_ids(Node.CONTROLLER) - {0})

    def _can_opened(self, endpoint: CanEndpoint) -> None:
        """The CAN bus just opened (the drive profile's first frames go here)."""

    def poll(self, timeout: float) -> None:
        """Open what is not open yet (once a second), wait up to `timeout` [s]
        for either link to be readable, and take everything that arrived."""
        now = self.clock()
        opened = self.can.endpoint is None
        endpoint = self.can.open_if_due(now)
        if opened and endpoint is not None:
            self._events += 1
            self._can_opened(endpoint)
        receiver = self.imu.open_if_due(now)
        can_fd = endpoint.fileno() if endpoint is not None and endpoint.selectable else None
        imu_fd = receiver.fileno() if receiver is not None else None
        fds = [fd for fd in (can_fd, imu_fd) if fd is not None]
        if endpoint is not None and can_fd is None:
            timeout = min(timeout, 0.001)  # python-can's virtual bus: poll it often
        readable: list[int] = []
        if fds:
            readable = select.select(fds, [], [], max(0.0, timeout))[0]
        else:
            retry = min(self.can.wait.retry_at, self.imu.wait.retry_at)
            self._stop.wait(max(0.0, min(timeout, retry - now)))
        # Read what is readable (all of it after a timeout); the IMU first: its samples are
        # stamped on arrival, before the CAN frames' decoding. The IMU link is read at least
        # every `IMU_POLL_INTERVAL` (its poll sends our heartbeat to the IMU when due).
        due = receiver is not None and (not readable or imu_fd in readable or self.imu.due(now))
        if due and receiver is not None and self.imu.read(receiver, now):
            self._events += 1
        if endpoint is not None and (not readable or can_fd is None or can_fd in readable):
            try:
                self._read_can(endpoint)
            except Exception as exc:  # the bus went away
                self.can.lost(endpoint, exc)
                self._events += 1

    def _read_can(self, endpoint: CanEndpoint) -> None:
        """Take every frame waiting on the CAN endpoint (the DBC's frames)."""
        frames, rejected = endpoint.poll_frames(self.protocol, 0.0)
        if rejected:
            self.can_bad_frames += len(rejected)
        if frames:
            at = self.clock()  # read together: one arrival time
            take = self.drive.take
            for frame in frames:
                take(frame, at)
