"""The CAN codec: model vectors <-> python-can messages, through cantools and the DBC only.

Encoders clamp physical values to the DBC's ranges and count it; the decoder rejects any frame
that is not exactly as the DBC says, with one :class:`~drivers.can.errors.FrameError` subclass
per kind of problem. The layout itself is read from the DBC by :mod:`drivers.can.dbc`.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.can.dbc import (
    COMMAND_BINDING,
    DBC_PATH,
    EFFORT_SIGNAL,
    ESTOP_FRAMES,
    FrameSpec,
    feedback_slot,
    load_spec,
)
from drivers.can.errors import (
    EncodeError,
    FrameError,
    FrameLengthError,
    FrameTypeError,
    SignalRangeError,
    UnknownFrameError,
)
from drivers.can.frames import (
    FLAG_ENABLE,
    CommandFrame,
    EstopAction,
    EstopFrame,
    EstopReason,
    FeedbackFrame,
    Frame,
    HeartbeatFrame,
    Node,
    NodeError,
    NodeState,
)
from drivers.can.stats import LinkStats

FloatArray = NDArray[np.float64]

#: Every defined bit of a heartbeat's error_code.
_ERROR_BITS = sum(int(bit) for bit in NodeError)


class CanProtocol:
    """Encoder and decoder of every frame of the protocol (the DBC loaded once).

    Parameters
    ----------
    dbc_path
        The DBC file; the package's ``pendulum_hil.dbc`` by default.
    stats
        Counters to update (decoded, rejected, clamped); a fresh :class:`LinkStats` by default.

    Raises
    ------
    ProtocolDefinitionError
        When the DBC and the binding to the model's vectors disagree.

    Notes
    -----
    Encoders clamp physical values to the DBC range, add the number of clamped values to
    ``stats.clamped`` and name them in :attr:`last_clamped`; values that are not finite, and
    counters outside 0..255, raise :class:`EncodeError` instead. :meth:`decode` rejects every
    frame that is not exactly as the DBC says, with a :class:`FrameError` subclass, and counts
    each outcome in ``stats``.
    """

    def __init__(self, dbc_path: str | Path = DBC_PATH, stats: LinkStats | None = None) -> None:
        #: The DBC, loaded and checked (shared by every instance in the process).
        self.spec = load_spec(dbc_path)
        self.stats = stats if stats is not None else LinkStats()
        #: Names (``FRAME.signal``) of the values clamped by the latest encode call.
        self.last_clamped: tuple[str, ...] = ()
        #: u (10,) as put on the wire by the newest `encode_commands` call (clamped; zeros
        #: when disabled), or None before the first: what the drives were told to apply.
        self.last_command: FloatArray | None = None

    # ----- the protocol's shape, from the DBC -------------------------------------------------

    @property
    def nu(self) -> int:
        """Length of the command vector u."""
        return sum(len(i) for i in self.spec.command_index.values())

    @property
    def command_frames(self) -> tuple[str, ...]:
        """Names of the command frames of one control period, in id order."""
        return tuple(s.name for s in self.spec.commands)

    @property
    def feedback_frames(self) -> tuple[str, ...]:
        """Names of the feedback frames of one sample, in id order."""
        return tuple(s.name for s in self.spec.feedback)

    @property
    def feedback_groups(self) -> dict[Node, tuple[str, ...]]:
        """Feedback frame names by sending node; each node numbers its samples itself."""
        return self.spec.feedback_groups

    def frame_id(self, name: str) -> int:
        """Arbitration id of the DBC frame ``name``."""
        return self.spec.frame(name).frame_id

    def frame_name(self, frame_id: int) -> str:
        """Name of the DBC frame with arbitration id ``frame_id``."""
        try:
            return self.spec.by_id[frame_id].name
        except KeyError:
            raise UnknownFrameError(f"0x{frame_id:03X}", "not in the DBC") from None

    def heartbeat_id(self, node: Node) -> int:
        """Arbitration id of ``node``'s heartbeat (0x700 + node id)."""
        return self.spec.heartbeat_id(node)

    def transmit_ids(self, node: Node) -> frozenset[int]:
        """Ids that only ``node`` transmits: the own ids a bus endpoint drops on receive.

        Frames that several nodes may send (ESTOP) are left out; their payload names the sender.
        """
        return self.spec.transmit_ids(node)

    # ----- encoders --------------------------------------------------------------------------

    def encode_commands(self, u: ArrayLike, seq: int, enable: bool = True) -> list[can.Message]:
        """Encode one control period's command frames.

        Parameters
        ----------
        u
            (10,) commands [yaw torque [N m], mass x force [N], mass y force [N],
            tau1..tau7 [N m]] (the order of ``description.names.ACTUATORS``).
        seq
            Control-period counter, 0..255; the same in all six frames.
        enable
            False sends zero force/torque with the enable flag cleared (``u`` is ignored).

        Returns
        -------
        list of can.Message
            The six frames, in id order (0x101..0x106).

        Raises
        ------
        EncodeError
            When ``u`` has the wrong shape or a value that is not finite, or ``seq`` is not
            in 0..255. Values outside the DBC range are clamped and counted, not raised.
        """
        vec = _vector(u, self.nu, "u")
        seq = _counter(seq, "seq")
        clamped: list[str] = []
        out = []
        sent = np.zeros(self.nu)
        for spec in self.spec.commands:
            values: dict[str, float] = {"seq": seq, "flags": FLAG_ENABLE if enable else 0}
            for (signal, _), i in zip(
                COMMAND_BINDING[spec.name], self.spec.command_index[spec.name], strict=True
            ):
                values[signal] = self._clamp(spec, signal, vec[i], clamped) if enable else 0.0
                sent[i] = values[signal]
            out.append(self._encode(spec, values))
        self._record_clamped(clamped)
        self.last_command = sent
        return out

    def encode_mass_state(
        self, axis: int, position: float, velocity: float, force: float, seq: int
    ) -> can.Message:
        """Encode the state frame of one mass drive (what MASS_DRIVE_X or _Y sends).

        Parameters
        ----------
        axis
            0 for the x mass (MASS_X_STATE), 1 for the y mass (MASS_Y_STATE).
        position
            Mass position [m].
        velocity
            Mass velocity [m/s].
        force
            Force applied by the drive [N].
        seq
            The drive's sample counter, 0..255.
        """
        if axis not in (0, 1):
            raise EncodeError(f"mass axis must be 0 (x) or 1 (y), got {axis!r}")
        spec = self.spec.feedback_frame("mass", axis)
        clamped: list[str] = []
        msg = self._encode_state(spec, position, velocity, force, _counter(seq, "seq"), clamped)
        self._record_clamped(clamped)
        return msg

    def encode_arm_state(
        self, qr: ArrayLike, qr_dot: ArrayLike, qr_tau: ArrayLike, seq: int
    ) -> list[can.Message]:
        """Encode the seven joint-state frames of one arm sample (what the ARM node sends).

        Parameters
        ----------
        qr
            (7,) joint angles [rad].
        qr_dot
            (7,) joint velocities [rad/s].
        qr_tau
            (7,) applied joint torques [N m].
        seq
            The arm's sample counter, 0..255; the same in all seven frames.
        """
        clamped: list[str] = []
        out = self._arm_frames(qr, qr_dot, qr_tau, _counter(seq, "seq"), clamped)
        self._record_clamped(clamped)
        return out

    def encode_feedback(
        self,
        qm: ArrayLike,
        qm_dot: ArrayLike,
        qm_force: ArrayLike,
        qr: ArrayLike,
        qr_dot: ArrayLike,
        qr_tau: ArrayLike,
        seq: int,
    ) -> list[can.Message]:
        """Encode the nine feedback frames of one sample, all with the same ``seq``.

        Parameters
        ----------
        qm, qm_dot, qm_force
            (2,) mass positions [m], velocities [m/s], applied forces [N] (x, y).
        qr, qr_dot, qr_tau
            (7,) joint angles [rad], velocities [rad/s], applied torques [N m].
        seq
            Sample counter, 0..255 (in lockstep: the seq of the commands being answered).

        Returns
        -------
        list of can.Message
            MASS_X_STATE, MASS_Y_STATE, ARM_J1_STATE..ARM_J7_STATE, in id order.
        """
        n = self.spec.part_size("mass")
        m, md = _vector(qm, n, "qm"), _vector(qm_dot, n, "qm_dot")
        mf = _vector(qm_force, n, "qm_force")
        seq = _counter(seq, "seq")
        clamped: list[str] = []
        out = [
            self._encode_state(
                self.spec.feedback_frame("mass", i), m[i], md[i], mf[i], seq, clamped
            )
            for i in range(n)
        ]
        out += self._arm_frames(qr, qr_dot, qr_tau, seq, clamped)
        self._record_clamped(clamped)
        return out

    def encode_heartbeat(
        self, node: Node, state: NodeState, counter: int, error_code: int = 0
    ) -> can.Message:
        """Encode ``node``'s heartbeat.

        Parameters
        ----------
        node
            The sender.
        state
            Its state.
        counter
            Rolling heartbeat counter, 0..255.
        error_code
            :class:`NodeError` bits (bit0 command timeout, bit1 at end stop, bit2 command
            clamped, bit3 sensor fault).
        """
        node, state = _enum(Node, node, "node"), _enum(NodeState, state, "state")
        spec = self.spec.by_id[self.heartbeat_id(node)]  # every node has one (checked at load)
        code = operator.index(error_code)
        if code & ~_ERROR_BITS or code < 0:
            raise EncodeError(f"{spec.label}: error_code 0x{code:X} has undefined bits")
        values = {"state": int(state), "counter": _counter(counter, "counter"), "error_code": code}
        return self._encode(spec, values)

    def encode_estop(
        self, source_node: Node, action: EstopAction, reason: EstopReason, counter: int
    ) -> can.Message:
        """Encode the ESTOP frame of `source_node`, on its own id (0x000 + node id; 0 for
        CONTROLLER).

        Parameters
        ----------
        source_node
            The sender; it picks the frame (each node has its own ESTOP id).
        action
            STOP latches every node in state estop; CLEAR (honoured only from CONTROLLER)
            releases it.
        reason
            Why.
        counter
            The sender's rolling ESTOP counter, 0..255.
        """
        values = {
            "source_node": int(_enum(Node, source_node, "source_node")),
            "action": int(_enum(EstopAction, action, "action")),
            "reason": int(_enum(EstopReason, reason, "reason")),
            "counter": _counter(counter, "counter"),
        }
        node = _enum(Node, source_node, "source_node")
        name = next(n for n, sender in ESTOP_FRAMES.items() if sender == node.name)
        return self._encode(self.spec.frame(name), values)

    # ----- decoder ---------------------------------------------------------------------------

    def decode(self, msg: can.Message) -> Frame:
        """Decode a received frame into its typed value.

        Raises
        ------
        UnknownFrameError
            Arbitration id not in the DBC (counted in ``stats.unknown_id``).
        FrameTypeError
            Extended id, remote, error or CAN FD frame (``stats.malformed``).
        FrameLengthError
            DLC or payload length not the DBC's (``stats.malformed``).
        SignalRangeError
            A value outside its DBC range or VAL_ table, or an ESTOP whose ``source_node`` is
            not the node its id belongs to (``stats.out_of_range``).
        """
        try:
            frame = self._decode(msg)
        except UnknownFrameError:
            self.stats.unknown_id += 1
            raise
        except SignalRangeError:
            self.stats.out_of_range += 1
            raise
        except FrameError:
            self.stats.malformed += 1
            raise
        self.stats.frames_ok += 1
        return frame

    def _decode(self, msg: can.Message) -> Frame:
        frame_id = msg.arbitration_id
        spec = self.spec.by_id.get(frame_id)
        label = spec.label if spec is not None else f"0x{frame_id:03X}"
        if msg.is_error_frame:
            raise FrameTypeError(label, "error frame (bus error report), not a data frame")
        if msg.is_extended_id:
            raise FrameTypeError(
                f"0x{frame_id:08X}", "extended 29-bit id; the protocol uses 11-bit ids only"
            )
        if msg.is_remote_frame:
            raise FrameTypeError(label, "remote frame; the protocol uses data frames only")
        if msg.is_fd:
            raise FrameTypeError(label, "CAN FD frame; the protocol is classic CAN")
        if spec is None:
            raise UnknownFrameError(label, "unknown arbitration id (not in pendulum_hil.dbc)")
        if msg.dlc != spec.length or len(msg.data) != spec.length:
            raise FrameLengthError(
                label, f"DLC {msg.dlc} with {len(msg.data)} data bytes, expected {spec.length}"
            )
        raw = spec.message.decode(bytes(msg.data), decode_choices=False, scaling=False)
        phys: dict[str, float] = {}
        for name, sig in spec.signals.items():
            value = int(raw[name])
            if sig.choices is not None and value not in sig.choices:
                raise SignalRangeError(label, f"{name} = {value} is not in its VAL_ table")
            if not sig.raw_min <= value <= sig.raw_max:
                shown = sig.conversion.raw_to_scaled(value, False)
                raise SignalRangeError(
                    label,
                    f"{name} = {shown:g} {sig.unit} outside [{sig.minimum:g}, {sig.maximum:g}]",
                )
            phys[name] = sig.conversion.raw_to_scaled(value, False)
        return self._typed(spec, phys)

    def _typed(self, spec: FrameSpec, v: Mapping[str, float]) -> Frame:
        if spec.kind == "command":
            binding = COMMAND_BINDING[spec.name]
            return CommandFrame(
                name=spec.name,
                seq=int(v["seq"]),
                enable=bool(int(v["flags"]) & FLAG_ENABLE),
                u_index=self.spec.command_index[spec.name],
                values=tuple(float(v[signal]) for signal, _ in binding),
            )
        if spec.kind == "feedback":
            part, index = feedback_slot(spec.name)
            return FeedbackFrame(
                name=spec.name,
                sender=Node[spec.senders[0]],
                part=part,
                index=index,
                position=float(v["position"]),
                velocity=float(v["velocity"]),
                effort=float(v[EFFORT_SIGNAL[part]]),
                seq=int(v["seq"]),
            )
        if spec.kind == "heartbeat":
            return HeartbeatFrame(
                node=Node[spec.senders[0]],
                state=NodeState(int(v["state"])),
                counter=int(v["counter"]),
                error=NodeError(int(v["error_code"])),
            )
        source = Node(int(v["source_node"]))
        if source.name != ESTOP_FRAMES[spec.name]:
            raise SignalRangeError(
                spec.label, f"source_node = {source.name} on the ESTOP id of {spec.senders[0]}"
            )
        return EstopFrame(
            source_node=source,
            action=EstopAction(int(v["action"])),
            reason=EstopReason(int(v["reason"])),
            counter=int(v["counter"]),
        )

    # ----- internals -------------------------------------------------------------------------

    def _arm_frames(
        self, qr: ArrayLike, qr_dot: ArrayLike, qr_tau: ArrayLike, seq: int, clamped: list[str]
    ) -> list[can.Message]:
        n = self.spec.part_size("arm")
        q, qd = _vector(qr, n, "qr"), _vector(qr_dot, n, "qr_dot")
        tau = _vector(qr_tau, n, "qr_tau")
        return [
            self._encode_state(
                self.spec.feedback_frame("arm", j), q[j], qd[j], tau[j], seq, clamped
            )
            for j in range(n)
        ]

    def _encode_state(
        self,
        spec: FrameSpec,
        position: float,
        velocity: float,
        effort: float,
        seq: int,
        clamped: list[str],
    ) -> can.Message:
        part, _ = feedback_slot(spec.name)
        effort_signal = EFFORT_SIGNAL[part]
        values = {
            "position": self._clamp(spec, "position", position, clamped),
            "velocity": self._clamp(spec, "velocity", velocity, clamped),
            effort_signal: self._clamp(spec, effort_signal, effort, clamped),
            "seq": seq,
        }
        return self._encode(spec, values)

    def _clamp(self, spec: FrameSpec, signal: str, value: float, clamped: list[str]) -> float:
        sig = spec.signals[signal]
        x = float(value)
        if not math.isfinite(x):
            raise EncodeError(f"{spec.name}.{signal}: {x!r} is not a finite number")
        if x < sig.minimum or x > sig.maximum:
            clamped.append(f"{spec.name}.{signal}")
            return min(max(x, sig.minimum), sig.maximum)
        return x

    def _record_clamped(self, clamped: Sequence[str]) -> None:
        self.last_clamped = tuple(clamped)
        self.stats.clamped += len(clamped)

    def _encode(self, spec: FrameSpec, values: Mapping[str, float]) -> can.Message:
        # strict=False: every signal is supplied (the signal sets are checked at load) and
        # every value is already clamped or validated; cantools' own check would double the
        # cost of an encode.
        try:
            data = spec.message.encode(dict(values), scaling=True, strict=False)
        except (cantools.database.EncodeError, KeyError) as exc:
            raise EncodeError(f"{spec.label}: {exc}") from None
        return can.Message(
            arbitration_id=spec.frame_id, is_extended_id=False, dlc=spec.length, data=data
        )


def _vector(x: ArrayLike, n: int, name: str) -> FloatArray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise EncodeError(f"{name} must be an array of {n} numbers") from None
    if arr.shape != (n,):
        raise EncodeError(f"{name} must have shape ({n},), got {arr.shape}")
    return arr


def _counter(value: int, name: str) -> int:
    try:
        v = operator.index(value)
    except TypeError:
        raise EncodeError(f"{name} must be an integer in 0..255, got {value!r}") from None
    if not 0 <= v <= 255 or isinstance(value, bool):
        raise EncodeError(f"{name} must be an integer in 0..255, got {value!r}")
    return v


def _enum(enum: Any, value: Any, name: str) -> Any:
    try:
        return enum(value)
    except ValueError:
        raise EncodeError(f"{name} = {value!r} is not a {enum.__name__}") from None
