"""The daemon's writes: each period's command frames with their counter, and the heartbeat."""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from drivers.can.frames import NodeState
from drivers.can.sequence import next_seq
from hil.daemon.can_link import FrameData
from hil.daemon.lifecycle import Lifecycle, State

#: The controller's heartbeat state in each lifecycle state.
HEARTBEAT_STATE = {
    State.STARTING: NodeState.BOOT,
    State.WAITING: NodeState.IDLE,
    State.RUNNING: NodeState.OPERATIONAL,
    State.HOLDING: NodeState.OPERATIONAL,
    State.FAULT: NodeState.FAULT,
    State.STOPPING: NodeState.STOPPING,
}


class FrameSink(Protocol):
    """What the writer needs of the daemon's inputs (`hil.daemon.sensors.SensorHub`)."""

    resends_commands: bool

    def send(self, frames: list[FrameData]) -> bool: ...

    def command_frames(self, u: NDArray[np.float64], seq: int, enable: bool) -> list[FrameData]: ...

    def stop_frames(self, seq: int) -> list[FrameData]: ...

    def heartbeat_frame(self, state: NodeState, counter: int) -> FrameData: ...


class CommandWriter:
    """Sends the commands (`write`), the controlled stop's last ones (`write_stop`), the
    heartbeat on its fixed grid (`heartbeat`) and the lockstep's resends (`resend`).

    Parameters
    ----------
    sink
        Encodes and sends the frames (the drive profile's).
    lifecycle
        Its state is the heartbeat's.
    heartbeat_period
        The heartbeat's period [s].

    Attributes
    ----------
    seq
        The counter of the next command set (0..255; lockstep sets it to the sample's).
    next_heartbeat
        Monotonic time the next heartbeat is due [s].
    commands_sent
        Command sets sent (counter).
    """

    def __init__(self, sink: FrameSink, lifecycle: Lifecycle, heartbeat_period: float) -> None:
        self.sink = sink
        self.lifecycle = lifecycle
        self.seq = 0
        self.next_heartbeat = -math.inf
        self.commands_sent = 0
        self._hb_period = heartbeat_period
        self._hb_counter = 0
        self._actuated_before = False
        self._last_frames: list[FrameData] = []  # the last commands, for a resend

    def write(self, u: NDArray[np.float64], enable: bool, now: float) -> None:
        """Send the command `u` (10,) [N m, N] (enabled or not) at monotonic `now` [s]."""
        # The heartbeat goes first, so a drive that sees our first command has seen us alive.
        self.heartbeat(now, force=enable and not self._actuated_before)
        self._actuated_before = self._actuated_before or enable
        frames = self.sink.command_frames(u, self.seq, enable)
        if self.sink.send(frames):
            self.commands_sent += 1
        self._last_frames = frames if self.sink.resends_commands else []
        self.seq = next_seq(self.seq)

    def write_stop(self) -> None:
        """Send the controlled stop's last commands (the drives brake)."""
        self.sink.send(self.sink.stop_frames(self.seq))
        self.seq = next_seq(self.seq)

    def resend(self) -> bool:
        """Send the last commands again (the plant may have lost a frame); False when there is
        nothing to resend (none yet, or a drive profile whose commands are steps)."""
        if not self._last_frames:
            return False
        self.sink.send(self._last_frames)
        return True

    def heartbeat(self, now: float, force: bool = False) -> None:
        """The controller's heartbeat when due on its fixed grid (or now, with `force`).

        The grid is kept (next = previous + period), so the rate is the nominal one however
        late each cycle is; after a stall longer than a period the grid skips ahead instead of
        sending a burst.
        """
        if not force and now < self.next_heartbeat:
            return
        if now - self.next_heartbeat > self._hb_period or force:
            self.next_heartbeat = now + self._hb_period
        else:
            self.next_heartbeat += self._hb_period
        state = HEARTBEAT_STATE[self.lifecycle.state]
        frame = self.sink.heartbeat_frame(state, self._hb_counter)
        self._hb_counter = next_seq(self._hb_counter)
        self.sink.send([frame])

    def counters(self) -> dict[str, int]:
        """The writer's counter."""
        return {"commands_sent": self.commands_sent}
