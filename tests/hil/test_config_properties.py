"""Property-based tests of config loading: any input gives a Config or one ConfigError line."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import msgspec
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.config import Config, ConfigFile, config_from_mapping, load_config
from hil.errors import ConfigError
from hil.msgspec_text import MAX_SHOWN, numeric_ranges

#: section.key -> (low, high, low exclusive) of every number the schema bounds.
RANGES = numeric_ranges(ConfigFile)

SECTIONS = (
    "controller",
    "gains",
    "can",
    "mavlink",
    "safety",
    "plant",
    "telemetry",
    "logging",
    "model",
)
KEYS = sorted({k.split(".")[1] for k in RANGES} | {"url", "interface", "law", "imu_peer"})

scalars = st.one_of(
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=300),
)
values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=8) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=10,
)
documents = st.dictionaries(
    st.sampled_from(SECTIONS) | st.text(max_size=10),
    st.dictionaries(st.sampled_from(KEYS) | st.text(max_size=10), values, max_size=4) | values,
    max_size=4,
)


def _one_line(exc: ConfigError) -> None:
    text = str(exc)
    assert "\n" not in text
    assert len(text) < 400 + 2 * MAX_SHOWN, text[:500]


@settings(max_examples=300, deadline=None)
@given(documents)
def test_property_any_document_gives_a_config_or_one_config_error(data: dict[str, Any]) -> None:
    try:
        cfg = config_from_mapping(data)
    except ConfigError as exc:
        _one_line(exc)
        return
    assert isinstance(cfg, Config)


def test_every_number_of_every_section_has_a_range() -> None:
    for section in (s for s in SECTIONS if s != "logging"):  # [logging] has no numbers
        numbers = [
            k
            for k, v in msgspec.structs.asdict(getattr(ConfigFile(), section)).items()
            if isinstance(v, int | float) and not isinstance(v, bool)
        ]
        assert numbers and all(f"{section}.{k}" in RANGES for k in numbers), section


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(RANGES)), st.floats(allow_nan=False, allow_infinity=False))
def test_property_every_range_is_enforced(key: str, value: float) -> None:
    section, name = key.split(".")
    lo, hi, open_lo = RANGES[key]
    default = getattr(getattr(ConfigFile(), section), name)
    value_: Any = value
    if isinstance(default, int):
        value_ = int(value) if abs(value) < 2**62 else 0
        value = float(value_)
    inside = (lo < value if open_lo else lo <= value) and value <= hi
    try:
        config_from_mapping({section: {name: value_}})
    except ConfigError as exc:
        _one_line(exc)
        if inside:  # then only a rule between fields may refuse it, never the range
            assert f"{key} must be in" not in str(exc), str(exc)
        else:
            assert str(exc).startswith(f"{key} must be in "), str(exc)
        return
    assert inside


@settings(
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.binary(max_size=2000))
def test_property_any_file_bytes_give_a_config_or_one_config_error(
    tmp_path: Path, raw: bytes
) -> None:
    path = tmp_path / "c.toml"
    path.write_bytes(raw)
    try:
        load_config(path)
    except ConfigError as exc:
        _one_line(exc)
    else:
        # it was valid TOML after all (a leading UTF-8 byte-order mark is dropped)
        tomllib.loads(raw.decode("utf-8-sig"))
