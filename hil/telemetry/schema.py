"""The telemetry codec: the messages of `hil.telemetry.messages` to and from bytes.

MessagePack on the wire (`encode`, `decode`, `decode_any`), JSON in MCAP recordings
(`to_json`, `from_json`; JSON has no NaN, so non-finite numbers are ``null`` there and read back
as NaN). Decoding validates against the struct's types and constraints (msgspec does it in C);
every refusal is one `SchemaError` line that names the field as ``schema.field``.
"""

from __future__ import annotations

import math
import re
from functools import cache
from typing import Any, TypeVar

import msgspec

from hil.telemetry.errors import SchemaError
from hil.telemetry.messages import (
    CONFIG,
    LIFECYCLE,
    MESSAGES,
    SCHEMA_VERSION,
    STATE,
    STATUS,
    TIMING,
    AnyMessage,
    Message,
)

__all__ = [
    "CONFIG",
    "LIFECYCLE",
    "MAX_PAYLOAD_BYTES",
    "SCHEMA_VERSION",
    "STATE",
    "STATUS",
    "TIMING",
    "decode",
    "decode_any",
    "encode",
    "from_json",
    "to_json",
]

#: Largest payload the decoder accepts [bytes] (a status with a big ``detail`` map included).
MAX_PAYLOAD_BYTES = 1 << 20

M = TypeVar("M", bound=Message)
Buffer = bytes | bytearray | memoryview


def _plain(obj: Any) -> Any:
    """What msgpack does not know, in a free-form map: numpy values as lists/numbers, else str."""
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    return str(obj)


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_plain)
_JSON_ENCODER = msgspec.json.Encoder(enc_hook=_plain)
_ANY = msgspec.msgpack.Decoder(AnyMessage)
_JSON_ANY = msgspec.json.Decoder()


class _Head(msgspec.Struct):
    """The two entries that name a payload, read without the rest (to explain a refusal)."""

    schema: Any = None
    version: Any = msgspec.UNSET


_HEAD = msgspec.msgpack.Decoder(_Head)


@cache
def _decoder(cls: type[M]) -> msgspec.msgpack.Decoder[M]:
    return msgspec.msgpack.Decoder(cls)


def encode(msg: Message) -> bytes:
    """The MessagePack payload of `msg` (a map; ``schema`` first, then ``version``).

    Not validated here (the structs are built from typed data); `decode` validates.
    """
    return _ENCODER.encode(msg)


def decode(data: Buffer, expected: type[M]) -> M:
    """Decode and validate one payload of a known kind.

    Parameters
    ----------
    data
        The MessagePack bytes.
    expected
        The message type it must be, e.g. `hil.telemetry.messages.Status`.

    Raises
    ------
    SchemaError
        Not MessagePack, not a map, another schema or version, or a field that does not match
        (the message names it as ``schema.field``).
    """
    _check_size(data)
    try:
        msg: M = _decoder(expected).decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise _explain(exc, data, expected) from None
    _check_version(msg)
    return msg


def decode_any(data: Buffer) -> Message:
    """Decode and validate one payload of any known schema (as `decode`)."""
    _check_size(data)
    try:
        msg: Message = _ANY.decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise _explain(exc, data, None) from None
    _check_version(msg)
    return msg


def _check_size(data: Buffer) -> None:
    if len(data) > MAX_PAYLOAD_BYTES:
        raise SchemaError(f"payload of {len(data)} bytes is larger than {MAX_PAYLOAD_BYTES}")


def _check_version(msg: Message) -> None:
    if msg.version != SCHEMA_VERSION:
        raise SchemaError(
            f"{msg.schema} version {msg.version!r}: this decoder reads version {SCHEMA_VERSION}"
        )


_AT = re.compile(r"^(?P<what>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_MISSING = re.compile(r"^Object missing required field `(?P<field>[^`]+)`$")


def _explain(
    exc: msgspec.ValidationError | msgspec.DecodeError, data: Buffer, expected: type[Message] | None
) -> SchemaError:
    """One line for a refused payload, in the order: not a map, its name, its version, a field."""
    if isinstance(exc, msgspec.DecodeError) and not isinstance(exc, msgspec.ValidationError):
        return SchemaError(f"not a MessagePack payload ({exc})")
    try:
        head = _HEAD.decode(data)
    except msgspec.ValidationError:
        return SchemaError(f"payload is not a map ({exc})")
    except msgspec.DecodeError:
        return SchemaError(f"not a MessagePack payload ({exc})")
    name = head.schema
    if not isinstance(name, str):
        return SchemaError("payload has no string 'schema' entry")
    if expected is not None and name != expected.schema_name():
        return SchemaError(f"payload is {name!r}, expected {expected.schema_name()!r}")
    if name not in MESSAGES:
        return SchemaError(f"unknown schema {name!r}")
    if head.version is msgspec.UNSET:
        return SchemaError(f"{name}.version: missing")
    if head.version != SCHEMA_VERSION or isinstance(head.version, bool):
        return SchemaError(
            f"{name} version {head.version!r}: this decoder reads version {SCHEMA_VERSION}"
        )
    return SchemaError(_field_message(name, str(exc)))


def _field_message(name: str, text: str) -> str:
    """``schema.field: what`` from msgspec's ``What - at `$.field` `` (or its missing field)."""
    missing = _MISSING.match(text)
    if missing:
        return f"{name}.{missing['field']}: missing"
    m = _AT.match(text)
    assert m is not None  # the pattern matches any text
    what = m["what"]
    what = what[:1].lower() + what[1:]
    return f"{name}{m['path'] or ''}: {what}"


# ---- JSON (MCAP recordings) --------------------------------------------------------------


def to_json(msg: Message) -> bytes:
    """The JSON form of `msg`: NaN and infinities become ``null``, bytes base64."""
    return _JSON_ENCODER.encode(msg)


def from_json(data: bytes | str, expected: type[M] | None = None) -> Message:
    """Inverse of `to_json`: ``null`` where the schema has a float becomes NaN; validated.

    Raises
    ------
    SchemaError
        Not JSON, not a map with a known ``schema``, or a field that does not match.
    """
    try:
        obj = _JSON_ANY.decode(data)
    except msgspec.DecodeError as exc:
        raise SchemaError(f"not a JSON message ({exc})") from None
    if not isinstance(obj, dict) or not isinstance(obj.get("schema"), str):
        raise SchemaError("JSON message is not a map with a 'schema' entry")
    name = obj["schema"]
    cls = MESSAGES.get(name)
    if cls is None:
        raise SchemaError(f"unknown schema {name!r}")
    if expected is not None and cls is not expected:
        raise SchemaError(f"message is {name!r}, expected {expected.schema_name()!r}")
    scalars, arrays = _float_fields(cls)
    for f in scalars:
        if f in obj and obj[f] is None:
            obj[f] = math.nan
    for f in arrays:
        v = obj.get(f)
        if isinstance(v, list):
            obj[f] = [math.nan if x is None else x for x in v]
    try:
        msg = msgspec.convert(obj, cls)
    except msgspec.ValidationError as exc:
        raise SchemaError(_field_message(name, str(exc))) from None
    _check_version(msg)
    return msg


@cache
def _float_fields(cls: type[Message]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The names of `cls`'s float fields, and of its float-array fields."""
    scalars: list[str] = []
    arrays: list[str] = []
    info = msgspec.inspect.type_info(cls)
    assert isinstance(info, msgspec.inspect.StructType)
    for f in info.fields:
        for t in _alternatives(f.type):
            if isinstance(t, msgspec.inspect.FloatType):
                scalars.append(f.name)
            elif isinstance(t, msgspec.inspect.ListType) and isinstance(
                _bare(t.item_type), msgspec.inspect.FloatType
            ):
                arrays.append(f.name)
    return tuple(scalars), tuple(arrays)


def _bare(t: msgspec.inspect.Type) -> msgspec.inspect.Type:
    """`t` without its `Metadata` wrapper."""
    return t.type if isinstance(t, msgspec.inspect.Metadata) else t


def _alternatives(t: msgspec.inspect.Type) -> tuple[msgspec.inspect.Type, ...]:
    """The members of a union (without metadata), or `t` alone."""
    t = _bare(t)
    if isinstance(t, msgspec.inspect.UnionType):
        return tuple(_bare(x) for x in t.types)
    return (t,)
