"""The config reference and JSON Schema are generated from the schema and kept up to date."""

from __future__ import annotations

import json
import re
from pathlib import Path

import msgspec
import pytest

from hil.config import ConfigFile, as_dict, load_config
from hil.config.reference import json_schema, main, markdown_reference, with_reference
from hil.msgspec_text import numeric_ranges

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "config.md"
SCHEMA = ROOT / "docs" / "config.schema.json"
EXAMPLE = ROOT / "config" / "example.toml"


def test_docs_config_md_is_up_to_date() -> None:
    text = DOC.read_text(encoding="utf-8")
    assert with_reference(text, ConfigFile) == text, "run: python -m hil.config.reference"


def test_docs_config_schema_json_is_up_to_date() -> None:
    assert SCHEMA.read_text(encoding="utf-8") == json_schema(ConfigFile) + "\n"


def test_the_reference_has_a_row_per_key_of_the_example() -> None:
    table = markdown_reference(ConfigFile)

    def rows(data: dict[str, object], prefix: str) -> list[tuple[str, str]]:
        out: list[tuple[str, str]] = []
        for key, value in data.items():
            where = f"{prefix}.{key}" if prefix else key
            if isinstance(value, dict) and key not in ("options",):
                out += rows(value, where)
            else:
                out.append((prefix, key))
        return out

    published = as_dict(load_config(EXAMPLE))
    sections = table.split("### [")
    for section, key in rows(published, ""):
        block = next(s for s in sections if s.startswith(f"{section}]\n"))
        assert f"\n| {key} | " in block, (section, key)
    assert "| rate_hz | number | `200.0` | [1, 2000] | Hz |" in table
    assert "| max_tilt_rad | number | `0.35` | [0.01, 0.8] | rad |" in table


def test_the_json_schema_accepts_the_example_and_names_every_range() -> None:
    schema = json.loads(SCHEMA.read_text(encoding="utf-8"))
    defs = schema["$defs"]
    safety = defs["SafetyConfig"]["properties"]["imu_timeout_s"]
    assert (safety["minimum"], safety["maximum"]) == (0.005, 1.0)
    assert defs["ControllerConfig"]["additionalProperties"] is False
    msgspec.convert(as_dict(load_config(EXAMPLE)), ConfigFile)  # the document the schema describes


def test_the_check_mode_fails_on_a_stale_page(tmp_path: Path) -> None:
    stale = tmp_path / "config.md"
    stale.write_text(DOC.read_text(encoding="utf-8").replace("| rate_hz |", "| rate |"))
    schema = tmp_path / "config.schema.json"
    schema.write_text(SCHEMA.read_text(encoding="utf-8"))
    args = ["--doc", str(stale), "--json", str(schema)]
    assert main([*args, "--check"]) == 1
    assert main(args) == 0
    assert stale.read_text() == DOC.read_text(encoding="utf-8")
    assert main([*args, "--check"]) == 0


def test_a_page_without_markers_is_refused() -> None:
    with pytest.raises(ValueError, match="lacks the markers"):
        with_reference("# no markers\n", ConfigFile)


def test_the_ranges_in_the_example_s_comments_are_the_schema_s() -> None:
    """A comment ``key = value  # ... lo..hi`` in config/example.toml repeats the schema's range."""
    ranges = numeric_ranges(ConfigFile)
    number = r"-?[0-9.]+(?:e-?[0-9]+)?(?:\^[0-9]+-1)?"
    pattern = re.compile(rf"(\w+)\s*=[^#]*#.*?({number})\.\.({number})")
    section, checked = "", 0
    for line in EXAMPLE.read_text(encoding="utf-8").splitlines():
        if head := re.match(r"\[([^\]]+)\]", line):
            section = head.group(1)
        elif (m := pattern.match(line)) and f"{section}.{m.group(1)}" in ranges:
            lo, hi, _ = ranges[f"{section}.{m.group(1)}"]
            shown = tuple(float(x) if "^" not in x else 2.0**32 - 1 for x in m.group(2, 3))
            assert shown == (lo, hi), (section, line)
            checked += 1
    assert checked >= 40
