"""Precompiled per-frame codecs: Python code generated from the DBC layout at start-up.

cantools interprets a frame's layout on every call (dicts, bitstruct formats, choice checks), which
is most of the cost of a frame on the control path. For a frame whose signals are all little-endian
(Intel) integers, as in ``pendulum_hil.dbc``, `compile_frame` writes the frame's decode and encode
functions with the bit positions, widths, scalings and range limits as constants: the payload is one
little-endian integer, each signal a shift and a mask (and a sign fix). The results equal cantools'
``decode(data, decode_choices=False, scaling=...)`` and ``encode(values, scaling=True,
strict=False)`` bit for bit, because the scaling is written with the same arithmetic as the
conversion class cantools picks for the signal (tests/drivers/test_can_fastcodec.py checks every
frame of the DBC against cantools).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from drivers.can.errors import EncodeError, ProtocolDefinitionError

#: Raw limits of one signal: (lowest raw value, highest raw value, VAL_ table raw values or
#: None). A decoded raw value outside them makes `FrameCodec.decode` return None.
Limits = tuple[int, int, frozenset[int] | None]


@dataclass(frozen=True, slots=True)
class FrameCodec:
    """One frame's compiled codec.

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
        the limits the codec was compiled with (range or VAL_ table).
    pack
        ``pack(*values) -> bytes``: the payload for physical values given in `signals` order,
        scaled and rounded as cantools does; `EncodeError` for a raw value that does not fit
        its bits. Values must be finite (``round`` refuses NaN and infinities).
    encode
        ``encode(values) -> bytes``: `pack` with the values by signal name (every signal
        given).
    decode_lines
        The generated lines of `decode` before its ``return`` (unpacking into ``v0, v1, ...``
        and the limit checks): what `compile_decoder` builds on.
    scaled
        Per signal, the generated expression of its physical value (in ``v0, v1, ...``).
    integral
        Per signal, whether that expression yields an int (identity or integer scaling).
    namespace
        The constants those lines use.
    """

    name: str
    frame_id: int
    length: int
    signals: tuple[str, ...]
    decode_raw: Callable[[bytes | bytearray], tuple[int, ...]]
    decode: Callable[[bytes | bytearray], tuple[float, ...] | None]
    pack: Callable[..., bytes]
    encode: Callable[[Mapping[str, float]], bytes]
    decode_lines: tuple[str, ...] = ()
    scaled: tuple[str, ...] = ()
    integral: tuple[bool, ...] = ()
    namespace: Mapping[str, Any] = field(default_factory=dict)


def _scaling(sig: Any, k: int, consts: dict[str, Any]) -> tuple[str, str]:
    """(raw -> physical, physical -> raw) expressions of signal ``k``, as cantools computes them.

    cantools' conversion factory: scale 1 and offset 0 is the identity (raw returned as is,
    ``round`` on encode); integer scale and offset is `LinearIntegerConversion` (integer
    arithmetic, its own rounding, called as is); anything else `LinearConversion`
    (``raw * scale + offset``, ``round((x - offset) / scale)``).
    """
    scale, offset = sig.scale, sig.offset
    if scale == 1 and offset == 0:
        return f"v{k}", f"round(x{k})"
    if float(scale).is_integer() and float(offset).is_integer():
        consts[f"c{k}"] = sig.conversion.numeric_scaled_to_raw
        return f"v{k} * {int(scale)} + {int(offset)}", f"c{k}(x{k})"
    return f"v{k} * {scale!r} + {offset!r}", f"round((x{k} - {offset!r}) / {scale!r})"


def compile_frame(message: Any, limits: Mapping[str, Limits] | None = None) -> FrameCodec:
    """Generate the codec of one cantools message (little-endian integer signals only).

    Parameters
    ----------
    message
        A cantools message.
    limits
        Raw limits by signal name, checked by `FrameCodec.decode`; a signal left out is
        checked against nothing (every value its bits can hold is accepted).

    Raises
    ------
    ProtocolDefinitionError
        For a big-endian, floating-point or multiplexed signal, or one outside the payload.
    """
    name, length = str(message.name), int(message.length)
    limits = limits or {}
    consts: dict[str, Any] = {"_from": int.from_bytes, "EncodeError": EncodeError}
    unpack: list[str] = ["    n = _from(data, 'little')"]
    checks: list[str] = []
    scaled: list[str] = []
    pack = []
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
        unpack.append(f"    v{k} = (n >> {start}) & {mask:#x}")
        if sig.is_signed:
            unpack.append(f"    if v{k} & {1 << (width - 1):#x}: v{k} -= {1 << width:#x}")
        if sig.name in limits:
            raw_min, raw_max, choices = limits[sig.name]
            if choices is not None:
                consts[f"ch{k}"] = frozenset(choices)
                checks.append(f"v{k} not in ch{k}")
            if (raw_min, raw_max) != (lo, hi):
                checks.append(f"not {int(raw_min)} <= v{k} <= {int(raw_max)}")
        to_phys, to_raw = _scaling(sig, k, consts)
        scaled.append(to_phys)
        pack.append(f"    r{k} = {to_raw}")
        pack.append(f"    if not {lo} <= r{k} <= {hi}:")
        pack.append(f"        raise EncodeError('{where}: raw ' + str(r{k}) + ' does not fit')")
        packed.append(f"((r{k} & {mask:#x}) << {start})")
        names.append(sig.name)
    args = "".join(f"x{k}, " for k in range(len(names)))
    decode_lines = [
        *unpack,
        *([f"    if {' or '.join(checks)}:", "        return None"] if checks else []),
    ]
    text = [
        "def decode_raw(data):",
        *unpack,
        f"    return ({''.join(f'v{k}, ' for k in range(len(names)))})",
        "",
        "def decode(data):",
        *decode_lines,
        f"    return ({''.join(f'{s}, ' for s in scaled)})",
        "",
        f"def pack({args}):",
        *pack,
        f"    return ({' | '.join(packed) or '0'}).to_bytes({length}, 'little')",
        "",
        "def encode(values):",
        f"    return pack({''.join(f'values[{s!r}], ' for s in names)})",
        "",
    ]
    namespace = dict(consts)
    code = compile("\n".join(text), f"<codec {name}>", "exec")
    exec(code, consts)  # the generated text uses only the layout's integers and names
    return FrameCodec(
        name=name,
        frame_id=int(message.frame_id),
        length=length,
        signals=tuple(names),
        decode_raw=consts["decode_raw"],
        decode=consts["decode"],
        pack=consts["pack"],
        encode=consts["encode"],
        decode_lines=tuple(decode_lines),
        scaled=tuple(scaled),
        integral=tuple(
            float(sig.scale).is_integer() and float(sig.offset).is_integer()
            for sig in message.signals
        ),
        namespace=namespace,
    )


def compile_decoder(
    codec: FrameCodec, build: str, names: Mapping[str, Any] | None = None
) -> Callable[[bytes | bytearray], Any]:
    """A decoder of `codec`'s payload that returns ``build`` evaluated on its signals.

    The generated function unpacks and checks the payload as `FrameCodec.decode` does (None
    when a raw value lies outside its limits), then returns the expression ``build`` in which
    ``{signal}`` stands for that signal's physical value: one call per frame from payload to
    typed value, with no tuple in between.

    Parameters
    ----------
    codec
        The frame's compiled codec.
    build
        A Python expression with placeholders for the physical values: ``{signal}`` as
        computed, ``{f_signal}`` as a float (``float(...)`` only where the scaling yields an
        int) and ``{i_signal}`` as an int (``int(...)`` only where it yields a float); e.g.
        ``"Frame(NAME, {f_position}, {i_seq})"``. It may itself yield None.
    names
        The globals ``build`` refers to (``Frame``, ``NAME``, ...).

    Returns
    -------
    callable
        ``decoder(data) -> object | None`` for payloads of ``codec.length`` bytes.

    Raises
    ------
    ProtocolDefinitionError
        When ``build`` names a signal the frame does not have.
    """
    fields: dict[str, str] = {}
    for signal, e, is_int in zip(codec.signals, codec.scaled, codec.integral, strict=True):
        fields[signal] = f"({e})"
        fields[f"f_{signal}"] = f"float({e})" if is_int else f"({e})"
        fields[f"i_{signal}"] = f"({e})" if is_int else f"int({e})"
    try:
        expr = build.format(**fields)
    except KeyError as exc:
        raise ProtocolDefinitionError(f"{codec.name}: no signal {exc} to build from") from None
    scope = dict(codec.namespace)
    scope.update(names or {})
    text = ["def decoder(data):", *codec.decode_lines, f"    return {expr}", ""]
    exec(compile("\n".join(text), f"<decoder {codec.name}>", "exec"), scope)
    decoder: Callable[[bytes | bytearray], Any] = scope["decoder"]
    return decoder


def compile_database(
    database: Any, limits: Mapping[str, Mapping[str, Limits]] | None = None
) -> dict[int, FrameCodec]:
    """Every frame of a cantools database compiled, by arbitration id.

    ``limits`` holds each frame's raw limits by frame name (see `compile_frame`).
    """
    limits = limits or {}
    return {int(m.frame_id): compile_frame(m, limits.get(str(m.name))) for m in database.messages}
