"""The CAN codec: model vectors <-> python-can messages, laid out by the DBC only.

Encoders clamp physical values to the DBC's ranges and count it; the decoder rejects any frame
that is not exactly as the DBC says, with one :class:`~drivers.can.errors.FrameError` subclass
per kind of problem. The layout itself is read from the DBC by :mod:`drivers.can.dbc` (with
cantools); every payload is packed and unpacked by :mod:`drivers.can.codec`, generated from the
same DBC by ``python -m drivers.can.codegen`` and equal to cantools bit for bit
(tests/drivers/test_can_codec_reference.py, tests/drivers/test_can_codec.py).
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.can import codec
from drivers.can.dbc import DBC_PATH, ESTOP_FRAMES, FrameSpec, dbc_sha256, load_spec
from drivers.can.errors import (
    EncodeError,
    FrameError,
    FrameLengthError,
    FrameTypeError,
    ProtocolDefinitionError,
    SignalRangeError,
    UnknownFrameError,
)
from drivers.can.frames import (
    ERROR_BITS,
    FLAG_ENABLE,
    EstopAction,
    EstopReason,
    Frame,
    Node,
    NodeState,
)
from drivers.can.stats import LinkStats

FloatArray = NDArray[np.float64]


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
        When the DBC and the binding to the model's vectors disagree, or :mod:`drivers.can.codec`
        was generated from another DBC.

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
        if dbc_sha256(dbc_path) != codec.DBC_SHA256:
            raise ProtocolDefinitionError(
                f"drivers/can/codec.py was generated from another DBC than {dbc_path}: "
                "run python -m drivers.can.codegen"
            )
        self.stats = stats if stats is not None else LinkStats()
        #: Names (``FRAME.signal``) of the values clamped by the latest encode call.
        self.last_clamped: tuple[str, ...] = ()
        #: u (10,) as put on the wire by the newest `encode_commands` call (clamped; zeros
        #: when disabled), or None before the first: what the drives were told to apply.
        self.last_command: FloatArray | None = None
        self._nu = sum(len(i) for i in self.spec.command_index.values())
        self._n_mass, self._n_arm = self.spec.part_size("mass"), self.spec.part_size("arm")

    # ----- the protocol's shape, from the DBC -------------------------------------------------

    @property
    def nu(self) -> int:
        """Length of the command vector u."""
        return self._nu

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
        """Encode one control period's command frames as ``can.Message`` objects.

        The frames of :meth:`encode_commands_data` (its parameters, clamping and errors), in
        id order (0x101..0x106).
        """
        return [_message(i, len(d), d) for i, d in self.encode_commands_data(u, seq, enable)]

    def encode_commands_data(
        self, u: ArrayLike, seq: int, enable: bool = True
    ) -> list[tuple[int, bytes]]:
        """Encode one control period's command frames as (id, payload) pairs.

        For :meth:`CanEndpoint.send_data <drivers.can.bus.CanEndpoint.send_data>`: the same
        bytes and counters as :meth:`encode_commands`, without a ``can.Message`` per frame.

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
        list of (int, bytes)
            The six frames' standard ids and payloads, in id order (0x101..0x106).

        Raises
        ------
        EncodeError
            When ``u`` has the wrong shape or a value that is not finite, or ``seq`` is not
            in 0..255. Values outside the DBC range are clamped and counted, not raised.
        """
        vec = _vector(u, self.nu, "u")
        seq = _counter(seq, "seq")
        clamped: list[str] = []
        x: list[float] = vec.tolist() if enable else [0.0] * self.nu
        x += (seq, FLAG_ENABLE if enable else 0)
        out = codec.commands(x, clamped)  # clamps x[:nu] in place, in frame order
        self._record_clamped(clamped)
        self.last_command = np.array(x[: self.nu])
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
        encode = codec.STATES[self.spec.feedback_frame("mass", axis).frame_id]
        clamped: list[str] = []
        frame_id, data = encode(
            float(position), float(velocity), float(force), _counter(seq, "seq"), clamped
        )
        self._record_clamped(clamped)
        return _message(frame_id, len(data), data)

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
        return [_message(i, len(d), d) for i, d in out]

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
        """Encode the nine feedback frames of one sample as ``can.Message`` objects.

        The frames of :meth:`encode_feedback_data` (its parameters), all with the same
        ``seq``: MASS_X_STATE, MASS_Y_STATE, ARM_J1_STATE..ARM_J7_STATE, in id order.
        """
        data = self.encode_feedback_data(qm, qm_dot, qm_force, qr, qr_dot, qr_tau, seq)
        return [_message(i, len(d), d) for i, d in data]

    def encode_feedback_data(
        self,
        qm: ArrayLike,
        qm_dot: ArrayLike,
        qm_force: ArrayLike,
        qr: ArrayLike,
        qr_dot: ArrayLike,
        qr_tau: ArrayLike,
        seq: int,
    ) -> list[tuple[int, bytes]]:
        """Encode the nine feedback frames of one sample as (id, payload) pairs.

        For :meth:`CanEndpoint.send_data <drivers.can.bus.CanEndpoint.send_data>`: the same
        bytes and counters as :meth:`encode_feedback`, without a ``can.Message`` per frame.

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
        list of (int, bytes)
            The standard ids and payloads of MASS_X_STATE, MASS_Y_STATE,
            ARM_J1_STATE..ARM_J7_STATE, in id order.
        """
        seq = _counter(seq, "seq")
        clamped: list[str] = []
        n = self._n_mass
        out = self._part_frames(codec.mass_states, n, qm, qm_dot, qm_force, "qm", seq, clamped)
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
        if code & ~ERROR_BITS or code < 0:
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
        node = _enum(Node, source_node, "source_node")
        values = {
            "source_node": int(node),
            "action": int(_enum(EstopAction, action, "action")),
            "reason": int(_enum(EstopReason, reason, "reason")),
            "counter": _counter(counter, "counter"),
        }
        name = next(n for n, sender in ESTOP_FRAMES.items() if sender == node.name)
        return self._encode(self.spec.frame(name), values)

    # ----- decoder ---------------------------------------------------------------------------

    def decode(self, msg: can.Message) -> Frame:
        """Decode a received frame into its typed value.

        The bus edge of :meth:`decode_data`: a frame the protocol never uses (extended id,
        error, remote, CAN FD, or a DLC that is not its payload's length) is refused here, any
        other is :meth:`decode_data` of its id and payload.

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
        if (
            msg.is_extended_id
            or msg.is_error_frame
            or msg.is_remote_frame
            or msg.is_fd
            or msg.dlc != len(msg.data)
        ):
            return self._decode_slow(msg)
        return self.decode_data(msg.arbitration_id, msg.data)

    def decode_data(self, arbitration_id: int, data: bytes | bytearray) -> Frame:
        """Decode a classic data frame with a standard (11-bit) id, given by id and payload.

        The same as :meth:`decode` of ``can.Message(arbitration_id=arbitration_id,
        is_extended_id=False, dlc=len(data), data=data)`` (same frame, same counters, same
        errors), without building the message: for receive paths that have the id and the
        payload at hand (the bench bus's records, `CanEndpoint.poll_frames
        <drivers.can.bus.CanEndpoint.poll_frames>`).

        Parameters
        ----------
        arbitration_id
            The 11-bit id.
        data
            The payload, 0 to 8 bytes (its length is the DLC).

        Raises
        ------
        FrameError
            As :meth:`decode`.
        """
        plan = codec.FRAMES.get(arbitration_id)
        if plan is not None and len(data) == plan[0]:
            frame = plan[1](data)
            if frame is not None:
                self.stats.frames_ok += 1
                return frame
        return self._decode_slow(_message(arbitration_id, len(data), bytes(data)))

    def _decode_slow(self, msg: can.Message) -> Frame:
        """Count and raise why `msg` failed the fast path."""
        try:
            self._reject(msg)
        except UnknownFrameError:
            self.stats.unknown_id += 1
            raise
        except SignalRangeError:
            self.stats.out_of_range += 1
            raise
        except FrameError:
            self.stats.malformed += 1
            raise
        raise AssertionError(f"{msg!r} failed the fast checks but none of the slow ones")

    def _reject(self, msg: can.Message) -> None:
        """Raise the `FrameError` that says why `msg` does not decode."""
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
        frame_codec = codec.CODECS[frame_id]
        raw = frame_codec.decode_raw(msg.data)
        for name, value in zip(frame_codec.signals, raw, strict=True):
            sig = spec.signals[name]
            if sig.choices is not None and value not in sig.choices:
                raise SignalRangeError(label, f"{name} = {value} is not in its VAL_ table")
            if not sig.raw_min <= value <= sig.raw_max:
                shown = sig.conversion.raw_to_scaled(value, False)
                raise SignalRangeError(
                    label,
                    f"{name} = {shown:g} {sig.unit} outside [{sig.minimum:g}, {sig.maximum:g}]",
                )
        if spec.kind == "estop":
            source = Node(raw[frame_codec.signals.index("source_node")])
            raise SignalRangeError(
                spec.label, f"source_node = {source.name} on the ESTOP id of {spec.senders[0]}"
            )

    # ----- internals -------------------------------------------------------------------------

    def _arm_frames(
        self, qr: ArrayLike, qr_dot: ArrayLike, qr_tau: ArrayLike, seq: int, clamped: list[str]
    ) -> list[tuple[int, bytes]]:
        n = self._n_arm
        return self._part_frames(codec.arm_states, n, qr, qr_dot, qr_tau, "qr", seq, clamped)

    @staticmethod
    def _part_frames(
        encode: _PartEncoder,
        n: int,
        q: ArrayLike,
        q_dot: ArrayLike,
        effort: ArrayLike,
        name: str,
        seq: int,
        clamped: list[str],
    ) -> list[tuple[int, bytes]]:
        tau_name = f"{name}_force" if name == "qm" else f"{name}_tau"
        p = _vector(q, n, name).tolist()
        v = _vector(q_dot, n, f"{name}_dot").tolist()
        e = _vector(effort, n, tau_name).tolist()
        return encode(p, v, e, seq, clamped)

    def _record_clamped(self, clamped: Sequence[str]) -> None:
        self.last_clamped = tuple(clamped)
        self.stats.clamped += len(clamped)

    def _encode(self, spec: FrameSpec, values: Mapping[str, float]) -> can.Message:
        # every signal is supplied (the signal sets are checked at load) and every value is
        # already clamped or validated
        try:
            data = codec.CODECS[spec.frame_id].encode(values)
        except KeyError as exc:
            raise EncodeError(f"{spec.label}: no value for signal {exc}") from None
        return _message(spec.frame_id, spec.length, data)


#: ``encode(p, v, e, seq, clamped) -> [(id, payload), ...]``: one node part's state frames.
_PartEncoder = Callable[
    [Sequence[float], Sequence[float], Sequence[float], int, list[str]], list[tuple[int, bytes]]
]


_new_message = object.__new__


def _message(frame_id: int, length: int, data: bytes) -> can.Message:
    """``can.Message(arbitration_id=frame_id, is_extended_id=False, dlc=length, data=data)``.

    Built slot by slot, which is half the cost of python-can's keyword constructor; every slot
    gets the constructor's value (tests/drivers/test_can_protocol.py compares them all).
    """
    msg: can.Message = _new_message(can.Message)
    msg.timestamp = 0.0
    msg.arbitration_id = frame_id
    msg.is_extended_id = False
    msg.is_remote_frame = False
    msg.is_error_frame = False
    msg.channel = None
    msg.is_fd = False
    msg.is_rx = True
    msg.bitrate_switch = False
    msg.error_state_indicator = False
    msg.data = bytearray(data)
    msg.dlc = length
    return msg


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
