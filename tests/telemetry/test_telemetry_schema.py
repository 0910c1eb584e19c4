"""The telemetry messages: round trips, the old wire format, refusals naming the field, docs."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import msgpack
import msgspec
import numpy as np
import pytest

from hil.daemon.telemetry.snapshot import (
    STATE_FROM_SNAPSHOT,
    CycleSnapshot,
    LifecycleEvent,
    lifecycle_message,
    state_message,
)
from hil.telemetry.errors import SchemaError
from hil.telemetry.messages import (
    MESSAGES,
    SCHEMA_VERSION,
    STATE,
    TOPIC_MESSAGES,
    Message,
    State,
    Status,
    Timing,
)
from hil.telemetry.schema import decode, decode_any, encode, from_json, to_json
from hil.telemetry.schema_doc import DOC_BEGIN, DOC_END, json_schema, markdown, split_unit

pytestmark = pytest.mark.timeout(30)
DOC = Path(__file__).resolve().parents[2] / "docs" / "telemetry.md"
it = msgspec.inspect


def _value(t: it.Type, i: int) -> Any:
    """A valid value of a field of type `t` (distinct per field index `i`)."""
    if isinstance(t, it.Metadata):
        return _value(t.type, i)
    if isinstance(t, it.UnionType):
        return _value(next(x for x in t.types if not isinstance(x, it.NoneType)), i)
    if isinstance(t, it.FloatType):
        return 0.5 + i
    if isinstance(t, it.IntType):
        return 7 + i
    if isinstance(t, it.StrType):
        return f"s{i}"
    if isinstance(t, it.BoolType):
        return i % 2 == 0
    if isinstance(t, it.BytesType):
        return bytes([i]) * 4
    if isinstance(t, it.ListType):
        n = t.min_length or 3
        return [_value(t.item_type, i + k) for k in range(n)]
    if isinstance(t, it.DictType):
        if isinstance(t.value_type, it.IntType):
            return {"a": i, "b": 2}
        return {"nested": {"k": [1, 2.5]}}
    raise AssertionError(f"no sample for {t!r}")


def _fields(cls: type[Message]) -> tuple[it.Field, ...]:
    info = it.type_info(cls)
    assert isinstance(info, it.StructType)
    return info.fields


def _sample(cls: type[Message]) -> dict[str, Any]:
    """Every field of `cls` with a valid value, as a plain dict (``schema`` first)."""
    out: dict[str, Any] = {"schema": cls.schema_name()}
    for i, f in enumerate(_fields(cls)):
        out[f.name] = SCHEMA_VERSION if f.name == "version" else _value(f.type, i)
    return out


def _packb(obj: Any) -> bytes:
    out: bytes = msgpack.packb(obj, use_bin_type=True)
    return out


@pytest.mark.parametrize("cls", list(MESSAGES.values()), ids=list(MESSAGES))
def test_every_message_round_trips(cls: type[Message]) -> None:
    sample = _sample(cls)
    msg = decode(_packb(sample), cls)  # written by plain msgpack, as another language would
    assert msg.schema == cls.schema_name() and msg.version == SCHEMA_VERSION
    assert msgspec.structs.asdict(msg) == {k: v for k, v in sample.items() if k != "schema"}
    data = encode(msg)
    assert msgpack.unpackb(data) == sample  # and back to the same map, key for key
    assert list(msgpack.unpackb(data))[:2] == ["schema", "version"]
    assert decode_any(data) == msg


@pytest.mark.parametrize("cls", list(MESSAGES.values()), ids=list(MESSAGES))
def test_every_required_field_is_checked(cls: type[Message]) -> None:
    name = cls.schema_name()
    good = _sample(cls)
    for f in _fields(cls):
        if not f.required:
            continue
        bad = {k: v for k, v in good.items() if k != f.name}
        with pytest.raises(SchemaError, match=rf"^{name}\.{f.name}: missing$"):
            decode(_packb(bad), cls)
        wrong = dict(good, **{f.name: [object.__name__] if f.name != "faults" else 5})
        with pytest.raises(SchemaError, match=rf"^{name}[. ]{f.name}"):
            decode_any(_packb(wrong))


def _old_state_payload() -> dict[str, Any]:
    """A ``hil.state`` map exactly as the hand-written encoder of schema version 1 wrote it."""
    q = [0.1 * k for k in range(12)]
    qdot = [-0.2 * k for k in range(12)]
    return {
        "schema": "hil.state",
        "version": 1,
        "platform": "p7",
        "seq": 42,
        "wall_time": 1.7e9,
        "t": 1.25,
        "cycle": 250,
        "state": "running",
        "law": "proposed",
        "q": q,
        "qdot": qdot,
        "xc": [1e-3, -2e-3],
        "xc_dot": [3e-3, 4e-3],
        "phi": q[0:2],
        "phi_dot": qdot[0:2],
        "gamma_des": 0.3,
        "qr_des": [0.05 * k for k in range(7)],
        "qm_star": [0.12, -0.03],
        "y_ddot_ref": [0.01 * k for k in range(10)],
        "u": [1.5 * k for k in range(10)],
        "faults": ["imu_timeout"],
    }


def test_a_payload_of_the_old_encoder_decodes_and_reencodes_to_the_same_map() -> None:
    old = _old_state_payload()
    msg = decode(_packb(old), State)
    assert msg.q[11] == pytest.approx(1.1) and msg.faults == ["imu_timeout"]
    assert msgpack.unpackb(encode(msg)) == old


def test_refusals_name_the_problem() -> None:
    state = _old_state_payload()
    cases: list[tuple[bytes, str]] = [
        (b"\xc1", "not a MessagePack payload"),
        (_packb([1, 2]), "not a map"),
        (_packb({"version": 1}), "no string 'schema'"),
        (_packb({"schema": "hil.nope", "version": 1}), "unknown schema 'hil.nope'"),
        (_packb({**state, "version": 2}), "hil.state version 2: this decoder reads version 1"),
        (_packb({**state, "version": 2, "q": "changed"}), "hil.state version 2"),
        (_packb({**state, "version": True}), "version True"),
        (_packb({**state, "q": [0.0] * 11}), r"^hil\.state\.q: expected `array` of length >= 12"),
        (_packb({**state, "q": [0.0] * 13}), r"^hil\.state\.q: expected `array` of length <= 12"),
        (
            _packb({**state, "q": [0.0] * 11 + ["x"]}),
            r"^hil\.state\.q\[11\]: expected `float`, got `str`",
        ),
        (_packb({**state, "cycle": True}), r"^hil\.state\.cycle: expected `int`, got `bool`"),
        (_packb({**state, "cycle": 1.5}), r"^hil\.state\.cycle: expected `int`"),
        (_packb({**state, "seq": -1}), r"^hil\.state\.seq: expected `int` >= 0"),
        (_packb({**state, "t": False}), r"^hil\.state\.t: expected `float`, got `bool`"),
        (_packb({**state, "faults": ["a", 3]}), r"^hil\.state\.faults\[1\]: expected `str`"),
    ]
    for data, message in cases:
        with pytest.raises(SchemaError, match=message):
            decode_any(data)
    with pytest.raises(SchemaError, match=r"payload is 'hil\.state', expected 'hil\.timing'"):
        decode(_packb(state), Timing)
    status = _sample(Status)
    with pytest.raises(SchemaError, match=r"^hil\.status\.counters\[\.\.\.\]: expected `int`"):
        decode(_packb({**status, "counters": {"a": 1.5}}), Status)
    with pytest.raises(SchemaError, match=r"larger than"):
        decode_any(b"\x00" * ((1 << 20) + 1))


def test_ints_are_numbers_and_unknown_fields_are_ignored() -> None:
    old = _old_state_payload()
    old["t"] = 3  # an encoder in another language may write 3.0 as 3
    old["q"] = list(range(12))
    old["future_field"] = "ignored"
    msg = decode(_packb(old), State)
    assert isinstance(msg.t, float) and msg.t == 3.0
    assert all(isinstance(v, float) for v in msg.q)
    assert "future_field" not in msgpack.unpackb(encode(msg))


def test_optional_field_may_be_absent() -> None:
    fields = _sample(Status)
    del fields["detail"]
    msg = decode(_packb(fields), Status)
    assert msg.detail is msgspec.UNSET and "detail" not in msgpack.unpackb(encode(msg))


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


def test_state_message_from_a_snapshot_is_the_old_payload() -> None:
    snap = _snapshot()
    data = encode(state_message(snap, "p7", 42, 1.7e9))
    assert msgpack.unpackb(data) == _old_state_payload()  # the wire format of version 1
    out = decode(data, State)
    assert out.platform == "p7" and out.seq == 42 and out.wall_time == 1.7e9
    assert out.t == 1.25 and out.cycle == 250 and out.law == "proposed"
    np.testing.assert_array_equal(out.q, snap.q)
    np.testing.assert_array_equal(out.qdot, snap.qdot)
    np.testing.assert_array_equal(out.phi, snap.q[:2])
    np.testing.assert_array_equal(out.phi_dot, snap.qdot[:2])
    np.testing.assert_array_equal(out.u, snap.u)
    np.testing.assert_array_equal(out.qm_star, [0.12, -0.03])
    assert out.faults == ["imu_timeout"] and out.gamma_des == 0.3
    # every field of the message is the header, the tilt, or the snapshot's field of that name
    header = {"version", "platform", "seq", "wall_time", "phi", "phi_dot"}
    assert set(State.__struct_fields__) == header | set(STATE_FROM_SNAPSHOT)
    assert set(STATE_FROM_SNAPSHOT) <= set(CycleSnapshot.__struct_fields__)


def test_lifecycle_message_from_an_event() -> None:
    ev = LifecycleEvent(2.5, "fault", "running", ("imu_timeout",), "no IMU for 0.05 s")
    out = decode(encode(lifecycle_message(ev, "p1", 3, 1.0)), MESSAGES["hil.lifecycle"])
    assert msgpack.unpackb(encode(out)) == {
        "schema": "hil.lifecycle",
        "version": 1,
        "platform": "p1",
        "seq": 3,
        "wall_time": 1.0,
        "t": 2.5,
        "state": "fault",
        "previous": "running",
        "faults": ["imu_timeout"],
        "reason": "no IMU for 0.05 s",
    }


def test_json_form_turns_nan_into_null_and_back() -> None:
    msg = state_message(_snapshot(), "p1", 0, 1.0)
    q = list(msg.q)
    q[3] = math.nan
    msg = msgspec.structs.replace(msg, q=q, t=math.inf)
    js = json.loads(to_json(msg))
    assert js["q"][3] is None and js["t"] is None and js["schema"] == STATE
    back = from_json(to_json(msg), State)
    assert isinstance(back, State)
    assert math.isnan(back.q[3]) and math.isnan(back.t)
    assert back.q[4] == pytest.approx(0.4)
    with pytest.raises(SchemaError, match=r"^hil\.state\.q: expected `array` of length"):
        from_json(json.dumps({**js, "q": [1.0]}))


@pytest.mark.parametrize("cls", list(TOPIC_MESSAGES.values()), ids=list(TOPIC_MESSAGES))
def test_json_schema_matches_the_fields(cls: type[Message]) -> None:
    js = json_schema(cls)
    assert js["title"] == cls.schema_name() and js["$id"] == f"{cls.schema_name()}/1"
    assert set(js["properties"]) == {"schema", *cls.__struct_fields__}
    assert set(js["required"]) == {"schema", *(f.name for f in _fields(cls) if f.required)}
    assert js["properties"]["schema"] == {"enum": [cls.schema_name()]}
    sample = json.loads(to_json(decode(_packb(_sample(cls)), cls)))
    for f in _fields(cls):
        prop = js["properties"][f.name]
        t = f.type.type if isinstance(f.type, it.Metadata) else f.type
        if isinstance(t, it.ListType) and t.min_length is not None:
            assert prop["minItems"] == prop["maxItems"] == t.min_length == len(sample[f.name])
        if isinstance(t, it.FloatType):
            assert prop["type"] == ["number", "null"]  # NaN is recorded as null
        desc = prop.get("description", "")
        assert desc, f"{cls.schema_name()}.{f.name} has no description"


def test_units_come_from_the_descriptions() -> None:
    assert split_unit("Controller time. [s]") == ("Controller time.", "s")
    assert split_unit("Counter.") == ("Counter.", "-")
    assert split_unit("Command [tau N m, f N]; zeros. [N m, N]") == (
        "Command [tau N m, f N]; zeros.",
        "N m, N",
    )


def test_docs_hold_the_generated_tables() -> None:
    text = DOC.read_text(encoding="utf-8")
    block = text.split(DOC_BEGIN, 1)[1].split(DOC_END, 1)[0]
    assert block.strip() == markdown().strip(), (
        "docs/telemetry.md is out of date: run "
        "python -m hil.telemetry.schema_doc --update docs/telemetry.md"
    )
    for cls in MESSAGES.values():
        for name in ("schema", *cls.__struct_fields__):
            assert f"| `{name}` |" in block
    assert "| `t` | float | s |" in block and "| `q` | float[12] | rad, m |" in block
