"""What the drives' decoded CAN frames say: feedback sets, heartbeats and e-stops."""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable

from drivers.can.assembly import FeedbackAssembler, FeedbackSample
from drivers.can.frames import EstopFrame, FeedbackFrame, Frame, HeartbeatFrame, Node, NodeState
from hil.daemon.estop import DaemonEstop
from hil.daemon.foreign import ForeignCommandCheck

#: The drive nodes the controller needs alive.
DRIVE_NODES = (Node.MASS_DRIVE_X, Node.MASS_DRIVE_Y, Node.YAW_ESC, Node.ARM)

#: Sequence numbers whose newest feedback frame's arrival is kept (lockstep's refused sets).
SEQ_SEEN_KEPT = 8

_STATE_NAMES = {s: s.name.lower() for s in NodeState}


class DriveInputs:
    """The drives' newest feedback sample, their heartbeats and the e-stop latch (`take`).

    Parameters
    ----------
    assembler
        Assembles the feedback frames into samples (and checks their plausibility).
    lock
        Held while the state changes (the sensor hub's lock: its snapshots read it).
    drive_nodes
        The nodes whose heartbeats the snapshots show (none where the drives' master
        names lost drives itself).
    clock
        Monotonic clock [s].

    Attributes
    ----------
    feedback, completed
        Newest complete feedback sample and the monotonic time it completed [s] (None
        before the first).
    estop
        The daemon's e-stop latch.
    foreign
        The foreign-command check of each completed sample.
    version
        Incremented on every new input.
    """

    def __init__(
        self,
        assembler: FeedbackAssembler,
        lock: threading.Lock,
        drive_nodes: tuple[Node, ...] = DRIVE_NODES,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.assembler = assembler
        self.estop = DaemonEstop(clock)
        self.foreign = ForeignCommandCheck()
        self.feedback: FeedbackSample | None = None
        self.completed: float | None = None
        self.version = 0
        self._lock = lock
        self._drive_nodes = drive_nodes
        self._names = tuple((n, n.name.lower()) for n in drive_nodes)
        # when the newest feedback frame of each recent seq arrived [s]
        self._seq_seen: OrderedDict[int, float] = OrderedDict()
        self._seq_newest: int | None = None  # the newest (last) key of _seq_seen
        self._node_seen: dict[Node, float] = {}
        self._node_states: dict[Node, NodeState] = {}
        self._nodes_changed = True  # node_seen or node_states changed since the last view
        self._view_seen: dict[str, float | None] = {}
        self._view_states: dict[str, str] = {}

    def take(self, frame: Frame, now: float) -> None:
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
                sample = self.assembler.feed(frame, now)
            if sample is not None:
                foreign = self.foreign.check(frame.sender, sample, now)
                with self._lock:
                    self.feedback, self.completed = sample, now
                    if foreign:
                        self.foreign.mark(frame.sender, now)
                self.version += 1
        elif isinstance(frame, HeartbeatFrame):
            if frame.node in self._drive_nodes:
                with self._lock:
                    self._node_seen[frame.node] = now
                    self._node_states[frame.node] = frame.state
                    self._nodes_changed = True
                    self.estop.node_state(frame.node, frame.state)
        elif isinstance(frame, EstopFrame):
            with self._lock:
                self.estop.feed(frame)
            self.version += 1

    def completed_sample(self, sample: FeedbackSample, now: float) -> None:
        """A feedback sample that completed at `now` [s] outside `take` (a drive profile's)."""
        with self._lock:
            self.feedback, self.completed = sample, now
        self.version += 1

    def frame_seen(self, seq: int) -> float | None:
        """When the newest feedback frame with `seq` arrived [s] (call under the lock)."""
        return self._seq_seen.get(seq)

    def operator_resume(self) -> None:
        """The operator resumed: release the latch, forget the drives' states (under the lock)."""
        self.estop.operator_resume()
        self._node_states.clear()
        self._nodes_changed = True

    def nodes(self) -> tuple[dict[str, float | None], dict[str, str]]:
        """Each drive node's last heartbeat [s] (None: never) and state name, by node name
        (call under the lock; rebuilt only when they changed, shared until then)."""
        if self._nodes_changed:
            self._nodes_changed = False
            seen, states = self._node_seen, self._node_states
            self._view_seen = {name: seen.get(n) for n, name in self._names}
            self._view_states = {
                name: _STATE_NAMES[states[n]] for n, name in self._names if n in states
            }
        return self._view_seen, self._view_states

    def counters(self) -> dict[str, int]:
        """The latch's, the foreign-command check's and the plausibility checks' counters."""
        out = {**self.foreign.counters(), **self.estop.counters()}
        checks = self.assembler.plausibility
        if checks is not None:
            out.update({f"feedback_implausible_{k}": v for k, v in checks.rejected.items()})
        return out
