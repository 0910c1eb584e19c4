"""The configuration schema read back: each field's type, range and unit as words and tables.

The msgspec Structs of `hil.config` are the one source; this module turns them into the
one-line error messages of `hil.config`, the Markdown reference ``docs/config.md`` and the JSON
Schema ``docs/config.schema.json``::

    python -m hil.config_schema --doc docs/config.md --json docs/config.schema.json
    python -m hil.config_schema --check   # exit 1 when either file is out of date
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import msgspec
from msgspec import inspect as mi

#: Longest value shown in an error message [characters].
MAX_SHOWN = 80

#: The markers between which ``docs/config.md`` holds the generated tables.
BEGIN = "<!-- BEGIN GENERATED: python -m hil.config_schema --doc docs/config.md -->"
END = "<!-- END GENERATED -->"

_PATH_PART = re.compile(r"\.([^.\[]+)|\[(\d+|\.\.\.)\]")


def show(value: Any) -> str:
    """``repr(value)``, cut to `MAX_SHOWN` characters (``...`` marks a cut)."""
    text = repr(value)
    return text if len(text) <= MAX_SHOWN else text[: MAX_SHOWN - 3] + "..."


def _unwrap(t: mi.Type) -> tuple[mi.Type, str]:
    """The type under msgspec's `Metadata` wrapper and its description ("" if none).

    An optional type (``T | None``) gives T's description.
    """
    if isinstance(t, mi.Metadata):
        extra = t.extra_json_schema or {}
        inner, doc = _unwrap(t.type)
        return inner, str(extra.get("description", doc))
    if isinstance(t, mi.UnionType):
        docs = [_unwrap(m)[1] for m in t.types if not isinstance(m, mi.NoneType)]
        return t, docs[0] if len(docs) == 1 else ""
    return t, ""


def _num_text(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def _struct_fields(t: mi.Type) -> dict[str, mi.Field]:
    """The fields of a struct type by their TOML name, {} for any other type."""
    t, _ = _unwrap(t)
    if isinstance(t, mi.UnionType):
        for member in t.types:
            if isinstance(_unwrap(member)[0], mi.StructType):
                return _struct_fields(member)
    if isinstance(t, mi.StructType):
        return {f.encode_name: f for f in t.fields}
    return {}


def _item(t: mi.Type, index: int) -> mi.Type:
    t, _ = _unwrap(t)
    if isinstance(t, mi.UnionType):
        arrays = [m for m in t.types if not isinstance(_unwrap(m)[0], mi.FloatType | mi.IntType)]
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
        field = _struct_fields(t).get(p)
        if field is None:
            return None, ""
        t, doc = field.type, ""
        _, doc = _unwrap(t)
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


def _numeric(t: mi.Type) -> mi.FloatType | mi.IntType | None:
    t, _ = _unwrap(t)
    if isinstance(t, mi.UnionType):
        for member in t.types:
            if (found := _numeric(member)) is not None:
                return found
        return None
    return t if isinstance(t, mi.FloatType | mi.IntType) else None


def _unit(doc: str) -> str:
    m = re.search(r"\[([^\]]+)\]\s*$", doc)
    return f" {m.group(1)}" if m and m.group(1) != "1" else ""


def range_text(t: mi.Type) -> str:
    """The accepted values of a field in words: its range, choices, length or pattern."""
    t, _ = _unwrap(t)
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


def type_name(t: mi.Type) -> str:
    """A short TOML type name: number, integer, bool, string, list, table, or a union of them."""
    t, _ = _unwrap(t)
    if isinstance(t, mi.UnionType):
        return " or ".join(type_name(m) for m in t.types if not isinstance(m, mi.NoneType))
    names = {
        mi.FloatType: "number",
        mi.IntType: "integer",
        mi.BoolType: "bool",
        mi.StrType: "string",
        mi.LiteralType: "string",
        mi.DictType: "table",
        mi.StructType: "table",
    }
    for cls, name in names.items():
        if isinstance(t, cls):
            return name
    if isinstance(t, mi.TupleType | mi.ListType | mi.VarTupleType):
        return "list"
    return "value"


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
    inner, _ = _unwrap(t)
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
    num = _numeric(inner)
    if num is not None:
        bounds, unit = _bounds(num), _unit(doc)
        what = "an integer" if isinstance(num, mi.IntType) else "a number"
        members = inner.types if isinstance(inner, mi.UnionType) else ()
        arrays = [t for m in members if isinstance(t := _unwrap(m)[0], mi.ListType)]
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
    for section, field in _struct_fields(mi.type_info(root)).items():
        for key, sub in _struct_fields(field.type).items():
            t = _unwrap(sub.type)[0]
            if isinstance(t, mi.FloatType | mi.IntType):
                lo = t.gt if t.gt is not None else t.ge
                if lo is not None and t.le is not None:
                    out[f"{section}.{key}"] = (float(lo), float(t.le), t.gt is not None)
    return out


def _default(field: mi.Field) -> str:
    if field.default is not msgspec.NODEFAULT:
        value: Any = field.default
    elif field.default_factory is not msgspec.NODEFAULT:
        value = field.default_factory()
    else:
        return ""
    if isinstance(value, msgspec.Struct) or value is None:  # a table, or "not set"
        return ""
    return f"`{msgspec.json.encode(value).decode()}`"


def _tables(t: mi.Type, prefix: str) -> Iterator[tuple[str, list[mi.Field]]]:
    fields = list(_struct_fields(t).values())
    plain = [f for f in fields if not _struct_fields(f.type)]
    if plain:
        yield prefix, plain
    for f in fields:
        if _struct_fields(f.type):
            yield from _tables(f.type, f"{prefix}.{f.encode_name}" if prefix else f.encode_name)


def markdown_reference(root: type) -> str:
    """One Markdown table per TOML table of `root`: key, type, default, range, unit, description."""
    out: list[str] = []
    for section, fields in _tables(mi.type_info(root), ""):
        out += [f"### [{section}]", "", "| key | type | default | range | unit | description |"]
        out.append("|---|---|---|---|---|---|")
        for f in fields:
            doc = _unwrap(f.type)[1]
            unit = _unit(doc).strip()
            if unit or doc.endswith("[1]"):
                doc = doc[: doc.rindex("[")].strip()
            cells = (f.encode_name, type_name(f.type), _default(f), range_text(f.type), unit, doc)
            out.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        out.append("")
    return "\n".join(out)


def json_schema(root: type) -> str:
    """The JSON Schema of `root`, formatted (2-space indent, trailing newline)."""
    return msgspec.json.format(msgspec.json.encode(msgspec.json.schema(root)), indent=2).decode()


def with_reference(text: str, root: type) -> str:
    """`text` (the Markdown page) with the generated tables between `BEGIN` and `END` replaced."""
    head, sep, rest = text.partition(BEGIN)
    _, sep2, tail = rest.partition(END)
    if not (sep and sep2):
        raise ValueError(f"the page lacks the markers {BEGIN!r} ... {END!r}")
    return f"{head}{BEGIN}\n\n{markdown_reference(root)}\n{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    """Write (or with ``--check`` compare) the reference page and the JSON Schema."""
    from hil.config import ConfigFile

    parser = argparse.ArgumentParser(prog="python -m hil.config_schema")
    parser.add_argument("--doc", type=Path, default=Path("docs/config.md"))
    parser.add_argument("--json", type=Path, default=Path("docs/config.schema.json"))
    parser.add_argument("--check", action="store_true", help="exit 1 if a file is out of date")
    args = parser.parse_args(argv)
    wanted = {
        args.doc: with_reference(args.doc.read_text(encoding="utf-8"), ConfigFile),
        args.json: json_schema(ConfigFile) + "\n",
    }
    stale = [
        p for p, text in wanted.items() if not p.exists() or p.read_text(encoding="utf-8") != text
    ]
    if args.check:
        for p in stale:
            print(f"{p} is out of date: run python -m hil.config_schema", file=sys.stderr)
        return 1 if stale else 0
    for p in stale:
        p.write_text(wanted[p], encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
