"""The telemetry schema: round trips, refusals naming the field, JSON form, docs kept in sync."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from hil.telemetry.errors import SchemaError
from hil.telemetry.payloads import lifecycle_fields, state_fields
from hil.telemetry.schema import (
    DOC_BEGIN,
    DOC_END,
    MESSAGES,
    SCHEMA_VERSION,
    STATE,
    TOPIC_MESSAGES,
    Field,
    decode,
    encode,
    from_json,
    json_schema,
    markdown,
    to_json,
    validate,
)
from hil.telemetry.snapshot import CycleSnapshot, LifecycleEvent

pytestmark = pytest.mark.timeout(30)
DOC = Path(__file__).resolve().parents[2] / "docs" / "telemetry.md"


def _value(f: Field, i: int) -> Any:
    """A valid value of field `f` (distinct per field index `i`)."""
    n = f.length or 3
    return {
        "float": 0.5 + i,
        "int": 7 + i,
        "str": f"s{i}",
        "bool": i % 2 == 0,
        "bytes": bytes([i]) * 4,
        "float[]": [0.25 * k + i for k in range(n)],
        "str[]": [f"x{k}" for k in range(n)],
        "map[str,int]": {"a": i, "b": 2},
        "map": {"nested": {"k": [1, 2.5]}},
    }[f.type]


def _sample(name: str) -> dict[str, Any]:
    msg = MESSAGES[name]
    return {
        f.name: _value(f, i)
        for i, f in enumerate(msg.fields)
        if f.name not in ("schema", "version")
    }


@pytest.mark.parametrize("name", list(MESSAGES))
def test_every_message_round_trips(name: str) -> None:
    fields = _sample(name)
    out = decode(encode(name, fields), name)
    assert out["schema"] == name and out["version"] == SCHEMA_VERSION
    for k, v in fields.items():
        assert out[k] == v, k


@pytest.mark.parametrize("name", list(MESSAGES))
def test_every_required_field_is_checked(name: str) -> None:
    msg = MESSAGES[name]
    good = {"schema": name, "version": SCHEMA_VERSION, **_sample(name)}
    for f in msg.fields:
        if f.name in ("schema", "version") or f.optional:
            continue
        bad = {k: v for k, v in good.items() if k != f.name}
        with pytest.raises(SchemaError, match=rf"^{name}\.{f.name}: missing$"):
            validate(bad)
        wrong = dict(good, **{f.name: object.__name__ if f.type != "str" else 5})
        with pytest.raises(SchemaError, match=rf"^{name}\.{f.name}"):
            validate(wrong)


def test_refusals_name_the_problem() -> None:
    state = {"schema": STATE, "version": SCHEMA_VERSION, **_sample(STATE)}
    cases: list[tuple[Any, str]] = [
        (b"\xc1", "not a MessagePack payload"),
        (msgpack.packb([1, 2]), "not a map"),
        (msgpack.packb({"version": 1}), "no string 'schema'"),
        (msgpack.packb({"schema": "hil.nope", "version": 1}), "unknown schema 'hil.nope'"),
        (
            msgpack.packb({**state, "version": 2}),
            "hil.state version 2: this decoder reads version 1",
        ),
        (msgpack.packb({**state, "version": True}), "version True"),
        (msgpack.packb({**state, "q": [0.0] * 11}), r"hil.state.q: expected 12 elements, got 11"),
        (
            msgpack.packb({**state, "q": [0.0] * 11 + ["x"]}),
            r"hil.state.q\[11\]: expected a "
            "number",
        ),
        (msgpack.packb({**state, "cycle": True}), "hil.state.cycle: expected an integer"),
        (msgpack.packb({**state, "cycle": 1.5}), "hil.state.cycle: expected an integer"),
        (msgpack.packb({**state, "t": False}), "hil.state.t: expected a number"),
        (
            msgpack.packb({**state, "faults": ["a", 3]}),
            r"hil.state.faults\[1\]: expected a "
            "string",
        ),
    ]
    for data, message in cases:
        with pytest.raises(SchemaError, match=message):
            decode(data)
    with pytest.raises(SchemaError, match=r"expected 'hil\.timing'"):
        decode(encode(STATE, _sample(STATE)), "hil.timing")
    status = {"schema": "hil.status", "version": 1, **_sample("hil.status")}
    with pytest.raises(SchemaError, match=r"hil.status.counters\['a'\]: expected an integer"):
        validate({**status, "counters": {"a": 1.5}})
    with pytest.raises(SchemaError, match=r"too large|larger than"):
        decode(b"\x00" * ((1 << 20) + 1))


def test_ints_are_numbers_and_unknown_fields_are_kept() -> None:
    fields = _sample(STATE)
    fields["t"] = 3  # an encoder in another language may write 3.0 as 3
    fields["q"] = list(range(12))
    fields["future_field"] = "kept"
    out = decode(encode(STATE, fields))
    assert isinstance(out["t"], float) and out["t"] == 3.0
    assert all(isinstance(v, float) for v in out["q"])
    assert out["future_field"] == "kept"


def test_optional_field_may_be_absent() -> None:
    fields = _sample("hil.status")
    del fields["detail"]
    assert "detail" not in decode(encode("hil.status", fields))


def _snapshot() -> CycleSnapshot:
    r = np.arange
    return CycleSnapshot(
        t=1.25,
        cycle=250,
        state="running",
        law="proposed",
        q=r(12) * 0.1,
        qdot=r(12) * -0.2,
        xc=np.array([1e-3, -2e-3]),
        xc_dot=np.array([3e-3, 4e-3]),
        y_ddot_ref=r(10) * 0.01,
        u=r(10) * 1.5,
        gamma_des=0.3,
        qr_des=r(7) * 0.05,
        qm_star=np.array([0.12, -0.03]),
        period=0.005,
        compute_time=0.0007,
        overruns=2,
        deadline_misses=1,
        faults=("imu_timeout",),
        counters={"rx": 5},
    )


def test_state_payload_from_a_snapshot() -> None:
    snap = _snapshot()
    out = decode(encode(STATE, state_fields(snap, "p7", 42, 1.7e9)), STATE)
    assert out["platform"] == "p7" and out["seq"] == 42 and out["wall_time"] == 1.7e9
    assert out["t"] == 1.25 and out["cycle"] == 250 and out["law"] == "proposed"
    np.testing.assert_array_equal(out["q"], snap.q)
    np.testing.assert_array_equal(out["qdot"], snap.qdot)
    np.testing.assert_array_equal(out["phi"], snap.q[:2])
    np.testing.assert_array_equal(out["phi_dot"], snap.qdot[:2])
    np.testing.assert_array_equal(out["u"], snap.u)
    np.testing.assert_array_equal(out["qm_star"], [0.12, -0.03])
    assert out["faults"] == ["imu_timeout"] and out["gamma_des"] == 0.3


def test_lifecycle_payload_from_an_event() -> None:
    ev = LifecycleEvent(2.5, "fault", "running", ("imu_timeout",), "no IMU for 0.05 s")
    out = decode(encode("hil.lifecycle", lifecycle_fields(ev, "p1", 3, 1.0)), "hil.lifecycle")
    assert (out["state"], out["previous"], out["faults"], out["reason"], out["t"]) == (
        "fault",
        "running",
        ["imu_timeout"],
        "no IMU for 0.05 s",
        2.5,
    )


def test_json_form_turns_nan_into_null_and_back() -> None:
    fields = state_fields(_snapshot(), "p1", 0, 1.0)
    fields["q"][3] = math.nan
    fields["t"] = math.inf
    js = to_json(decode(encode(STATE, fields)))
    assert js["q"][3] is None and js["t"] is None
    back = from_json(js, STATE)
    assert math.isnan(back["q"][3]) and math.isnan(back["t"])
    assert back["q"][4] == pytest.approx(0.4)


@pytest.mark.parametrize("name", list(TOPIC_MESSAGES.values()), ids=lambda m: m.name)
def test_json_schema_matches_the_fields(name: Any) -> None:
    js = json_schema(name.name)
    assert js["title"] == name.name
    assert set(js["properties"]) == {f.name for f in name.fields}
    assert set(js["required"]) == {f.name for f in name.fields if not f.optional}
    for f in name.fields:
        prop = js["properties"][f.name]
        if f.length is not None:
            assert prop["minItems"] == prop["maxItems"] == f.length
        if f.type == "float":
            assert prop["type"] == ["number", "null"]


def test_docs_hold_the_generated_tables() -> None:
    text = DOC.read_text(encoding="utf-8")
    block = text.split(DOC_BEGIN, 1)[1].split(DOC_END, 1)[0]
    assert block.strip() == markdown().strip(), (
        "docs/telemetry.md is out of date: run "
        "python -m hil.telemetry.schema --update docs/telemetry.md"
    )
    for msg in MESSAGES.values():
        for f in msg.fields:
            assert f"| `{f.name}` |" in block
