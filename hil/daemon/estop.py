"""The daemon's emergency-stop latch: any stop latches it, only an operator resume ends it."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from drivers.can.frames import EstopAction, EstopFrame, Node, NodeState

#: After an operator resume, heartbeats still saying ``estop`` are ignored this long [s]
#: (the nodes go to idle on the clear, and say so in their next heartbeat, 100 ms later).
ESTOP_RESUME_GRACE_S = 0.25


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

    def counters(self) -> dict[str, int]:
        """The latch's counters: clears ignored and times it was set."""
        return {"estop_clears_ignored": self.clears_ignored, "estop_latches": self.stops}

    def _latch(self, source: str) -> None:
        if not self.latched:
            self.latched, self.source = True, source
            self.stops += 1
