"""Typed values of the CAN protocol: node ids and states, and one dataclass per kind of frame.

The enumerations mirror the DBC's node attributes and VAL_ tables; :class:`CanProtocol`
checks at load time that they agree, so the DBC stays the one source of truth.

The frame classes are slotted dataclasses, equal and hashable by value, and treated as
read-only values by every consumer. They are not ``frozen``: a frozen dataclass builds itself
through ``object.__setattr__`` per field, about four times the cost of a plain one, and the
decoder builds one per received frame (benchmarks/can_codec.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Literal


class Node(IntEnum):
    """Node ids (the DBC's ``NodeId`` attributes); heartbeat id = 0x700 + node id."""

    CONTROLLER = 0x01
    MASS_DRIVE_X = 0x11
    MASS_DRIVE_Y = 0x12
    YAW_ESC = 0x13
    ARM = 0x14


class NodeState(IntEnum):
    """Node state carried by every heartbeat (see docs/can-protocol.md for the transitions)."""

    BOOT = 0
    IDLE = 1
    OPERATIONAL = 2
    FAULT = 3
    ESTOP = 4
    STOPPING = 5


class NodeError(IntFlag):
    """Bits of a heartbeat's ``error_code``."""

    NONE = 0
    COMMAND_TIMEOUT = 1 << 0
    AT_END_STOP = 1 << 1
    COMMAND_CLAMPED = 1 << 2
    SENSOR_FAULT = 1 << 3


class EstopAction(IntEnum):
    """``action`` of an ESTOP frame."""

    CLEAR = 0
    STOP = 1


class EstopReason(IntEnum):
    """``reason`` of an ESTOP frame."""

    UNSPECIFIED = 0
    OPERATOR = 1
    CONTROLLER_FAULT = 2
    SENSOR_STALE = 3
    TILT_LIMIT = 4
    NODE_LOST = 5


#: Bit 0 of a command frame's ``flags``: the command is enabled (0 = zero force/torque).
FLAG_ENABLE = 0x01

#: Every defined bit of a heartbeat's error_code.
ERROR_BITS = sum(int(bit) for bit in NodeError)


@dataclass(slots=True, unsafe_hash=True)
class EstopFrame:
    """A decoded ESTOP frame (id 0x000).

    Attributes
    ----------
    source_node
        Who sent it.
    action
        Stop (and latch) or clear.
    reason
        Why.
    counter
        The sender's rolling ESTOP counter, 0..255.
    """

    source_node: Node
    action: EstopAction
    reason: EstopReason
    counter: int


@dataclass(slots=True, unsafe_hash=True)
class CommandFrame:
    """A decoded command frame (CONTROLLER -> a drive), one of the six of a control period.

    Attributes
    ----------
    name
        DBC frame name, e.g. ``"ARM_CMD_A"``.
    seq
        Control-period counter, 0..255.
    enable
        Bit 0 of ``flags``; False requests zero force/torque on this frame's actuators.
    u_index
        Positions in the actuator vector u = [yaw torque, mass x force, mass y force,
        tau1..tau7] that this frame carries.
    values
        The values as on the wire, one per ``u_index`` [N] or [N m].
    """

    name: str
    seq: int
    enable: bool
    u_index: tuple[int, ...]
    values: tuple[float, ...]


@dataclass(slots=True, unsafe_hash=True)
class FeedbackFrame:
    """A decoded feedback frame (a drive -> CONTROLLER): the state of one mass or one joint.

    Attributes
    ----------
    name
        DBC frame name, e.g. ``"ARM_J3_STATE"``.
    sender
        The node that sent it.
    part
        ``"mass"`` (index into q_m: 0 = x, 1 = y) or ``"arm"`` (index into q_r: joint - 1).
    index
        Position within that part's vector.
    position
        Mass position [m] or joint angle [rad].
    velocity
        [m/s] or [rad/s].
    effort
        Applied force [N] or torque [N m].
    seq
        The node's sample counter, 0..255.
    """

    name: str
    sender: Node
    part: Literal["mass", "arm"]
    index: int
    position: float
    velocity: float
    effort: float
    seq: int


@dataclass(slots=True, unsafe_hash=True)
class HeartbeatFrame:
    """A decoded heartbeat (0x700 + node id).

    Attributes
    ----------
    node
        Who sent it.
    state
        The node's state.
    counter
        Rolling heartbeat counter, 0..255.
    error
        Error bits.
    """

    node: Node
    state: NodeState
    counter: int
    error: NodeError


#: Any decoded frame.
Frame = EstopFrame | CommandFrame | FeedbackFrame | HeartbeatFrame
