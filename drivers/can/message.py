"""The bus edge of the codec: ``can.Message`` to and from (arbitration id, payload) frames.

Inside the codec a frame is its standard id and its payload; python-can's messages are made
and read only here, where frames are sent and received.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Protocol, TypeVar

import can

from drivers.can.errors import FrameError, FrameLengthError, FrameTypeError
from drivers.can.stats import LinkStats

F = TypeVar("F")
F_co = TypeVar("F_co", covariant=True)


class FrameDecoder(Protocol[F_co]):
    """What received frames are decoded with (a :class:`~drivers.can.protocol.CanProtocol`
    is one)."""

    @property
    def stats(self) -> LinkStats:
        """The counters a refused message is counted in (``malformed``)."""
        ...

    def decode(self, arbitration_id: int, data: bytes | bytearray) -> F_co:
        """Decode a standard (11-bit) data frame given by id and payload (its length the DLC);
        raise a :class:`~drivers.can.errors.FrameError` for one that does not decode."""
        ...

    def frame_label(self, frame_id: int) -> str:
        """How errors name the frame with id ``frame_id``."""
        ...


def to_message(frame: tuple[int, bytes]) -> can.Message:
    """The classic data frame with a standard id of an (id, payload) pair."""
    frame_id, data = frame
    return can.Message(arbitration_id=frame_id, is_extended_id=False, dlc=len(data), data=data)


def to_messages(frames: Iterable[tuple[int, bytes]]) -> list[can.Message]:
    """:func:`to_message` of each (id, payload) pair, in order."""
    return [to_message(f) for f in frames]


def decode_message(decoder: FrameDecoder[F], msg: can.Message) -> F:
    """Decode a received message: its (id, payload) by ``decoder``, or refuse it.

    Parameters
    ----------
    decoder
        Decodes the frame and counts the outcome in its ``stats``.
    msg
        A received frame.

    Returns
    -------
    The decoded frame.

    Raises
    ------
    FrameTypeError
        An error, extended-id, remote or CAN FD frame: the protocol uses none (counted in
        ``decoder.stats.malformed``).
    FrameLengthError
        A DLC that is not the payload's length (``decoder.stats.malformed``).
    FrameError
        As ``decoder.decode``.
    """
    if (
        msg.is_extended_id
        or msg.is_error_frame
        or msg.is_remote_frame
        or msg.is_fd
        or msg.dlc != len(msg.data)
    ):
        decoder.stats.malformed += 1
        raise _refusal(msg, decoder.frame_label(msg.arbitration_id))
    return decoder.decode(msg.arbitration_id, msg.data)


def _refusal(msg: can.Message, label: str) -> FrameError:
    """Why ``msg`` (named ``label``) is no frame of the protocol, which uses classic data
    frames with 11-bit ids only."""
    if msg.is_error_frame:
        return FrameTypeError(label, "error frame (bus error report), not a data frame")
    if msg.is_extended_id:
        return FrameTypeError(
            f"0x{msg.arbitration_id:08X}", "extended 29-bit id; the protocol uses 11-bit ids only"
        )
    if msg.is_remote_frame:
        return FrameTypeError(label, "remote frame; the protocol uses data frames only")
    if msg.is_fd:
        return FrameTypeError(label, "CAN FD frame; the protocol is classic CAN")
    return FrameLengthError(label, f"DLC {msg.dlc} with {len(msg.data)} data bytes")
