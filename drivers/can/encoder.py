"""The protocol's encoders: model vectors and node states to (arbitration id, payload) frames.

Encoders clamp physical values to the DBC's ranges and count it; values that are not finite,
and counters outside 0..255, raise :class:`~drivers.can.errors.EncodeError` instead. Every
payload is packed by :mod:`drivers.can.codec`, generated from the DBC.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.can import codec
from drivers.can.dbc import DBC_PATH, ESTOP_FRAMES, FrameSpec
from drivers.can.errors import EncodeError
from drivers.can.frames import ERROR_BITS, FLAG_ENABLE, EstopAction, EstopReason, Node, NodeState
from drivers.can.layout import ProtocolLayout
from drivers.can.stats import LinkStats

FloatArray = NDArray[np.float64]

#: ``encode(p, v, e, seq, clamped) -> [(id, payload), ...]``: one node part's state frames.
_PartEncoder = Callable[
    [Sequence[float], Sequence[float], Sequence[float], int, list[str]], list[tuple[int, bytes]]
]


class CanEncoder(ProtocolLayout):
    """Encoder of every frame of the protocol, as (standard id, payload) pairs.

    Parameters
    ----------
    dbc_path, stats
        As :class:`~drivers.can.layout.ProtocolLayout`.

    Notes
    -----
    Encoders clamp physical values to the DBC range, add the number of clamped values to
    ``stats.clamped`` and name them in :attr:`last_clamped`; values that are not finite, and
    counters outside 0..255, raise :class:`EncodeError` instead.
    """

    def __init__(self, dbc_path: str | Path = DBC_PATH, stats: LinkStats | None = None) -> None:
        super().__init__(dbc_path, stats)
        #: Names (``FRAME.signal``) of the values clamped by the latest encode call.
        self.last_clamped: tuple[str, ...] = ()
        #: u (10,) as put on the wire by the newest `encode_commands` call (clamped; zeros
        #: when disabled), or None before the first: what the drives were told to apply.
        self.last_command: FloatArray | None = None
        self._n_mass, self._n_arm = self.spec.part_size("mass"), self.spec.part_size("arm")

    def encode_commands(
        self, u: ArrayLike, seq: int, enable: bool = True
    ) -> list[tuple[int, bytes]]:
        """Encode one control period's command frames as (id, payload) pairs.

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
    ) -> tuple[int, bytes]:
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

        Returns
        -------
        (int, bytes)
            The frame's standard id and payload.
        """
        if axis not in (0, 1):
            raise EncodeError(f"mass axis must be 0 (x) or 1 (y), got {axis!r}")
        encode = codec.STATES[self.spec.feedback_frame("mass", axis).frame_id]
        clamped: list[str] = []
        frame = encode(
            float(position), float(velocity), float(force), _counter(seq, "seq"), clamped
        )
        self._record_clamped(clamped)
        return frame

    def encode_arm_state(
        self, qr: ArrayLike, qr_dot: ArrayLike, qr_tau: ArrayLike, seq: int
    ) -> list[tuple[int, bytes]]:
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

        Returns
        -------
        list of (int, bytes)
            ARM_J1_STATE..ARM_J7_STATE's standard ids and payloads, in id order.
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
    ) -> list[tuple[int, bytes]]:
        """Encode the nine feedback frames of one sample as (id, payload) pairs.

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
    ) -> tuple[int, bytes]:
        """Encode ``node``'s heartbeat as its (id, payload).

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
    ) -> tuple[int, bytes]:
        """Encode the ESTOP frame of `source_node`, on its own id (0x000 + node id; 0 for
        CONTROLLER), as its (id, payload).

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

    def _encode(self, spec: FrameSpec, values: Mapping[str, float]) -> tuple[int, bytes]:
        # every signal is supplied (the signal sets are checked at load) and every value is
        # already clamped or validated
        try:
            data = codec.CODECS[spec.frame_id].encode(values)
        except KeyError as exc:
            raise EncodeError(f"{spec.label}: no value for signal {exc}") from None
        return spec.frame_id, data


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
