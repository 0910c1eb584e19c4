"""The emulated CAN drive nodes: the two mass drives, the yaw ESC and the arm.

They follow the protocol of docs/can-protocol.md exactly as real drives would: they apply a
command only while it is fresh, complete and enabled and the controller's heartbeat is alive;
on a command timeout they output zero and flag it; an ESTOP stop latches zero output until the
controller clears it. Their heartbeats report their state at a fixed rate. The mass drives and
the arm hold a brake whenever they are not operational (command timeout, disabled commands, the
controller's heartbeat in state stopping, e-stop, idle): `brakes` says which, and the plant
applies them (sim_bridge.plant). Only a fresh, complete, enabled command releases a brake.
A node that leaves operational other than by an e-stop keeps its last torque until its brake
holds (a real drive's brake delay: the brake takes tens of milliseconds to close, and zero
torque meanwhile lets the arm fall freely); an e-stop removes the torque at once (safe torque
off).
Everything is decided from the frames received and the time passed in (`now`), so the same
object serves the real-time and the lockstep plant.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import can
import numpy as np
from numpy.typing import NDArray

from drivers.can.assembly import AssembledCommand, CommandAssembler
from drivers.can.errors import FrameError
from drivers.can.estop import EstopLatch
from drivers.can.frames import (
    CommandFrame,
    EstopFrame,
    Frame,
    HeartbeatFrame,
    Node,
    NodeError,
    NodeState,
)
from drivers.can.message import decode_message, to_messages
from drivers.can.protocol import CanProtocol
from drivers.can.sequence import next_seq

Vector = NDArray[np.float64]

#: The nodes the plant plays, and which entries of u each one drives.
DRIVE_NODES: dict[Node, tuple[int, ...]] = {
    Node.YAW_ESC: (0,),
    Node.MASS_DRIVE_X: (1,),
    Node.MASS_DRIVE_Y: (2,),
    Node.ARM: tuple(range(3, 10)),
}

# Each node's entries of u as a slice (they are contiguous), in DRIVE_NODES order.
_NODE_SLICES: tuple[tuple[Node, slice], ...] = tuple(
    (node, slice(idx[0], idx[-1] + 1)) for node, idx in DRIVE_NODES.items()
)
assert all(tuple(range(sl.start, sl.stop)) == DRIVE_NODES[node] for node, sl in _NODE_SLICES), (
    "a node's entries of u must be contiguous"
)

_TIMEOUT_BIT = int(NodeError.COMMAND_TIMEOUT)
_CLAMPED_BIT = int(NodeError.COMMAND_CLAMPED)
_END_STOP_BIT = int(NodeError.AT_END_STOP)


def _braked(states: dict[Node, NodeState]) -> NDArray[np.bool_]:
    """The brake mask (10,) of the node states: a read-only array (see `DriveNodes.brakes`)."""
    out = np.zeros(10, dtype=bool)
    for node, sl in _NODE_SLICES:
        if node != Node.YAW_ESC and states[node] != NodeState.OPERATIONAL:
            out[sl] = True
    out.setflags(write=False)
    return out


@dataclass
class NodeCounters:
    """What the emulated nodes saw (cumulative)."""

    commands_applied: int = 0
    command_timeouts: int = 0
    bad_frames: int = 0
    controller_heartbeats: int = 0
    estops: int = 0
    controller_stopping: int = 0


class DriveNodes:
    """All four drive nodes of the platform, as the plant plays them.

    Parameters
    ----------
    protocol
        The CAN protocol (the DBC).
    command_timeout
        A command older than this is not applied [s].
    controller_timeout
        The controller's heartbeat must be newer than this for commands to apply [s].
    heartbeat_period
        Period of each node's heartbeat [s].
    """

    def __init__(
        self,
        protocol: CanProtocol,
        command_timeout: float,
        controller_timeout: float,
        heartbeat_period: float,
    ) -> None:
        self.protocol = protocol
        self.assembler = CommandAssembler(protocol)
        self.estop = EstopLatch()
        self.command_timeout = command_timeout
        self.controller_timeout = controller_timeout
        self.heartbeat_period = heartbeat_period
        self.counters = NodeCounters()
        self._command: AssembledCommand | None = None
        self._command_time = -np.inf
        self._controller_hb_time = -np.inf
        self._controller_state = NodeState.BOOT
        self._states = {node: NodeState.IDLE for node in DRIVE_NODES}
        self._errors: dict[Node, int] = {node: int(NodeError.NONE) for node in DRIVE_NODES}
        self._hb_counter = 0
        self._next_hb = -np.inf
        self._timed_out = False
        # The command's per-node enable flags, worked out once per complete command.
        self._enabled_for: AssembledCommand | None = None
        self._node_enabled: tuple[bool, ...] = ()
        self._node_nonzero: tuple[bool, ...] = ()  # ... and which carry an entry not zero
        self._brakes = _braked(self._states)
        # the values each node applied last while operational, held while its brake closes
        self._last_applied = np.zeros(10)

    # ---- input ----------------------------------------------------------------------
    def feed(self, msg: can.Message, now: float) -> AssembledCommand | None:
        """Take one received frame at time `now` [s]; returns a command when one completes.

        Frames that are not for the drives (other nodes' feedback) are ignored; malformed or
        unknown frames are counted and ignored.
        """
        try:
            frame = decode_message(self.protocol, msg)
        except FrameError:
            self.counters.bad_frames += 1
            return None
        return self.feed_frame(frame, now)

    def feed_frame(self, frame: Frame, now: float) -> AssembledCommand | None:
        """Take one decoded frame at time `now` [s] (see `feed`)."""
        if isinstance(frame, CommandFrame):
            done = self.assembler.feed(frame)
            if done is not None:
                self._command = done
                self._command_time = now
            return done
        if isinstance(frame, HeartbeatFrame):
            if frame.node == Node.CONTROLLER:
                self._controller_hb_time = now
                self.counters.controller_heartbeats += 1
                if frame.state == NodeState.STOPPING != self._controller_state:
                    self.counters.controller_stopping += 1
                self._controller_state = frame.state
            return None
        if isinstance(frame, EstopFrame):
            self.counters.estops += 1
            self.estop.feed(frame)
        return None

    def feed_all(self, msgs: Iterable[can.Message], now: float) -> AssembledCommand | None:
        """`feed` every frame of a received burst at time `now` [s], in order.

        Returns the newest command that one of them completed, or None.
        """
        return _newest(self.feed(msg, now) for msg in msgs)

    def feed_frames(
        self, frames: Iterable[Frame], now: float, rejected: int = 0
    ) -> AssembledCommand | None:
        """`feed_all` for a burst already decoded (`CanEndpoint.poll_frames`): `rejected`
        frames of it did not decode (counted as bad frames)."""
        self.counters.bad_frames += rejected
        return _newest(self.feed_frame(frame, now) for frame in frames)

    # ---- output ---------------------------------------------------------------------
    def output(
        self,
        now: float,
        clamped: NDArray[np.bool_] | None = None,
        engaged: NDArray[np.bool_] | None = None,
    ) -> Vector:
        """The forces/torques the drives apply at `now` (10,) [N, N m], and update states.

        `clamped` marks the entries the plant had to clamp last time (error bit2). `engaged`
        (10,) says which brakes hold now (the plant's `brakes_engaged`): a node that left
        operational (not by an e-stop) stays in state stopping, applying the values it applied
        last, until every brake of its entries holds. Without it such a node outputs zero at
        once.
        """
        cmd = self._command
        fresh = cmd is not None and now - self._command_time <= self.command_timeout
        controller_alive = now - self._controller_hb_time <= self.controller_timeout
        controller_stopping = self._controller_state == NodeState.STOPPING
        timed_out = cmd is not None and not (fresh and controller_alive)
        if timed_out and not self._timed_out:
            self.counters.command_timeouts += 1
        self._timed_out = timed_out
        clamp: list[bool] | None = None
        if clamped is not None:
            clamp = clamped.tolist()
            if True not in clamp:
                clamp = None
        applies = cmd is not None and fresh and controller_alive and not controller_stopping
        if applies and cmd is not self._enabled_for:
            assert cmd is not None
            enabled, values = cmd.enabled.tolist(), cmd.u.tolist()
            self._node_enabled = tuple(all(enabled[sl]) for _, sl in _NODE_SLICES)
            # truthiness is `!= 0.0` for floats (NaN included, -0.0 not)
            self._node_nonzero = tuple(any(values[sl]) for _, sl in _NODE_SLICES)
            self._enabled_for = cmd
        latched = self.estop.latched
        states, errors = self._states, self._errors
        changed = False
        operational: list[slice] = []
        closing: list[slice] = []  # stopping, the last values held until the brake holds
        nonzero = False  # some node applies a command entry that is not zero
        for k, (node, sl) in enumerate(_NODE_SLICES):
            err = _TIMEOUT_BIT if timed_out else 0
            if clamp is not None and True in clamp[sl]:
                err |= _CLAMPED_BIT
            was = states[node]
            if latched:
                state = NodeState.ESTOP
            elif applies and self._node_enabled[k]:
                state = NodeState.OPERATIONAL
                operational.append(sl)
                nonzero = nonzero or self._node_nonzero[k]
            elif was == NodeState.OPERATIONAL or (
                was == NodeState.STOPPING
                and engaged is not None
                and node != Node.YAW_ESC
                and not bool(engaged[sl].all())
            ):
                state = NodeState.STOPPING
                if engaged is not None and node != Node.YAW_ESC and not bool(engaged[sl].all()):
                    closing.append(sl)
            else:
                state = NodeState.IDLE
            if state != states[node]:
                states[node] = state
                changed = True
            errors[node] = err
        if changed:
            braked = _braked(states)
            if not np.array_equal(braked, self._brakes):
                self._brakes = braked
        if nonzero:
            self.counters.commands_applied += 1
        if not operational and not closing:
            return np.zeros(10)
        if len(operational) == len(_NODE_SLICES):
            assert cmd is not None
            u = cmd.u.copy()
            self._last_applied[:] = u
            return u
        u = np.zeros(10)
        for sl in closing:
            u[sl] = self._last_applied[sl]
        for sl in operational:
            assert cmd is not None
            u[sl] = self._last_applied[sl] = cmd.u[sl]
        return u

    def brakes(self) -> NDArray[np.bool_]:
        """Which entries of u (10,) are braked: every mass and arm entry of a node that is not
        operational (the yaw ESC has no brake).

        Read-only, and the same array object for as long as the set of brakes does not change
        (a caller may compare it by identity to see a change).
        """
        return self._brakes

    def set_end_stop(self, node: Node, at_stop: bool) -> None:
        """Flag (error bit1) that a mass sits on its end stop."""
        if at_stop:
            self._errors[node] |= _END_STOP_BIT

    def heartbeats(self, now: float) -> list[can.Message]:
        """The nodes' heartbeat frames if one is due at `now` [s], else [].

        On a fixed grid (next = previous + period, as the controller's), so the rate is the
        nominal one however late the plant's loop calls; after a stall longer than a period the
        grid moves on instead of sending a burst.
        """
        if now < self._next_hb:
            return []
        if now - self._next_hb > self.heartbeat_period:
            self._next_hb = now + self.heartbeat_period
        else:
            self._next_hb += self.heartbeat_period
        counter = self._hb_counter
        self._hb_counter = next_seq(counter)
        return to_messages(
            self.protocol.encode_heartbeat(node, self._states[node], counter, self._errors[node])
            for node in DRIVE_NODES
        )

    @property
    def command(self) -> AssembledCommand | None:
        """The newest complete command."""
        return self._command

    @property
    def command_time(self) -> float:
        """When the newest complete command completed [s] (the `now` of its `feed`)."""
        return float(self._command_time)

    def command_for(self, seq: int) -> AssembledCommand | None:
        """The newest command if its seq is `seq` (lockstep), else None."""
        cmd = self._command
        return cmd if cmd is not None and cmd.seq == seq else None

    @property
    def own_ids(self) -> frozenset[int]:
        """Arbitration ids these nodes transmit (feedback, heartbeats)."""
        ids: set[int] = set()
        for node in DRIVE_NODES:
            ids |= set(self.protocol.transmit_ids(node))
        ids.discard(0)  # ESTOP may come from anyone
        return frozenset(ids)


def _newest(commands: Iterable[AssembledCommand | None]) -> AssembledCommand | None:
    """The last command that is not None of `commands` (fed in order), or None."""
    done = None
    for cmd in commands:
        if cmd is not None:
            done = cmd
    return done
