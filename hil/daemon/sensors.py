"""The daemon's inputs: CAN and MAVLink, read by the loop itself, as a snapshot.

The loop reads both sockets itself, with no reader threads and no hand-off between threads:
`SensorHub.poll` opens what is not open yet (and keeps retrying once a second, saying so,
while the bus or the endpoint is not there), waits with ``select`` on both descriptors,
decodes what arrives, counts what is malformed or foreign, and keeps the newest data. The
loop waits in `SensorHub.wait_for_sample_set` (real time: until a complete sample set, so it
computes the moment the set is complete), `SensorHub.pump` (real time: until a given time)
or `SensorHub.wait_for_change` (lockstep: until anything new), all of which read the sockets
meanwhile, and takes a `SensorView` snapshot.
"""

from __future__ import annotations

import logging
import math
import select
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
from numpy.typing import NDArray

from drivers.can.assembly import FeedbackAssembler, FeedbackSample
from drivers.can.bus import CanEndpoint
from drivers.can.errors import BusError, FrameError
from drivers.can.frames import (
    EstopAction,
    EstopFrame,
    FeedbackFrame,
    Frame,
    HeartbeatFrame,
    Node,
    NodeState,
)
from drivers.can.message import decode_message, to_message
from drivers.can.plausibility import AxisLimits, FeedbackPlausibility
from drivers.can.protocol import CanProtocol
from drivers.mavlink.errors import MavlinkError
from drivers.mavlink.keys import load_signing_key
from drivers.mavlink.receiver import AttitudeSample, ImuReceiver, ReceiverConfig
from hil.config import Config
from hil.daemon.safety import InputChecks
from hil.errors import ConfigError

log = logging.getLogger("hil.sensors")

#: The drive nodes the controller needs alive.
DRIVE_NODES = (Node.MASS_DRIVE_X, Node.MASS_DRIVE_Y, Node.YAW_ESC, Node.ARM)

#: How often "waiting for ..." is repeated while a link stays down [s].
WAIT_LOG_INTERVAL = 10.0

#: Entries of u = [yaw, mass x, mass y, tau1..7] whose applied effort each node reports.
EFFORT_INDEX: dict[Node, tuple[int, ...]] = {
    Node.MASS_DRIVE_X: (1,),
    Node.MASS_DRIVE_Y: (2,),
    Node.ARM: tuple(range(3, 10)),
}  # (each a run of consecutive entries: qm_force holds u[1:3], qr_tau u[3:10])
#: Commands this recent count when the applied effort is compared with them [s]; when none
#: is (a lockstep plant that held its step, a stalled loop), the last few commands count.
EFFORT_WINDOW_S = 0.25
EFFORT_LAST_COMMANDS = 8
#: Slack of that comparison: absolute [N, N m] and relative to the largest recent command.
EFFORT_TOLERANCE = 1.0
EFFORT_TOLERANCE_REL = 0.05
#: After an operator resume, heartbeats still saying ``estop`` are ignored this long [s]
#: (the nodes go to idle on the clear, and say so in their next heartbeat, 100 ms later).
ESTOP_RESUME_GRACE_S = 0.25

#: The IMU link is read at least this often, readable or not [s] (its poll sends our
#: heartbeat to the IMU when due).
IMU_POLL_INTERVAL = 0.1

#: The drive nodes with their names in views, node names, state names (enum lookups once).
_DRIVE_NAMES = tuple((n, n.name.lower()) for n in DRIVE_NODES)
_NODE_NAMES = {n: n.name.lower() for n in Node}
_STATE_NAMES = {s: s.name.lower() for s in NodeState}

#: Sequence numbers whose newest feedback frame's arrival is kept (lockstep's refused sets).
SEQ_SEEN_KEPT = 8

#: Plausible motion of the feedback axes: masses (end-stop impacts included) and joints.
MASS_MAX_VELOCITY = 10.0  # [m/s]: 300 N on 10 kg over the 1.6 m rail reaches 9.8 m/s
MASS_MAX_ACCELERATION = 200.0  # [m/s^2]
JOINT_MAX_VELOCITY = 20.0  # [rad/s]
JOINT_MAX_ACCELERATION = 1000.0  # [rad/s^2]
END_STOP_MARGIN = 0.05  # [m] or [rad] beyond the travel or the joint limit
POSITION_TOLERANCE = 0.005  # [m] or [rad]
VELOCITY_TOLERANCE = 0.05  # [m/s] or [rad/s]


class CommandHistory:
    """The daemon's newest commands with their send times, and their bounds over a window.

    A ring of the newest `size` commands, in two arrays; `bounds` scans it (numpy, over the
    whole ring), `newest` gives the newest command alone (the foreign-command check's fast
    path: an effort within the bounds of the newest command is within those of any set of
    commands that holds it).

    Parameters
    ----------
    size
        Commands kept (the oldest is overwritten).
    width
        Entries of a command u (10: yaw, mass x, mass y, tau1..7).
    """

    def __init__(self, size: int = 256, width: int = 10) -> None:
        self._size = size
        self._width = width
        self._t: NDArray[np.float64] = np.full(size, -math.inf)  # (size,) send times [s]
        self._u: NDArray[np.float64] = np.zeros((size, width))  # (size, width) commands
        self._n = 0
        self._newest: list[float] | None = None  # the newest command, None if not finite
        self._newest_t = math.nan  # its send time [s]

    def __len__(self) -> int:
        return min(self._n, self._size)

    def append(self, t: float, u: Any) -> None:
        """Command `u` (width,) sent at monotonic time `t` [s]."""
        arr = np.asarray(u, dtype=np.float64)
        if arr.shape != (self._width,):
            arr = np.broadcast_to(arr, (self._width,))
        i = self._n % self._size
        self._t[i] = t
        self._u[i] = arr
        self._n += 1
        row: list[float] = arr.tolist()
        self._newest_t = float(t)
        self._newest = row if all(math.isfinite(x) for x in row) else None

    def newest(self, now: float, window: float) -> list[float] | None:
        """The newest command (width,) if it is finite and sent in the last `window` [s]
        before `now` (then `recent` holds it); else None."""
        if self._newest is not None and now - self._newest_t <= window:
            return self._newest
        return None

    def recent(self, now: float, window: float, last: int) -> NDArray[np.float64]:
        """(n, width): the commands of the last `window` [s] before `now`, or when there are
        none, the newest `last` ones (a loop that stalled, a lockstep plant that held)."""
        inside = now - self._t <= window
        if inside.any():
            return self._u[inside]
        k = min(last, len(self))
        return self._u[(self._n - 1 - np.arange(k)) % self._size]

    def bounds(
        self, key: tuple[int, ...], now: float, window: float, last: int
    ) -> tuple[list[float], list[float], int]:
        """The range of entries `key` of the commands `recent` gives, each widened to 0.

        Returns
        -------
        lo, hi : list of float
            (len(key),) min(0, smallest command) and max(0, largest command) of each entry
            (NaN where a command holds a NaN).
        count
            Number of commands they cover.
        """
        recent = self.recent(now, window, last)
        cmds = recent[:, list(key)]
        lo = np.minimum(0.0, cmds.min(axis=0, initial=0.0))
        hi = np.maximum(0.0, cmds.max(axis=0, initial=0.0))
        return lo.tolist(), hi.tolist(), len(recent)


def _effort_fits(effort: list[float], lo: list[float], hi: list[float]) -> bool:
    """Whether each effort lies within [lo - tol, hi + tol], tol = `EFFORT_TOLERANCE` +
    `EFFORT_TOLERANCE_REL` max(|lo|, |hi|) (a NaN bound compares nothing)."""
    for e, low, high in zip(effort, lo, hi, strict=True):
        if math.isnan(low) or math.isnan(high):
            continue  # a NaN command: nothing compares outside it
        tol = EFFORT_TOLERANCE + EFFORT_TOLERANCE_REL * max(abs(low), abs(high))
        if e < low - tol or e > high + tol:
            return False
    return True


class DaemonEstop:
    """The daemon's emergency-stop latch: any stop latches it, only an operator resume ends it.

    ESTOP frames with action stop, and heartbeats of a drive in state ``estop``, latch it. An
    ESTOP clear on the bus (whoever sent it) does not release the daemon: it is counted in
    `clears_ignored`, and only `operator_resume` (the operator's ``resume`` command) does.

    Attributes
    ----------
    latched
        True while stopped.
    source
        What latched it (``"estop frame from MASS_DRIVE_X"``, ``"heartbeat of arm"``).
    clears_ignored, stops
        Counters.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.latched = False
        self.source: str | None = None
        self.clears_ignored = 0
        self.stops = 0
        self._clock = clock
        self._resumed_at = -math.inf

    def feed(self, frame: EstopFrame) -> bool:
        """Apply one ESTOP frame; return whether the latch is set afterwards."""
        if frame.action == EstopAction.STOP:
            self._latch(f"estop frame from {frame.source_node.name}")
        else:
            self.clears_ignored += 1
        return self.latched

    def node_state(self, node: Node, state: NodeState) -> None:
        """A drive's heartbeat state; ``estop`` latches (after the grace time of a resume)."""
        if state == NodeState.ESTOP and self._clock() - self._resumed_at > ESTOP_RESUME_GRACE_S:
            self._latch(f"heartbeat of {node.name.lower()}")

    def operator_resume(self) -> None:
        """Release the latch (the operator's resume)."""
        self.latched, self.source = False, None
        self._resumed_at = self._clock()

    def _latch(self, source: str) -> None:
        if not self.latched:
            self.latched, self.source = True, source
            self.stops += 1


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


def receiver_config(cfg: Config) -> ReceiverConfig:
    """The IMU receiver's settings from ``[mavlink]``, its signing key read from its file.

    Raises
    ------
    ConfigError
        A bad endpoint, ids, or key file (the message never shows the key).
    """
    m = cfg.mavlink
    try:
        key = load_signing_key(m.signing_key_file) if m.signing_key_file else None
        return ReceiverConfig(
            endpoint=m.url,
            baud=m.baud,
            expected_system=m.imu_system,
            expected_component=m.imu_component,
            max_clock_jump_s=m.max_clock_jump_s,
            max_clock_step_s=m.max_clock_step_s,
            reboot_confirm_samples=m.reboot_confirm_samples,
            signing_key=key,
            signing_window_s=m.signing_window_s,
            peer=m.imu_peer,
            source_system=m.source_system,
            source_component=m.source_component,
        )
    except MavlinkError as exc:
        raise ConfigError(f"mavlink: {exc}") from None


def feedback_plausibility(cfg: Config, protocol: CanProtocol) -> FeedbackPlausibility:
    """The feedback checks for the model's rails and joint limits (`cfg.model`)."""
    m = cfg.model
    limits: dict[str, AxisLimits] = {}
    for name in protocol.feedback_frames:
        if name.startswith("MASS_"):
            travel = m.rail_travel + END_STOP_MARGIN
            limits[name] = AxisLimits(
                -travel,
                travel,
                MASS_MAX_VELOCITY,
                MASS_MAX_ACCELERATION,
                POSITION_TOLERANCE,
                VELOCITY_TOLERANCE,
            )
        else:
            index = int(name.split("_J")[1].split("_")[0]) - 1
            limit = m.arm_joint_limits[index] + END_STOP_MARGIN
            limits[name] = AxisLimits(
                -limit,
                limit,
                JOINT_MAX_VELOCITY,
                JOINT_MAX_ACCELERATION,
                POSITION_TOLERANCE,
                VELOCITY_TOLERANCE,
            )
    return FeedbackPlausibility(limits, 1.0 / cfg.safety.feedback_rate_hz)


def sensor_hub(cfg: Config, protocol: CanProtocol) -> SensorHub:
    """The daemon's `SensorHub` for `cfg` (fails fast on a permanent configuration error)."""
    c = cfg.can
    if c.profile == "cia402":
        from hil.daemon.cia402 import cia402_hub

        return cia402_hub(
            cfg,
            protocol,
            CanSettings(c.interface, c.channel, c.bitrate, c.fd, dict(c.options)),
            receiver_config(cfg),
        )
    return SensorHub(
        protocol,
        CanSettings(c.interface, c.channel, c.bitrate, c.fd, dict(c.options)),
        receiver_config(cfg),
        plausibility=feedback_plausibility(cfg, protocol),
    )


class SensorHub:
    """Owns the CAN endpoint and the IMU receiver; the loop reads them through it (`poll`)."""

    def __init__(
        self,
        protocol: CanProtocol,
        can: CanSettings,
        imu: ReceiverConfig,
        clock: Callable[[], float] = time.monotonic,
        plausibility: FeedbackPlausibility | None = None,
    ) -> None:
        self.protocol = protocol
        self.can_settings = can
        self.imu_config = imu
        self.clock = clock
        self.feedback = FeedbackAssembler(protocol, plausibility=plausibility)
        self.estop = DaemonEstop(clock)
        self._commands = CommandHistory()
        self._last_command: Any = None
        self._foreign: dict[Node, float] = {}
        self._effort_checked: dict[Node, float] = {}  # when each node's effort was checked
        self._imu_clock_jump: float | None = None
        # The loop's thread does all the reading; the lock keeps a snapshot consistent for a
        # reader in another thread (telemetry's status query reads the counters).
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._endpoint: CanEndpoint | None = None
        self._receiver: ImuReceiver | None = None
        self._feedback_sample: FeedbackSample | None = None
        self._feedback_completed: float | None = None
        self._imu: AttitudeSample | None = None
        self._imu_count = 0
        # when the newest feedback frame of each recent seq arrived [s]
        self._seq_seen: OrderedDict[int, float] = OrderedDict()
        self._seq_newest: int | None = None  # the newest (last) key of _seq_seen
        self._node_seen: dict[Node, float] = {}
        self._node_states: dict[Node, NodeState] = {}
        self._nodes_changed = True  # node_seen or node_states changed since the last view
        self._view_node_seen: dict[str, float | None] = {}
        self._view_node_states: dict[str, str] = {}
        self._named: dict[str, tuple[dict[Node, float], dict[str, float]]] = {}
        self._version = 0
        self.counters: dict[str, int] = {
            "can_bad_frames": 0,
            "can_reopen": 0,
            "imu_reopen": 0,
            "foreign_commands": 0,
            "estop_clears_ignored": 0,
            "estop_latches": 0,
        }
        self.can_waiting_reason: str | None = None
        self.imu_waiting_reason: str | None = None
        self._used: tuple[int, float] = (0, -math.inf)  # the sample set the loop used
        self._can_log = -1e18  # last "waiting for" lines [s]
        self._imu_log = -1e18
        self._can_retry = -math.inf  # next attempt to open a link [s]
        self._imu_retry = -math.inf
        self._imu_polled = -math.inf  # when the IMU link was last read [s]
        self._imu_jumps = 0

    # ---- lifecycle ------------------------------------------------------------------
    def stop(self) -> None:
        """Close the links (a wait in progress in another thread returns)."""
        self._stop.set()
        with self._lock:
            endpoint, self._endpoint = self._endpoint, None
            receiver, self._receiver = self._receiver, None
        if endpoint is not None:
            endpoint.close()
        if receiver is not None:
            receiver.close()

    # ---- what the loop uses ---------------------------------------------------------
    def send(self, frames: list[can.Message]) -> bool:
        """Send CAN frames if the bus is up; False when it is not."""
        return self._send(frames, None)

    def send_data(self, frames: list[tuple[int, bytes]]) -> bool:
        """`send` of frames given as (id, payload) pairs (`CanProtocol.encode_commands`):
        no ``can.Message`` each on the bench bus."""
        return self._send(None, frames)

    def _send(self, msgs: list[can.Message] | None, pairs: list[tuple[int, bytes]] | None) -> bool:
        with self._lock:
            endpoint = self._endpoint
        if endpoint is None:
            return False
        command = self.protocol.last_command
        if command is not None and command is not self._last_command:
            self._last_command = command  # the commands in these frames (the newest encoded)
            self._commands.append(self.clock(), command)
        try:
            if pairs is not None:
                endpoint.send_data(pairs)
            elif msgs is not None:
                endpoint.send(msgs)
        except BusError as exc:
            log.warning("CAN send failed on %s: %s", self.can_settings.label, exc)
            return False
        return True

    @property
    def estop_latched(self) -> bool:
        """The daemon's e-stop latch is set (see `DaemonEstop`)."""
        return self.estop.latched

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
            fb = self._feedback_sample
            return (
                self._imu_count > self._used[0] and fb is not None and fb.t_oldest > self._used[1]
            )

    def frame_seen(self, seq: int) -> float | None:
        """When the newest feedback frame with `seq` arrived [s] (its set complete or not,
        accepted or refused), among the last `SEQ_SEEN_KEPT` sequence numbers; else None."""
        with self._lock:
            return self._seq_seen.get(seq)

    def operator_resume(self) -> None:
        """The operator resumed: release the daemon's e-stop latch (see `DaemonEstop`)."""
        with self._lock:
            self.estop.operator_resume()
            self._node_states.clear()
            self._nodes_changed = True

    def view(self) -> SensorView:
        """A snapshot of everything received so far.

        Its dicts are built when what they show changed, and shared between the snapshots
        until then (read-only, like the snapshot).
        """
        now = self.clock()
        with self._lock:
            imu = self._imu
            if self._nodes_changed:
                self._nodes_changed = False
                seen, states = self._node_seen, self._node_states
                self._view_node_seen = {name: seen.get(n) for n, name in _DRIVE_NAMES}
                self._view_node_states = {
                    name: _STATE_NAMES[states[n]] for n, name in _DRIVE_NAMES if n in states
                }
            checks = InputChecks(
                now=now,
                imu_repeats=imu.repeats if imu is not None else 0,
                imu_clock_jump=self._imu_clock_jump,
                feedback_implausible=self._by_name("implausible", self.feedback.implausible),
                feedback_conflict=self._by_name("conflict", self.feedback.conflicts),
                foreign_command=self._by_name("foreign", self._foreign),
            )
            return SensorView(
                can_open=self._endpoint is not None,
                imu_open=self._receiver is not None,
                feedback=self._feedback_sample,
                feedback_completed=self._feedback_completed,
                imu=imu,
                imu_count=self._imu_count,
                node_seen=self._view_node_seen,
                node_states=self._view_node_states,
                estop=self.estop.latched,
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

    @property
    def version(self) -> int:
        """Incremented on every new input; pass it to `wait_for_change`."""
        return self._version

    def wait_for_change(self, seen: int, timeout: float) -> int:
        """Block until the version moves past `seen` or `timeout` [s]; returns the version.

        It reads the sockets meanwhile (`poll`).
        """
        self._poll_until(lambda: self._version != seen, timeout)
        return self._version

    def link_counters(self) -> dict[str, int]:
        """All counters of both links, flat, for telemetry."""
        out = {f"can_{k}": v for k, v in self.protocol.stats.as_dict().items()}
        with self._lock:
            receiver = self._receiver
        if receiver is not None:
            out.update({f"imu_{k}": v for k, v in receiver.stats.as_dict().items()})
        out.update(self.counters)
        checks = self.feedback.plausibility
        if checks is not None:
            out.update({f"feedback_implausible_{k}": v for k, v in checks.rejected.items()})
        return out

    # ---- reading --------------------------------------------------------------------
    def _notify(self) -> None:
        self._version += 1  # new input (the loop reads it itself: nobody waits to be woken)

    def _waiting(self, what: str, reason: str, last: float) -> float:
        now = self.clock()
        if now - last >= WAIT_LOG_INTERVAL:
            log.warning("waiting for %s: %s", what, reason)
            return now
        return last

    def _own_can_ids(self) -> frozenset[int]:
        """The ids the daemon sends, which its endpoint drops when they come back."""
        return frozenset(self.protocol.transmit_ids(Node.CONTROLLER) - {0})

    # ---- what the loop sends (the drive profile's frames) -----------------------------
    #: Whether a lockstep loop may resend its last commands (a DBC command set is idempotent;
    #: a CiA 402 SYNC is a step of the plant).
    resends_commands = True

    def command_frames(
        self, u: NDArray[np.float64], seq: int, enable: bool
    ) -> list[tuple[int, bytes]]:
        """The frames of one period's command `u` (10,) [N m, N] with counter `seq`."""
        return self.protocol.encode_commands(u, seq, enable=enable)

    def stop_frames(self, seq: int) -> list[tuple[int, bytes]]:
        """The frames of the controlled stop's last commands (the drives brake)."""
        return self.protocol.encode_commands(np.zeros(10), seq, enable=False)

    def heartbeat_message(self, state: NodeState, counter: int) -> can.Message:
        """The controller's heartbeat frame in `state`."""
        return to_message(self.protocol.encode_heartbeat(Node.CONTROLLER, state, counter))

    def drive_faults(self, now: float) -> list[str]:
        """Faults the drive profile names itself, beside the safety rules' (none here)."""
        return []

    def _open_can(self) -> CanEndpoint | None:
        """One attempt to open the CAN bus (says so while it fails); None when it fails."""
        st = self.can_settings
        # ESTOP id 0 is ours, but it is read anyway: a clear on it from someone else (or our
        # own echo on udp_multicast) is counted by DaemonEstop and releases nothing.
        own = self._own_can_ids()
        try:
            endpoint = CanEndpoint.open(
                st.interface,
                st.channel,
                own_ids=own,
                stats=self.protocol.stats,
                bitrate=st.bitrate,
                fd=st.fd,
                **st.options,
            )
        except BusError as exc:
            self.can_waiting_reason = str(exc)
            self._can_log = self._waiting(f"CAN bus {st.label}", str(exc), self._can_log)
            return None
        self.can_waiting_reason = None
        log.info("CAN bus %s open", endpoint.label)
        with self._lock:
            self._endpoint = endpoint
        self._notify()
        return endpoint

    def _lost_can(self, endpoint: CanEndpoint, exc: BaseException) -> None:
        """The bus went away (device removed, interface down): count, close, say so."""
        self.counters["can_reopen"] += 1
        log.error(
            "CAN bus %s lost: %s; reopening", self.can_settings.label, str(exc).splitlines()[0]
        )
        with self._lock:
            self._endpoint = None
        endpoint.close()
        self._notify()

    def _can_frame(self, msg: Any, now: float) -> None:
        """Decode one received message and take what it says."""
        try:
            frame = decode_message(self.protocol, msg)
        except FrameError:
            self.counters["can_bad_frames"] += 1
            return
        self._take_frame(frame, now)

    def _take_frame(self, frame: Frame, now: float) -> None:
        """Take what one decoded frame, received at `now` [s], says."""
        if isinstance(frame, FeedbackFrame):
            seq = frame.seq
            with self._lock:
                seen = self._seq_seen
                if seq != self._seq_newest:  # (a set's frames share their seq: once a set)
                    self._seq_newest = seq
                    if seq in seen:
                        seen.move_to_end(seq)
                    elif len(seen) >= SEQ_SEEN_KEPT:
                        seen.popitem(last=False)
                seen[seq] = now
                sample = self.feedback.feed(frame, now)
            if sample is not None:
                foreign = self._foreign_command(frame.sender, sample, now)
                with self._lock:
                    self._feedback_sample = sample
                    self._feedback_completed = now
                    if foreign:
                        self._foreign[frame.sender] = now
                self._notify()
        elif isinstance(frame, HeartbeatFrame):
            if frame.node in DRIVE_NODES:
                with self._lock:
                    self._node_seen[frame.node] = now
                    self._node_states[frame.node] = frame.state
                    self._nodes_changed = True
                    self.estop.node_state(frame.node, frame.state)
                    self.counters["estop_latches"] = self.estop.stops
        elif isinstance(frame, EstopFrame):
            with self._lock:
                self.estop.feed(frame)
                self.counters["estop_clears_ignored"] = self.estop.clears_ignored
                self.counters["estop_latches"] = self.estop.stops
            self._notify()

    def _foreign_command(self, node: Node, sample: FeedbackSample, now: float) -> bool:
        """Whether `node`'s applied effort in `sample` fits none of our recent commands.

        Each effort must lie between 0 (a drive that stopped or brakes) and a command sent in
        the last `EFFORT_WINDOW_S` before this node's previous feedback set or since (or, when
        none was, one of the last `EFFORT_LAST_COMMANDS`), within `EFFORT_TOLERANCE` +
        `EFFORT_TOLERANCE_REL` times the largest of them; anything else was commanded by
        someone else. The window reaching back past the previous set matters after a gap: a
        plant or bus that stalled reports, in its first set after the stall, the effort of the
        command it held through it, which may be older than the window while the daemon braked.
        """
        index = EFFORT_INDEX.get(node)
        if index is None:
            return False
        previous = self._effort_checked.get(node, now)
        self._effort_checked[node] = now
        window = EFFORT_WINDOW_S + max(0.0, now - previous)
        first, applied = (1, sample.qm_force) if index[0] < 3 else (3, sample.qr_tau)
        effort = applied[index[0] - first : index[-1] - first + 1].tolist()
        newest = self._commands.newest(now, window)
        if newest is not None:
            # The newest command is among those the window covers, so their bounds are at
            # least as wide as its own: an effort that fits it fits them (no scan needed).
            for e, c in zip(effort, newest[index[0] : index[-1] + 1], strict=True):
                tol = EFFORT_TOLERANCE + EFFORT_TOLERANCE_REL * abs(c)
                if e < (c if c < 0.0 else 0.0) - tol or e > (c if c > 0.0 else 0.0) + tol:
                    break
            else:
                return False
        lo, hi, count = self._commands.bounds(index, now, window, EFFORT_LAST_COMMANDS)
        if _effort_fits(effort, lo, hi):
            return False
        self.counters["foreign_commands"] += 1
        if now - self._foreign.get(node, -math.inf) > 1.0:  # once per episode
            log.warning(
                "%s applies %s, not within [%s, %s] of our %d recent commands",
                node.name.lower(),
                np.array2string(np.array(effort), precision=2),
                np.array2string(np.array(lo), precision=2),
                np.array2string(np.array(hi), precision=2),
                count,
            )
        return True

    def _open_imu(self) -> ImuReceiver | None:
        """One attempt to open the IMU link (says so while it fails); None when it fails."""
        receiver = ImuReceiver(self.imu_config)
        if not receiver.try_open():
            reason = receiver.last_error or "cannot open"
            self.imu_waiting_reason = reason
            where = f"IMU link {self.imu_config.endpoint}"
            self._imu_log = self._waiting(where, reason, self._imu_log)
            receiver.close()
            return None
        self.imu_waiting_reason = None
        log.info("IMU link %s open", self.imu_config.endpoint)
        self._imu_jumps = receiver.stats.clock_jumps
        with self._lock:
            self._receiver = receiver
        return receiver

    def _lost_imu(self, receiver: ImuReceiver, exc: MavlinkError | None) -> None:
        """Close the IMU link (after an error, counted and said, when `exc` is given)."""
        if exc is not None:
            self.counters["imu_reopen"] += 1
            log.error("IMU link %s lost: %s; reopening", self.imu_config.endpoint, exc)
        with self._lock:
            self._receiver = None
        receiver.close()

    def _imu_samples(self, receiver: ImuReceiver, samples: list[AttitudeSample]) -> None:
        """Take the samples of one `ImuReceiver.poll` (and its clock-jump count)."""
        if receiver.stats.clock_jumps != self._imu_jumps:
            self._imu_jumps = receiver.stats.clock_jumps
            with self._lock:
                self._imu_clock_jump = self.clock()
        if samples:
            with self._lock:
                self._imu = samples[-1]
                self._imu_count += len(samples)
            self._notify()

    def poll(self, timeout: float) -> None:
        """Open what is not open yet (once a second), wait up to `timeout` [s]
        for either link to be readable, and take everything that arrived."""
        now = self.clock()
        with self._lock:
            endpoint, receiver = self._endpoint, self._receiver
        if endpoint is None and now >= self._can_retry:
            self._can_retry = now + 1.0
            endpoint = self._open_can()
        if receiver is None and now >= self._imu_retry:
            self._imu_retry = now + 1.0
            receiver = self._open_imu()
        can_fd = endpoint.fileno() if endpoint is not None and endpoint.selectable else None
        imu_fd = receiver.fileno() if receiver is not None else None
        fds = [fd for fd in (can_fd, imu_fd) if fd is not None]
        if endpoint is not None and can_fd is None:
            timeout = min(timeout, 0.001)  # python-can's virtual bus: poll it often
        readable: list[int] = []
        if fds:
            readable = select.select(fds, [], [], max(0.0, timeout))[0]
        else:
            self._stop.wait(max(0.0, min(timeout, self._can_retry - now, self._imu_retry - now)))
        # Read what is readable (all of it after a timeout); the IMU first: its samples are
        # stamped on arrival, before the CAN frames' decoding. The IMU link is read at least
        # every `IMU_POLL_INTERVAL` (its poll sends our heartbeat to the IMU when due).
        if receiver is not None and (
            not readable or imu_fd in readable or now - self._imu_polled >= IMU_POLL_INTERVAL
        ):
            self._imu_polled = now
            try:
                self._imu_samples(receiver, receiver.poll(0.0))
            except MavlinkError as exc:
                self._lost_imu(receiver, exc)
        if endpoint is not None and (not readable or can_fd is None or can_fd in readable):
            try:
                self._read_can(endpoint)
            except Exception as exc:  # the bus went away
                self._lost_can(endpoint, exc)

    def _read_can(self, endpoint: CanEndpoint) -> None:
        """Take every frame waiting on the CAN endpoint (the DBC's frames)."""
        frames, rejected = endpoint.poll_frames(self.protocol, 0.0)
        if rejected:
            self.counters["can_bad_frames"] += len(rejected)
        if frames:
            at = self.clock()  # read together: one arrival time
            for frame in frames:
                self._take_frame(frame, at)
