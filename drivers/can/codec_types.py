"""What the generated CAN codec (:mod:`drivers.can.codec`) is made of, written by hand."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from drivers.can.errors import EncodeError


@dataclass(frozen=True, slots=True)
class FrameCodec:
    """One frame's generated codec.

    Attributes
    ----------
    name, frame_id, length
        DBC name, id and DLC [bytes].
    signals
        Signal names, in the order of every tuple below (the DBC's order).
    decode_raw
        ``decode_raw(data) -> tuple[int, ...]``: the raw (unscaled, signed where the DBC says
        so) value of every signal of `length` payload bytes.
    decode
        ``decode(data) -> tuple[int | float, ...] | None``: the physical value of every
        signal (cantools' ``scaling=True`` arithmetic), or None when a raw value lies outside
        the DBC's range or VAL_ table.
    pack
        ``pack(*values) -> bytes``: the payload for physical values given in `signals` order,
        scaled and rounded as cantools does; `EncodeError` for a raw value that does not fit
        its bits. Values must be finite (``round`` refuses NaN and infinities).
    encode
        ``encode(values) -> bytes``: `pack` with the values by signal name (every signal
        given).
    """

    name: str
    frame_id: int
    length: int
    signals: tuple[str, ...]
    decode_raw: Callable[[bytes | bytearray], tuple[int, ...]]
    decode: Callable[[bytes | bytearray], tuple[float, ...] | None]
    pack: Callable[..., bytes]
    encode: Callable[[Mapping[str, float]], bytes]


def clamp(value: float, lo: float, hi: float, label: str, clamped: list[str]) -> float:
    """``value`` clamped to [lo, hi] and ``label`` appended to ``clamped``.

    The encoders call it only for a value outside [lo, hi] (or NaN).

    Raises
    ------
    EncodeError
        When ``value`` is not finite.
    """
    x = float(value)
    if not math.isfinite(x):
        raise EncodeError(f"{label}: {x!r} is not a finite number")
    clamped.append(label)
    return min(max(x, lo), hi)
