"""msgspec types in words: a field's type, range and unit, and a validation error as one line.

Generic over any msgspec Struct; the config reference (`hil.config.reference`), the config's error
messages (`hil.config`) and the telemetry tables (`hil.telemetry.schema_doc`) all word their
schemas through it, each in its own vocabulary (`Words`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import msgspec
from msgspec import inspect as mi

#: Longest value shown in an error message [characters].
MAX_SHOWN = 80

_PATH_PART = re.compile(r"\.([^.\[]+)|\[(\d+|\.\.\.)\]")


def show(value: Any) -> str:
    """``repr(value)``, cut to `MAX_SHOWN` characters (``...`` marks a cut)."""
    text = repr(value)
    return text if len(text) <= MAX_SHOWN else text[: MAX_SHOWN - 3] + "..."


def unwrap(t: mi.Type) -> tuple[mi.Type, str]:
    """The type under msgspec's `Metadata` wrapper and its description ("" if none).

    An optional type (``T | None``) gives T's description.
    """
    if isinstance(t, mi.Metadata):
        extra = t.extra_json_schema or {}
        inner, doc = unwrap(t.type)
        return inner, str(extra.get("description", doc))
    if isinstance(t, mi.UnionType):
        docs = [unwrap(m)[1] for m in t.types if not isinstance(m, mi.NoneType)]
        return t, docs[0] if len(docs) == 1 else ""
    return t, ""


def _num_text(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def struct_fields(t: mi.Type) -> dict[str, mi.Field]:
    """The fields of a struct type by their TOML name, {} for any other type."""
    t, _ = unwrap(t)
    if isinstance(t, mi.UnionType):
        for member in t.types:
            if isinstance(unwrap(member)[0], mi.StructType):
                return struct_fields(member)
    if isinstance(t, mi.StructType):
        return {f.encode_name: f for f in t.fields}
    return {}


def _item(t: mi.Type, index: int) -> mi.Type:
    t, _ = unwrap(t)
    if isinstance(t, mi.UnionType):
        arrays = [m for m in t.types if not isinstance(unwrap(m)[0], mi.FloatType | mi.IntType)]
        return _item(arrays[0], index) if arrays else t
    if isinstance(t, mi.TupleType):
        return t.item_types[index] if index < len(t.item_types) else t
    if isinstance(t, mi.ListType | mi.VarTupleType):
        return t.item_type
    return t


def parse_path(path: str) -> list[str | int]:
    """``$.a.b[0]`` -> ``["a", "b", 0]`` (msgspec's error paths)."""
    found = _PATH_PART.findall(path.removeprefix("$"))
    return [key or (int(idx) if idx.isdigit() else idx) for key, idx in found]


def dotted(parts: Sequence[str | int]) -> str:
    """``["a", "b", 0]`` -> ``a.b[0]``."""
    text = ""
    for p in parts:
        if isinstance(p, int) or p == "...":
            text += f"[{p}]"
        else:
            text += f".{p}" if text else p
    return text


def type_at(root: type, parts: Sequence[str | int]) -> tuple[mi.Type | None, str]:
    """The schema type at `parts` below struct `root` and its description (None if unknown)."""
    t: mi.Type = mi.type_info(root)
    doc = ""
    for p in parts:
        if isinstance(p, int):
            t = _item(t, p)
            continue
        field = struct_fields(t).get(p)
        if field is None:
            return None, ""
        t, doc = field.type, ""
        _, doc = unwrap(t)
    return t, doc


def value_at(data: Any, parts: Sequence[str | int]) -> Any:
    """The value of `data` at `parts`, or `Ellipsis` where there is none."""
    for p in parts:
        found = (
            isinstance(data, list | tuple) and p < len(data)
            if isinstance(p, int)
            else isinstance(data, Mapping) and p in data
        )
        if not found:
            return ...
        data = data[p]
    return data


def _bounds(t: mi.FloatType | mi.IntType) -> str:
    """``[lo, hi]`` / ``(lo, hi]`` of a numeric type; "" when it has none."""
    n = _num_text
    lo = f"[{n(t.ge)}" if t.ge is not None else (f"({n(t.gt)}" if t.gt is not None else "(-inf")
    hi = f"{n(t.le)}]" if t.le is not None else (f"{n(t.lt)})" if t.lt is not None else "inf)")
    return "" if lo == "(-inf" and hi == "inf)" else f"{lo}, {hi}"


def numeric(t: mi.Type) -> mi.FloatType | mi.IntType | None:
    t, _ = unwrap(t)
    if isinstance(t, mi.UnionType):
        for member in t.types:
            if (found := numeric(member)) is not None:
                return found
        return None
    return t if isinstance(t, mi.FloatType | mi.IntType) else None


_UNIT = re.compile(r"^(?P<doc>.*?)\s*\[(?P<unit>[^\[\]]+)\]\s*$", re.S)


def split_unit(description: str) -> tuple[str, str]:
    """(meaning, unit) of a field description ending in ``[unit]`` (unit "" without one)."""
    m = _UNIT.match(description)
    return (description, "") if m is None else (m["doc"], m["unit"])


def _unit(doc: str) -> str:
    """`` unit`` of a description for a message ("" when it has none or is a ratio, ``[1]``)."""
    unit = split_unit(doc)[1]
    return f" {unit}" if unit and unit != "1" else ""


def range_text(t: mi.Type) -> str:
    """The accepted values of a field in words: its range, choices, length or pattern."""
    t, _ = unwrap(t)
    if isinstance(t, mi.UnionType):
        members = [range_text(m) for m in t.types if not isinstance(m, mi.NoneType)]
        return next((m for m in members if m), "")
    if isinstance(t, mi.FloatType | mi.IntType):
        return _bounds(t)
    if isinstance(t, mi.LiteralType):
        return " | ".join(repr(v) for v in t.values)
    if isinstance(t, mi.StrType):
        parts = []
        if t.min_length:
            parts.append("not empty")
        if t.max_length is not None:
            parts.append(f"at most {t.max_length} characters")
        if t.pattern:
            parts.append(f"matching `{t.pattern}`")
        return ", ".join(parts)
    if isinstance(t, mi.TupleType):
        inner = {range_text(i) for i in t.item_types}
        each = f", each {inner.pop()}" if len(inner) == 1 and "" not in inner else ""
        return f"{len(t.item_types)} entries{each}"
    if isinstance(t, mi.ListType | mi.VarTupleType):
        inner_text = range_text(t.item_type)
        size = f"at most {t.max_length} entries" if t.max_length is not None else "a list"
        return size + (f", each {inner_text}" if inner_text else "")
    return ""


@dataclass(frozen=True)
class Words:
    """The words one kind of document uses for msgspec's types.

    Parameters
    ----------
    names
        The word for each msgspec type class (the first that matches wins).
    by_items
        Name lists and maps by their items (``float[12]``, ``float[]``, ``map[str,int]``) before
        looking in `names`.
    other
        The word for a type `names` lacks; None makes such a type an error.
    """

    names: Mapping[type[mi.Type], str]
    by_items: bool = False
    other: str | None = None


#: TOML's words: what a person writes in a config file.
TOML_WORDS = Words(
    names={
        mi.FloatType: "number",
        mi.IntType: "integer",
        mi.BoolType: "bool",
        mi.StrType: "string",
        mi.LiteralType: "string",
        mi.DictType: "table",
        mi.StructType: "table",
        mi.TupleType: "list",
        mi.ListType: "list",
        mi.VarTupleType: "list",
    },
    other="value",
)

#: The wire's words: the types of a MessagePack payload's fields.
WIRE_WORDS = Words(
    names={
        mi.FloatType: "float",
        mi.IntType: "int",
        mi.StrType: "str",
        mi.BoolType: "bool",
        mi.BytesType: "bytes",
        mi.AnyType: "any",
    },
    by_items=True,
)


def type_name(t: mi.Type, words: Words = TOML_WORDS) -> str:
    """A short name of type `t` in `words`, a union as ``A or B`` (``None`` left out)."""
    t, _ = unwrap(t)
    if isinstance(t, mi.UnionType):
        return " or ".join(type_name(m, words) for m in t.types if not isinstance(m, mi.NoneType))
    if words.by_items and isinstance(t, mi.ListType):
        n = t.min_length if t.min_length is not None and t.min_length == t.max_length else None
        return f"{type_name(t.item_type, words)}[{'' if n is None else n}]"
    if words.by_items and isinstance(t, mi.DictType):
        value = type_name(t.value_type, words)
        return "map" if value == words.names.get(mi.AnyType) else f"map[str,{value}]"
    for cls, name in words.names.items():
        if isinstance(t, cls):
            return name
    if words.other is None:
        raise TypeError(f"no word for the field type {t!r}")
    return words.other


def error_message(exc: msgspec.ValidationError, root: type, data: Any) -> str:
    """One line naming the key path of msgspec's error `exc` for `data` decoded as `root`."""
    msg, _, at = str(exc).partition(" - at `")
    parts = parse_path(at.rstrip("`"))
    where = dotted(parts) or "config"
    value = value_at(data, parts)
    got = "" if value is ... else f", got {show(value)}"
    t, doc = type_at(root, parts)
    if m := re.match(r"Object contains unknown field `(.*)`$", msg, re.S):
        key = show(m.group(1))[1:-1]
        return f"{key}: unknown section" if not parts else f"{where}.{key}: unknown key"
    if t is None:
        return f"{where}: {msg}"
    inner, _ = unwrap(t)
    if msg.startswith("Expected `object`"):
        return f"{where} must be a table{got}"
    if isinstance(inner, mi.LiteralType):
        return f"{where} must be one of {', '.join(map(repr, inner.values))}{got}"
    if isinstance(inner, mi.BoolType):
        return f"{where} must be true or false{got}"
    if isinstance(inner, mi.StrType):
        if "of length <=" in msg:
            return f"{where} is longer than {inner.max_length} characters: {show(value)}"
        if "of length >=" in msg:
            return f"{where} must not be empty"
        if "matching regex" in msg:
            return f"{where} must match `{inner.pattern}` ({doc}){got}"
        return f"{where} must be a string{got}"
    if m := re.match(r"Expected `array` of length (\d+), got (\d+)", msg):
        return f"{where} must have {m.group(1)} entries, got {m.group(2)}"
    if isinstance(inner, mi.TupleType) and re.match(r"Expected `array`, got", msg):
        return f"{where} must be a list of {len(inner.item_types)} numbers{got}"
    num = numeric(inner)
    if num is not None:
        bounds, unit = _bounds(num), _unit(doc)
        what = "an integer" if isinstance(num, mi.IntType) else "a number"
        members = inner.types if isinstance(inner, mi.UnionType) else ()
        arrays = [t for m in members if isinstance(t := unwrap(m)[0], mi.ListType)]
        if arrays:
            what += f" or a list of {arrays[0].max_length} numbers"
        if re.match(r"Expected `(float|int)` [<>]", msg) and bounds:
            return f"{where} must be in {bounds}{unit}{got}"
        return f"{where} must be {what}" + (f" in {bounds}{unit}" if bounds else "") + got
    if isinstance(inner, mi.ListType | mi.VarTupleType) and "length <=" in msg:
        return f"{where} must have at most {inner.max_length} entries"
    return f"{where}: {msg}{got}"


def numeric_ranges(root: type) -> dict[str, tuple[float, float, bool]]:
    """``section.key`` -> (low, high, low is exclusive) of every scalar number in the sections
    of `root` (only bounds it has on both sides)."""
    out: dict[str, tuple[float, float, bool]] = {}
    for section, field in struct_fields(mi.type_info(root)).items():
        for key, sub in struct_fields(field.type).items():
            t = unwrap(sub.type)[0]
            if isinstance(t, mi.FloatType | mi.IntType):
                lo = t.gt if t.gt is not None else t.ge
                if lo is not None and t.le is not None:
                    out[f"{section}.{key}"] = (float(lo), float(t.le), t.gt is not None)
    return out
