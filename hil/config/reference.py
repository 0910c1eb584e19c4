"""This configuration's schema read back: the Markdown reference and the JSON Schema.

The msgspec Structs of `hil.config` are the one source; this module turns them into the
Markdown reference ``docs/config.md`` and the JSON Schema ``docs/config.schema.json`` (the
words for each type come from `hil.msgspec_text`)::

    python -m hil.config.reference --doc docs/config.md --json docs/config.schema.json
    python -m hil.config.reference --check   # exit 1 when either file is out of date
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
from msgspec import inspect as mi

from hil.config.model import ConfigFile
from hil.msgspec_text import range_text, split_unit, struct_fields, type_name, unwrap

#: The markers between which ``docs/config.md`` holds the generated tables.
BEGIN = "<!-- BEGIN GENERATED: python -m hil.config.reference --doc docs/config.md -->"
END = "<!-- END GENERATED -->"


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
    fields = list(struct_fields(t).values())
    plain = [f for f in fields if not struct_fields(f.type)]
    if plain:
        yield prefix, plain
    for f in fields:
        if struct_fields(f.type):
            yield from _tables(f.type, f"{prefix}.{f.encode_name}" if prefix else f.encode_name)


def markdown_reference(root: type) -> str:
    """One Markdown table per TOML table of `root`: key, type, default, range, unit, description."""
    out: list[str] = []
    for section, fields in _tables(mi.type_info(root), ""):
        out += [f"### [{section}]", "", "| key | type | default | range | unit | description |"]
        out.append("|---|---|---|---|---|---|")
        for f in fields:
            doc, unit = split_unit(unwrap(f.type)[1])
            unit = "" if unit == "1" else unit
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
    parser = argparse.ArgumentParser(prog="python -m hil.config.reference")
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
            print(f"{p} is out of date: run python -m hil.config.reference", file=sys.stderr)
        return 1 if stale else 0
    for p in stale:
        p.write_text(wanted[p], encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
