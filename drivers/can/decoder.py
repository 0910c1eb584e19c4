"""The protocol's decoder: a received (arbitration id, payload) to its typed frame, or why not.

The decoder rejects any frame that is not exactly as the DBC says, with one
:class:`~drivers.can.errors.FrameError` subclass per kind of problem, and counts each outcome.
Frames that are no classic standard-id data frame are refused at the bus edge
(:func:`drivers.can.message.decode_message`), before they reach it.
"""

from __future__ import annotations

from drivers.can import codec
from drivers.can.errors import FrameError, FrameLengthError, SignalRangeError, UnknownFrameError
from drivers.can.frames import Frame, Node
from drivers.can.layout import ProtocolLayout


class CanDecoder(ProtocolLayout):
    """Decoder of every frame of the protocol, given as (standard id, payload).

    Parameters
    ----------
    dbc_path, stats
        As :class:`~drivers.can.layout.ProtocolLayout`.
    """

    def decode(self, arbitration_id: int, data: bytes | bytearray) -> Frame:
        """Decode a classic data frame with a standard (11-bit) id, given by id and payload.

        Parameters
        ----------
        arbitration_id
            The 11-bit id.
        data
            The payload, 0 to 8 bytes (its length is the DLC).

        Returns
        -------
        Frame
            The typed value of the frame (counted in ``stats.frames_ok``).

        Raises
        ------
        UnknownFrameError
            Arbitration id not in the DBC (counted in ``stats.unknown_id``).
        FrameLengthError
            Payload length not the DBC's (``stats.malformed``).
        SignalRangeError
            A value outside its DBC range or VAL_ table, or an ESTOP whose ``source_node`` is
            not the node its id belongs to (``stats.out_of_range``).
        """
        plan = codec.FRAMES.get(arbitration_id)
        if plan is not None and len(data) == plan[0]:
            frame = plan[1](data)
            if frame is not None:
                self.stats.frames_ok += 1
                return frame
        return self._decode_slow(arbitration_id, bytes(data))

    def _decode_slow(self, frame_id: int, data: bytes) -> Frame:
        """Count and raise why the frame failed the fast path."""
        try:
            self._reject(frame_id, data)
        except UnknownFrameError:
            self.stats.unknown_id += 1
            raise
        except SignalRangeError:
            self.stats.out_of_range += 1
            raise
        except FrameError:
            self.stats.malformed += 1
            raise
        raise AssertionError(
            f"0x{frame_id:03X} {data.hex()} failed the fast checks but none of the slow ones"
        )

    def _reject(self, frame_id: int, data: bytes) -> None:
        """Raise the `FrameError` that says why the frame does not decode."""
        spec = self.spec.by_id.get(frame_id)
        label = self.frame_label(frame_id)
        if spec is None:
            raise UnknownFrameError(label, "unknown arbitration id (not in pendulum_hil.dbc)")
        if len(data) != spec.length:
            raise FrameLengthError(
                label, f"DLC {len(data)} with {len(data)} data bytes, expected {spec.length}"
            )
        frame_codec = codec.CODECS[frame_id]
        raw = frame_codec.decode_raw(data)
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
