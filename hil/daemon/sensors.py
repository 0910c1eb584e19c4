"""The daemon's inputs: CAN and MAVLink read in two threads, read by the loop as one snapshot.

Each link has its own thread, which opens the link (and keeps retrying, saying so, while the
bus or the endpoint is not there), decodes what arrives, counts what is malformed or foreign,
and stores the newest data under a lock. The loop never blocks on I/O: it takes a `SensorView`
snapshot; in lockstep it may wait on `SensorHub.changed` for new data with a timeout.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from drivers.can.assembly import FeedbackAssembler, FeedbackSample
from drivers.can.bus import CanEndpoint
from drivers.can.errors import BusError, FrameError
from drivers.can.estop import EstopLatch
from drivers.can.frames import EstopFrame, FeedbackFrame, HeartbeatFrame, Node, NodeState
from drivers.can.protocol import CanProtocol
from drivers.mavlink.errors import MavlinkError
from drivers.mavlink.receiver import AttitudeSample, ImuReceiver, ReceiverConfig

log = logging.getLogger("hil.sensors")

#: The drive nodes the controller needs alive.
DRIVE_NODES = (Node.MASS_DRIVE_X, Node.MASS_DRIVE_Y, Node.YAW_ESC, Node.ARM)

#: How often "waiting for ..." is repeated while a link stays down [s].
WAIT_LOG_INTERVAL = 10.0


@dataclass(frozen=True)
class CanSettings:
    """The python-can bus of the daemon."""

    interface: str
    channel: str | None
    bitrate: int | None
    fd: bool
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"{self.interface}:{self.channel}"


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


class SensorHub:
    """Owns the CAN endpoint and the IMU receiver and their reader threads."""

    def __init__(
        self,
        protocol: CanProtocol,
        can: CanSettings,
        imu: ReceiverConfig,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.protocol = protocol
        self.can_settings = can
        self.imu_config = imu
        self.clock = clock
        self.feedback = FeedbackAssembler(protocol)
        self.estop = EstopLatch()
        self.changed = threading.Condition()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._endpoint: CanEndpoint | None = None
        self._receiver: ImuReceiver | None = None
        self._feedback_sample: FeedbackSample | None = None
        self._feedback_completed: float | None = None
        self._imu: AttitudeSample | None = None
        self._imu_count = 0
        self._node_seen: dict[Node, float] = {}
        self._node_states: dict[Node, NodeState] = {}
        self._threads: list[threading.Thread] = []
        self._version = 0
        self.counters: dict[str, int] = {"can_bad_frames": 0, "can_reopen": 0, "imu_reopen": 0}
        self.can_waiting_reason: str | None = None
        self.imu_waiting_reason: str | None = None

    # ---- lifecycle ------------------------------------------------------------------
    def start(self) -> None:
        """Start the reader threads (they open the links themselves)."""
        for name, target in (("can-rx", self._can_loop), ("imu-rx", self._imu_loop)):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)

    def stop(self) -> None:
        """Stop the threads and close the links."""
        self._stop.set()
        with self.changed:
            self.changed.notify_all()
        for thread in self._threads:
            thread.join(timeout=2.0)
        with self._lock:
            endpoint, self._endpoint = self._endpoint, None
            receiver, self._receiver = self._receiver, None
        if endpoint is not None:
            endpoint.close()
        if receiver is not None:
            receiver.close()

    # ---- what the loop uses ---------------------------------------------------------
    def send(self, frames: list[Any]) -> bool:
        """Send CAN frames if the bus is up; False when it is not."""
        with self._lock:
            endpoint = self._endpoint
        if endpoint is None:
            return False
        try:
            endpoint.send(frames)
        except BusError as exc:
            log.warning("CAN send failed on %s: %s", self.can_settings.label, exc)
            return False
        return True

    def view(self) -> SensorView:
        """A snapshot of everything received so far."""
        with self._lock:
            return SensorView(
                can_open=self._endpoint is not None,
                imu_open=self._receiver is not None,
                feedback=self._feedback_sample,
                feedback_completed=self._feedback_completed,
                imu=self._imu,
                imu_count=self._imu_count,
                node_seen={n.name.lower(): self._node_seen.get(n) for n in DRIVE_NODES},
                node_states={
                    n.name.lower(): self._node_states[n].name.lower()
                    for n in DRIVE_NODES
                    if n in self._node_states
                },
                estop=self.estop.latched,
            )

    @property
    def version(self) -> int:
        """Incremented on every new input; pass it to `wait_for_change`."""
        return self._version

    def wait_for_change(self, seen: int, timeout: float) -> int:
        """Block until the version moves past `seen` or `timeout` [s]; returns the version."""
        with self.changed:
            self.changed.wait_for(lambda: self._version != seen or self._stop.is_set(), timeout)
            return self._version

    def link_counters(self) -> dict[str, int]:
        """All counters of both links, flat, for telemetry."""
        out = {f"can_{k}": v for k, v in self.protocol.stats.as_dict().items()}
        with self._lock:
            receiver = self._receiver
        if receiver is not None:
            out.update({f"imu_{k}": v for k, v in receiver.stats.as_dict().items()})
        out.update(self.counters)
        return out

    # ---- threads --------------------------------------------------------------------
    def _notify(self) -> None:
        with self.changed:
            self._version += 1
            self.changed.notify_all()

    def _waiting(self, what: str, reason: str, last: float) -> float:
        now = self.clock()
        if now - last >= WAIT_LOG_INTERVAL:
            log.warning("waiting for %s: %s", what, reason)
            return now
        return last

    def _can_loop(self) -> None:
        s = self.can_settings
        own = self.protocol.transmit_ids(Node.CONTROLLER) - {0}
        last_log = -1e18
        while not self._stop.is_set():
            try:
                endpoint = CanEndpoint.open(
                    s.interface,
                    s.channel,
                    own_ids=own,
                    stats=self.protocol.stats,
                    bitrate=s.bitrate,
                    fd=s.fd,
                    **s.options,
                )
            except BusError as exc:
                self.can_waiting_reason = str(exc)
                last_log = self._waiting(f"CAN bus {s.label}", str(exc), last_log)
                self._stop.wait(1.0)
                continue
            self.can_waiting_reason = None
            log.info("CAN bus %s open", endpoint.label)
            with self._lock:
                self._endpoint = endpoint
            self._notify()
            try:
                self._can_read(endpoint)
            except Exception as exc:  # the bus went away (device removed, interface down)
                self.counters["can_reopen"] += 1
                log.error("CAN bus %s lost: %s; reopening", s.label, str(exc).splitlines()[0])
            with self._lock:
                self._endpoint = None
            endpoint.close()
            self._notify()

    def _can_read(self, endpoint: CanEndpoint) -> None:
        while not self._stop.is_set():
            msg = endpoint.recv(timeout=0.05)
            if msg is None:
                continue
            now = self.clock()
            try:
                frame = self.protocol.decode(msg)
            except FrameError:
                self.counters["can_bad_frames"] += 1
                continue
            if isinstance(frame, FeedbackFrame):
                sample = self.feedback.feed(frame, now)
                if sample is not None:
                    with self._lock:
                        self._feedback_sample = sample
                        self._feedback_completed = now
                    self._notify()
            elif isinstance(frame, HeartbeatFrame):
                if frame.node in DRIVE_NODES:
                    with self._lock:
                        self._node_seen[frame.node] = now
                        self._node_states[frame.node] = frame.state
            elif isinstance(frame, EstopFrame):
                self.estop.feed(frame)
                self._notify()

    def _imu_loop(self) -> None:
        last_log = -1e18
        while not self._stop.is_set():
            receiver = ImuReceiver(self.imu_config)
            if not receiver.try_open():
                reason = receiver.last_error or "cannot open"
                self.imu_waiting_reason = reason
                last_log = self._waiting(f"IMU link {self.imu_config.endpoint}", reason, last_log)
                receiver.close()
                self._stop.wait(1.0)
                continue
            self.imu_waiting_reason = None
            log.info("IMU link %s open", self.imu_config.endpoint)
            with self._lock:
                self._receiver = receiver
            try:
                while not self._stop.is_set():
                    samples = receiver.poll(0.05)
                    if samples:
                        with self._lock:
                            self._imu = samples[-1]
                            self._imu_count += len(samples)
                        self._notify()
            except MavlinkError as exc:
                self.counters["imu_reopen"] += 1
                log.error("IMU link %s lost: %s; reopening", self.imu_config.endpoint, exc)
            with self._lock:
                self._receiver = None
            receiver.close()
