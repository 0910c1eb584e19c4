"""The DBC file loaded with cantools and bound to the model's vectors, checked once at load.

The wire layout (ids, DLCs, bit positions, scaling, ranges, senders, value tables) lives in
``pendulum_hil.dbc`` and nowhere else. This module adds only what a DBC cannot say: which
signal carries which entry of the model's vectors, by the names of :mod:`description.names`.
:func:`load_spec` refuses a DBC that disagrees with that binding or with the enumerations of
:mod:`drivers.can.frames`.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, Literal

import cantools

from description.names import ACTUATORS, ARM_JOINTS, JOINTS, QM
from drivers.can.errors import ProtocolDefinitionError, UnknownFrameError
from drivers.can.frames import (
    ERROR_BITS,
    FLAG_ENABLE,
    EstopAction,
    EstopReason,
    Node,
    NodeState,
)

#: The protocol's DBC file, shipped inside the package.
DBC_PATH = Path(__file__).with_name("pendulum_hil.dbc")

#: Heartbeat id of a node = HEARTBEAT_BASE + node id (CANopen's convention).
HEARTBEAT_BASE = 0x700

#: Name of CONTROLLER's emergency-stop frame (id 0, the only one whose clear is honoured).
ESTOP_FRAME = "ESTOP"

#: Each node's emergency-stop frame, on its own id (0x000 + node id; CONTROLLER's is 0).
ESTOP_FRAMES: Mapping[str, str] = {
    "ESTOP": "CONTROLLER",
    "ESTOP_MASS_X": "MASS_DRIVE_X",
    "ESTOP_MASS_Y": "MASS_DRIVE_Y",
    "ESTOP_YAW": "YAW_ESC",
    "ESTOP_ARM": "ARM",
}

#: Command frames: (signal, actuator) pairs, actuators named as in description.names.ACTUATORS.
COMMAND_BINDING: Mapping[str, tuple[tuple[str, str], ...]] = {
    "MASS_X_CMD": (("force", "mass_x_force"),),
    "MASS_Y_CMD": (("force", "mass_y_force"),),
    "YAW_CMD": (("torque", "yaw_torque"),),
    "ARM_CMD_A": tuple((f"tau{j}", f"arm_tau{j}") for j in (1, 2, 3)),
    "ARM_CMD_B": tuple((f"tau{j}", f"arm_tau{j}") for j in (4, 5, 6)),
    "ARM_CMD_C": (("tau7", "arm_tau7"),),
}

#: Feedback frames: the joint of description.names.JOINTS whose state the frame carries.
FEEDBACK_BINDING: Mapping[str, str] = {
    "MASS_X_STATE": "mass_x",
    "MASS_Y_STATE": "mass_y",
    **{f"ARM_J{j + 1}_STATE": name for j, name in enumerate(ARM_JOINTS)},
}

#: The feedback signal that carries the applied force (masses) or torque (joints).
EFFORT_SIGNAL: Mapping[str, str] = {"mass": "force", "arm": "torque"}

#: The mass joints, in the order of q_m.
MASS_JOINTS: tuple[str, ...] = JOINTS[QM]

FrameKind = Literal["estop", "command", "feedback", "heartbeat"]
Part = Literal["mass", "arm"]


@dataclass(frozen=True, slots=True)
class SignalSpec:
    """One DBC signal with its range in physical and in raw units.

    Attributes
    ----------
    name, unit
        As in the DBC (unit "" when none).
    minimum, maximum
        The DBC's range, physical units.
    raw_min, raw_max
        The same range as raw integers.
    choices
        Raw values of the VAL_ table, or None when the signal has none.
    conversion
        cantools' conversion object (raw <-> physical).
    """

    name: str
    unit: str
    minimum: float
    maximum: float
    raw_min: int
    raw_max: int
    choices: frozenset[int] | None
    conversion: Any


@dataclass(frozen=True, slots=True)
class FrameSpec:
    """One DBC frame, what it carries, and who sends it.

    Attributes
    ----------
    name, frame_id, length
        DBC name, 11-bit id, DLC [bytes].
    kind
        Which family of the protocol it belongs to.
    senders
        DBC node names that may send it.
    message
        The cantools message (encodes and decodes).
    signals
        Its signals by name.
    cycle_time
        GenMsgCycleTime [s], or None for event frames.
    control_periodic
        True for frames sent once per control period (HilSchedule = ControlPeriod).
    """

    name: str
    frame_id: int
    length: int
    kind: FrameKind
    senders: tuple[str, ...]
    message: Any
    signals: Mapping[str, SignalSpec]
    cycle_time: float | None
    control_periodic: bool

    @property
    def label(self) -> str:
        """``NAME (0xID)``, for messages."""
        return f"{self.name} (0x{self.frame_id:03X})"


def load_database(path: str | Path = DBC_PATH) -> Any:
    """Parse a DBC file with cantools in strict mode.

    Returns
    -------
    cantools.database.can.Database

    Raises
    ------
    ProtocolDefinitionError
        When the file is missing or does not parse.
    """
    try:
        return cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises many kinds; all mean "not a usable DBC"
        raise ProtocolDefinitionError(f"cannot load DBC {path}: {exc}") from None


@functools.lru_cache(maxsize=4)
def dbc_sha256(path: str | Path = DBC_PATH) -> str:
    """SHA-256 (hex) of the DBC file's bytes (read once per process and path)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@functools.lru_cache(maxsize=4)
def load_spec(path: str | Path = DBC_PATH) -> ProtocolSpec:
    """Load and check the DBC at ``path`` once per process (cached)."""
    return ProtocolSpec(load_database(path))


class ProtocolSpec:
    """The DBC bound to the model's vectors: frames by id and name, and what each carries.

    Parameters
    ----------
    database
        A cantools database (see :func:`load_database`).

    Raises
    ------
    ProtocolDefinitionError
        When the DBC lacks a bound frame or signal, a frame has no binding, node ids or VAL_
        tables differ from :mod:`drivers.can.frames`, or a range does not fit its signal.
    """

    def __init__(self, database: Any) -> None:
        self.database = database
        self._node_ids = _node_ids(database)
        specs = sorted((self._frame_spec(m) for m in database.messages), key=_frame_id)
        self.by_id: Mapping[int, FrameSpec] = {s.frame_id: s for s in specs}
        self.by_name: Mapping[str, FrameSpec] = {s.name: s for s in specs}
        #: The six command frames of a control period, in id order.
        self.commands = tuple(s for s in specs if s.kind == "command")
        #: The nine feedback frames of a sample, in id order.
        self.feedback = tuple(s for s in specs if s.kind == "feedback")
        self._check_binding()
        self._check_value_tables()
        #: u indices each command frame carries, in the order of its bound signals.
        self.command_index: Mapping[str, tuple[int, ...]] = {
            s.name: tuple(ACTUATORS.index(a) for _, a in COMMAND_BINDING[s.name])
            for s in self.commands
        }
        self._slots: Mapping[tuple[Part, int], FrameSpec] = {
            feedback_slot(s.name): s for s in self.feedback
        }
        bitrate = database.dbc.attributes.get("Baudrate") if database.dbc else None
        #: The bus's nominal bitrate from the DBC's Baudrate attribute [bit/s].
        self.bitrate: int | None = int(bitrate.value) if bitrate is not None else None

    def frame(self, name: str) -> FrameSpec:
        """The frame called ``name``."""
        try:
            return self.by_name[name]
        except KeyError:
            raise UnknownFrameError(name, "no frame of that name in the DBC") from None

    def heartbeat_id(self, node: Node) -> int:
        """Arbitration id of ``node``'s heartbeat (0x700 + node id)."""
        return HEARTBEAT_BASE + int(node)

    def transmit_ids(self, node: Node) -> frozenset[int]:
        """Ids that only ``node`` transmits (frames several nodes may send are left out)."""
        return frozenset(s.frame_id for s in self.by_id.values() if s.senders == (node.name,))

    @property
    def feedback_groups(self) -> dict[Node, tuple[str, ...]]:
        """Feedback frame names by sending node; each node numbers its samples itself."""
        groups: dict[Node, list[str]] = {}
        for s in self.feedback:
            groups.setdefault(Node[s.senders[0]], []).append(s.name)
        return {node: tuple(names) for node, names in groups.items()}

    def feedback_frame(self, part: Part, index: int) -> FrameSpec:
        """The feedback frame of mass ``index`` (0 x, 1 y) or of arm joint ``index`` (0..6)."""
        try:
            return self._slots[(part, index)]
        except KeyError:
            raise ProtocolDefinitionError(f"no feedback frame for {part}[{index}]") from None

    def part_size(self, part: Part) -> int:
        """Number of feedback frames of ``part``: 2 masses, 7 joints."""
        return sum(1 for p, _ in self._slots if p == part)

    def _frame_spec(self, msg: Any) -> FrameSpec:
        senders = tuple(msg.senders)
        kind: FrameKind
        if msg.name in ESTOP_FRAMES:
            kind = "estop"
        elif msg.name in COMMAND_BINDING:
            kind = "command"
        elif msg.name in FEEDBACK_BINDING:
            kind = "feedback"
        elif len(senders) == 1 and msg.frame_id == HEARTBEAT_BASE + self._node_ids[senders[0]]:
            kind = "heartbeat"
        else:
            raise ProtocolDefinitionError(f"DBC frame {msg.name} has no binding in dbc.py")
        if msg.is_extended_frame or msg.is_fd:
            raise ProtocolDefinitionError(f"DBC frame {msg.name} is not a classic 11-bit frame")
        if kind != "estop" and len(senders) != 1:
            raise ProtocolDefinitionError(f"DBC frame {msg.name} must have exactly one sender")
        attrs = msg.dbc.attributes if msg.dbc is not None else {}
        schedule = attrs.get("HilSchedule")
        signals = {s.name: _signal_spec(msg.name, s) for s in msg.signals}
        return FrameSpec(
            name=msg.name,
            frame_id=int(msg.frame_id),
            length=int(msg.length),
            kind=kind,
            senders=senders,
            message=msg,
            signals=signals,
            cycle_time=msg.cycle_time / 1000.0 if msg.cycle_time else None,
            control_periodic=schedule is not None and _enum_value(schedule) == "ControlPeriod",
        )

    def _check_binding(self) -> None:
        wanted_frames = set(COMMAND_BINDING) | set(FEEDBACK_BINDING) | set(ESTOP_FRAMES)
        missing = wanted_frames - set(self.by_name)
        if missing:
            raise ProtocolDefinitionError(f"DBC lacks the frames {sorted(missing)}")
        covered = [a for s in self.commands for _, a in COMMAND_BINDING[s.name]]
        if sorted(covered) != sorted(ACTUATORS):
            raise ProtocolDefinitionError("command frames do not carry each actuator exactly once")
        for spec in self.commands:
            wanted = {sig for sig, _ in COMMAND_BINDING[spec.name]} | {"seq", "flags"}
            _check_signals(spec, wanted)
        for spec in self.feedback:
            part, _ = feedback_slot(spec.name)
            _check_signals(spec, {"position", "velocity", EFFORT_SIGNAL[part], "seq"})
        for node in Node:
            hb = self.by_id.get(self.heartbeat_id(node))
            if hb is None or hb.kind != "heartbeat":
                raise ProtocolDefinitionError(f"DBC has no heartbeat frame for {node.name}")
            _check_signals(hb, {"state", "counter", "error_code"})
        for name, sender in ESTOP_FRAMES.items():
            spec = self.frame(name)
            _check_signals(spec, {"source_node", "action", "reason", "counter"})
            if spec.senders != (sender,):
                raise ProtocolDefinitionError(f"{name} must be sent by {sender} alone")
        if self.frame(ESTOP_FRAME).frame_id != min(self.by_id):
            raise ProtocolDefinitionError("ESTOP must have the lowest id (highest priority)")
        estop_ids = {self.frame(name).frame_id for name in ESTOP_FRAMES}
        if max(estop_ids) > min(i for i in self.by_id if i not in estop_ids):
            raise ProtocolDefinitionError("every ESTOP frame must win arbitration over the rest")

    def _check_value_tables(self) -> None:
        tables: list[tuple[FrameSpec, str, dict[int, str]]] = []
        for name in ESTOP_FRAMES:
            estop = self.frame(name)
            tables += [
                (estop, "source_node", {int(n): n.name for n in Node}),
                (estop, "action", _lower_names(EstopAction)),
                (estop, "reason", _lower_names(EstopReason)),
            ]
        for spec in self.by_id.values():
            if spec.kind == "heartbeat":
                tables.append((spec, "state", _lower_names(NodeState)))
                if spec.signals["error_code"].raw_max != ERROR_BITS:
                    raise ProtocolDefinitionError(f"{spec.name}.error_code range != NodeError bits")
            if spec.kind == "command" and spec.signals["flags"].raw_max != FLAG_ENABLE:
                raise ProtocolDefinitionError(f"{spec.name}.flags range != the defined flag bits")
        for spec, signal, expected in tables:
            sig = spec.message.get_signal_by_name(signal)
            found = {int(k): str(v) for k, v in (sig.choices or {}).items()}
            if found != expected:
                raise ProtocolDefinitionError(
                    f"VAL_ table of {spec.name}.{signal} is {found}, the code says {expected}"
                )


def feedback_slot(frame: str) -> tuple[Part, int]:
    """Which part (mass or arm) and which index the feedback frame ``frame`` carries."""
    joint = FEEDBACK_BINDING[frame]
    if joint in MASS_JOINTS:
        return "mass", MASS_JOINTS.index(joint)
    return "arm", ARM_JOINTS.index(joint)


def _node_ids(database: Any) -> dict[str, int]:
    ids: dict[str, int] = {}
    for node in database.nodes:
        attrs = node.dbc.attributes if node.dbc is not None else {}
        if "NodeId" not in attrs:
            raise ProtocolDefinitionError(f"DBC node {node.name} has no NodeId attribute")
        ids[node.name] = int(attrs["NodeId"].value)
    expected = {n.name: int(n) for n in Node}
    if ids != expected:
        raise ProtocolDefinitionError(f"DBC node ids {ids} differ from the code's {expected}")
    return ids


def _signal_spec(frame: str, sig: Any) -> SignalSpec:
    scale, offset = float(sig.scale), float(sig.offset)
    if sig.minimum is None or sig.maximum is None:
        raise ProtocolDefinitionError(f"DBC signal {frame}.{sig.name} has no [min|max] range")
    raw_lo = (float(sig.minimum) - offset) / scale
    raw_hi = (float(sig.maximum) - offset) / scale
    for bound in (raw_lo, raw_hi):
        if abs(bound - round(bound)) > 1e-6:
            raise ProtocolDefinitionError(
                f"DBC signal {frame}.{sig.name}: range bound not on its {scale:g} grid"
            )
    bits_lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
    bits_hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    if round(raw_lo) < bits_lo or round(raw_hi) > bits_hi:
        raise ProtocolDefinitionError(
            f"DBC signal {frame}.{sig.name}: range does not fit in {sig.length} bits"
        )
    return SignalSpec(
        name=sig.name,
        unit=sig.unit or "",
        minimum=float(sig.minimum),
        maximum=float(sig.maximum),
        raw_min=round(raw_lo),
        raw_max=round(raw_hi),
        choices=frozenset(int(k) for k in sig.choices) if sig.choices else None,
        conversion=sig.conversion,
    )


def _check_signals(spec: FrameSpec, wanted: set[str]) -> None:
    if set(spec.signals) != wanted:
        raise ProtocolDefinitionError(
            f"DBC frame {spec.name} has signals {sorted(spec.signals)}, expected {sorted(wanted)}"
        )


def _enum_value(attribute: Any) -> str:
    choices = attribute.definition.choices
    value = attribute.value
    return str(choices[value]) if isinstance(value, int) and choices else str(value)


def _lower_names(enum: type[Enum]) -> dict[int, str]:
    return {int(m.value): m.name.lower() for m in enum}


def _frame_id(spec: FrameSpec) -> int:
    return spec.frame_id
