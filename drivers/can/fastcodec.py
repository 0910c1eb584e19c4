"""Precompiled per-frame codecs: Python code generated from the DBC layout at start-up.

cantools interprets a frame's layout on every call (dicts, bitstruct formats, choice checks):
about 8 us per frame here. For a frame whose signals are all little-endian (Intel) integers,
as in ``pendulum_hil.dbc``, `compile_frame` writes one decode and one encode function with the
bit positions, widths and scalings as constants: the payload is one little-endian integer,
each signal a shift and a mask (and a sign fix). The results equal cantools'
``decode(data, decode_choices=False, scaling=False)`` and ``encode(values, scaling=True,
strict=False)`` (tests/drivers/test_can_fastcodec.py checks every frame of the DBC).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from drivers.can.errors import EncodeError, ProtocolDefinitionError


@dataclass(frozen=True, slots=True)
class FrameCodec:
    """One frame's compiled codec.

    Attributes
    ----------
    name, frame_id, length
        DBC name, id and DLC [bytes].
    signals
        Signal names, in the order of `decode_raw`'s tuple (the DBC's order).
    decode_raw
        ``decode_raw(data) -> tuple[int, ...]``: the raw (unscaled, signed where the DBC says
        so) value of every signal of `length` payload bytes.
    encode
        ``encode(values) -> bytes``: the payload for physical values by signal name (every
        signal given), scaled and rounded as cantools does; `EncodeError` for a raw value that
        does not fit its bits.
    """

    name: str
    frame_id: int
    length: int
    signals: tuple[str, ...]
    decode_raw: Callable[[bytes | bytearray], tuple[int, ...]]
    encode: Callable[[Mapping[str, float]], bytes]


def compile_frame(message: Any) -> FrameCodec:
    """Generate the codec of one cantools message (little-endian integer signals only).

    Raises
    ------
    ProtocolDefinitionError
        For a big-endian, floating-point or multiplexed signal, or one outside the payload.
    """
    name, length = str(message.name), int(message.length)
    consts: dict[str, Any] = {"_from": int.from_bytes, "EncodeError": EncodeError}
    dec = ["def decode_raw(data):", "    n = _from(data, 'little')"]
    enc = ["def encode(values):"]
    packed = []
    names = []
    for k, sig in enumerate(message.signals):
        where = f"{name}.{sig.name}"
        if sig.byte_order != "little_endian" or sig.is_float or sig.is_multiplexer:
            raise ProtocolDefinitionError(f"{where}: only little-endian integer signals compile")
        if message.is_multiplexed() or sig.start + sig.length > 8 * length:
            raise ProtocolDefinitionError(f"{where}: multiplexed or outside the payload")
        start, width, mask = int(sig.start), int(sig.length), (1 << int(sig.length)) - 1
        lo, hi = (-(1 << (width - 1)), (1 << (width - 1)) - 1) if sig.is_signed else (0, mask)
        dec.append(f"    v{k} = (n >> {start}) & {mask:#x}")
        if sig.is_signed:
            dec.append(f"    if v{k} & {1 << (width - 1):#x}: v{k} -= {1 << width:#x}")
        consts[f"c{k}"] = sig.conversion.numeric_scaled_to_raw
        enc.append(f"    r{k} = c{k}(values[{sig.name!r}])")
        enc.append(f"    if not {lo} <= r{k} <= {hi}:")
        enc.append(f"        raise EncodeError('{where}: raw ' + str(r{k}) + ' does not fit')")
        packed.append(f"((r{k} & {mask:#x}) << {start})")
        names.append(sig.name)
    dec.append(f"    return ({''.join(f'v{k}, ' for k in range(len(names)))})")
    enc.append(f"    return ({' | '.join(packed) or '0'}).to_bytes({length}, 'little')")
    code = compile("\n".join(dec) + "\n\n" + "\n".join(enc) + "\n", f"<codec {name}>", "exec")
    exec(code, consts)  # the generated text uses only the layout's integers and names
    return FrameCodec(
        name=name,
        frame_id=int(message.frame_id),
        length=length,
        signals=tuple(names),
        decode_raw=consts["decode_raw"],
        encode=consts["encode"],
    )


def compile_database(database: Any) -> dict[int, FrameCodec]:
    """Every frame of a cantools database compiled, by arbitration id."""
    return {int(m.frame_id): compile_frame(m) for m in database.messages}
