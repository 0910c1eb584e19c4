"""The telemetry wire schema: the single source of truth for every payload the service sends.

Every payload is a MessagePack map with string keys. Its first two entries name it:
``schema`` (for instance ``"hil.state"``) and ``version`` (`SCHEMA_VERSION`). The zenoh sample
carries the same information in its encoding, ``application/msgpack;hil.state/1``.

This module holds the field list of each message (name, type, unit, meaning), the encoder, the
validating decoder, the JSON Schema used in MCAP recordings, and the Markdown tables of
``docs/telemetry.md`` (``python -m hil.telemetry.schema --update docs/telemetry.md`` rewrites
them; a test fails when they drift).

Versioning rule
---------------
`SCHEMA_VERSION` is one integer for the whole set of messages. Adding an *optional* field keeps
the version; decoders ignore fields they do not know. Removing or renaming a field, changing its
type, length, unit or meaning, or making an optional field required, increments the version.
A decoder refuses a payload whose version differs from its own.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import msgpack

from hil.telemetry.errors import SchemaError

SCHEMA_VERSION = 1
#: The zenoh encoding (MIME type) of every payload; the schema name/version is its suffix.
MEDIA_TYPE = "application/msgpack"
#: Largest payload the decoder accepts [bytes] (a status with a big ``detail`` map included).
MAX_PAYLOAD_BYTES = 1 << 20

FieldType = Literal[
    "float", "int", "str", "bool", "bytes", "float[]", "str[]", "map[str,int]", "map"
]

STATE = "hil.state"
TIMING = "hil.timing"
LIFECYCLE = "hil.lifecycle"
STATUS = "hil.status"
CONFIG = "hil.config"
SIGNED = "hil.signed"
COMMAND = "hil.command"
COMMAND_REPLY = "hil.command_reply"


@dataclass(frozen=True)
class Field:
    """One entry of a payload map.

    Attributes
    ----------
    name
        Key in the map.
    type
        Wire type: ``float`` (IEEE 754 double; NaN allowed unless stated), ``int``, ``str``,
        ``bool``, ``bytes`` (MessagePack bin), ``float[]`` / ``str[]`` (arrays), ``map[str,int]``
        or ``map`` (string keys, any values).
    unit
        SI unit, ``-`` when dimensionless; per element where an array mixes units.
    doc
        Meaning, in one sentence or two.
    length
        Fixed number of elements of an array (None: any).
    optional
        May be absent.
    """

    name: str
    type: FieldType
    unit: str
    doc: str
    length: int | None = None
    optional: bool = False


@dataclass(frozen=True)
class Message:
    """The schema of one payload kind.

    Attributes
    ----------
    name
        Schema name, the value of the ``schema`` entry.
    key
        Key expression under ``hil/<platform_id>/`` where it is published or answered (None for
        the inner parts of the command channel).
    how
        When it is sent.
    doc
        What it is.
    fields
        All entries, ``schema`` and ``version`` first.
    """

    name: str
    key: str | None
    how: str
    doc: str
    fields: tuple[Field, ...]

    @property
    def zenoh_encoding(self) -> str:
        """The zenoh encoding string, e.g. ``application/msgpack;hil.state/1``."""
        return f"{MEDIA_TYPE};{self.name}/{SCHEMA_VERSION}"

    def field(self, name: str) -> Field:
        """The field called `name` (KeyError if there is none)."""
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)


def _id_fields() -> tuple[Field, ...]:
    return (
        Field("schema", "str", "-", "Schema name of this payload, e.g. `hil.state`."),
        Field("version", "int", "-", "Schema version (`SCHEMA_VERSION`)."),
    )


def _header() -> tuple[Field, ...]:
    return (
        *_id_fields(),
        Field("platform", "str", "-", "Platform id (`telemetry.platform_id`)."),
        Field(
            "seq",
            "int",
            "-",
            "Per-topic message counter of the publisher, from 0; a gap "
            "means messages were lost on the way (decimation does not make gaps).",
        ),
        Field(
            "wall_time",
            "float",
            "s",
            "UNIX time when the daemon produced the data "
            "(the cycle was handed over, the event happened, the status was built).",
        ),
    )


def _latest_cycle() -> tuple[Field, ...]:
    return (
        Field("t", "float", "s", "Controller time of the latest cycle (NaN before the first)."),
        Field("cycle", "int", "-", "Latest cycle counter (-1 before the first)."),
    )


def _drops() -> Field:
    return Field(
        "drops",
        "int",
        "-",
        "Cycles the telemetry queue dropped (oldest first) "
        "because the publisher thread fell behind (cumulative).",
    )


def _event_drops() -> Field:
    return Field("event_drops", "int", "-", "Lifecycle events the queue dropped (cumulative).")


_Q_ORDER = "[alpha, beta, gamma, qm_x, qm_y, q1..q7]"
_Y_ORDER = "[gamma, qm_x, qm_y, q1..q7]"

STATE_MSG = Message(
    STATE,
    "state",
    "every control cycle, decimated to `state_rate_hz` (controller time)",
    "The measured state, the targets, the reference accelerations and the commands of one "
    "control cycle.",
    (
        *_header(),
        Field(
            "t",
            "float",
            "s",
            "Controller time: seconds since the loop started (real "
            "time), or the plant's simulated time in lockstep.",
        ),
        Field("cycle", "int", "-", "Loop iteration counter."),
        Field(
            "state",
            "str",
            "-",
            "Lifecycle state: starting, waiting_for_sensors, running, fault, stopping.",
        ),
        Field("law", "str", "-", "Active mass law (pfl, com-only, pfl-pd, proposed)."),
        Field(
            "q",
            "float[]",
            "rad, m",
            f"Measured generalized coordinates {_Q_ORDER}: "
            "platform roll/pitch/yaw [rad], mass positions [m], arm joints [rad].",
            12,
        ),
        Field("qdot", "float[]", "rad/s, m/s", f"Their rates, same order {_Q_ORDER}.", 12),
        Field(
            "xc",
            "float[]",
            "m",
            "World x-y centre of mass relative to the suspension point [x_c, y_c].",
            2,
        ),
        Field("xc_dot", "float[]", "m/s", "Its rate.", 2),
        Field("phi", "float[]", "rad", "Platform tilt [alpha, beta] (q[0:2]).", 2),
        Field("phi_dot", "float[]", "rad/s", "Its rate (qdot[0:2]).", 2),
        Field("gamma_des", "float", "rad", "Yaw target."),
        Field("qr_des", "float[]", "rad", "Arm joint targets [q1..q7].", 7),
        Field(
            "qm_star",
            "float[]",
            "m",
            "Balancing mass position q_m* [qm_x, qm_y] the law drives the masses to.",
            2,
        ),
        Field(
            "y_ddot_ref",
            "float[]",
            "rad/s^2, m/s^2",
            f"Reference accelerations of the actuated coordinates {_Y_ORDER}.",
            10,
        ),
        Field(
            "u",
            "float[]",
            "N m, N",
            "Command sent [tau_yaw N m, f_mx N, f_my N, tau_1..7 N m]; zeros when not actuating.",
            10,
        ),
        Field("faults", "str[]", "-", "Active fault names (empty when healthy)."),
    ),
)

TIMING_MSG = Message(
    TIMING,
    "timing",
    "every 1/`timing_rate_hz` seconds (wall time)",
    "Loop period statistics over the last interval, from every cycle telemetry saw (cycles "
    "the queue dropped are missing from the statistics and counted in `drops`).",
    (
        *_header(),
        *_latest_cycle(),
        Field("interval", "float", "s", "Wall time covered by these statistics."),
        Field("cycles", "int", "-", "Cycles seen in the interval."),
        Field(
            "period_nominal",
            "float",
            "s",
            "Configured period 1/controller.rate_hz (NaN when unknown).",
        ),
        Field("period_min", "float", "s", "Shortest measured period (NaN when no cycle)."),
        Field("period_mean", "float", "s", "Mean measured period (NaN when no cycle)."),
        Field("period_max", "float", "s", "Longest measured period (NaN when no cycle)."),
        Field("period_std", "float", "s", "Standard deviation of the period (NaN when no cycle)."),
        Field(
            "compute_mean", "float", "s", "Mean time of read + update + write (NaN when no cycle)."
        ),
        Field("compute_max", "float", "s", "Longest read + update + write (NaN when no cycle)."),
        Field(
            "overruns", "int", "-", "Cycles whose work took longer than the period (cumulative)."
        ),
        Field("overruns_new", "int", "-", "Overruns during this interval."),
        Field(
            "deadline_misses",
            "int",
            "-",
            "Cycles that started later than one period after their deadline (cumulative).",
        ),
        Field("deadline_misses_new", "int", "-", "Deadline misses during this interval."),
        _drops(),
        Field("drops_new", "int", "-", "Drops during this interval."),
        _event_drops(),
    ),
)

LIFECYCLE_MSG = Message(
    LIFECYCLE,
    "lifecycle",
    "on every change of lifecycle state or faults, never decimated",
    "A change of lifecycle state or of the active faults.",
    (
        *_header(),
        Field("t", "float", "s", "Controller time of the change."),
        Field("state", "str", "-", "New lifecycle state."),
        Field("previous", "str", "-", "Previous lifecycle state."),
        Field("faults", "str[]", "-", "Active faults after the change."),
        Field("reason", "str", "-", "One line saying why."),
    ),
)

STATUS_MSG = Message(
    STATUS,
    "status",
    "every 1/`status_rate_hz` seconds, and as the answer of the queryable "
    "`hil/<platform_id>/status`",
    "The daemon's current status and the publisher's own counters.",
    (
        *_header(),
        Field("state", "str", "-", "Lifecycle state."),
        Field("law", "str", "-", "Active mass law (empty before the first cycle)."),
        Field("faults", "str[]", "-", "Active fault names."),
        Field(
            "counters",
            "map[str,int]",
            "-",
            "Cumulative counters of the daemon (bus "
            "statistics, saturations, rail guard steps, ...).",
        ),
        Field("uptime", "float", "s", "Time since the daemon (or its telemetry) started."),
        *_latest_cycle(),
        _drops(),
        _event_drops(),
        Field(
            "published",
            "map[str,int]",
            "-",
            "Messages published so far, per topic (state, timing, lifecycle, status).",
        ),
        Field("commands_enabled", "bool", "-", "Whether the command queryable is declared."),
        Field(
            "detail",
            "map",
            "-",
            "Every other entry of the daemon's status (free form).",
            optional=True,
        ),
    ),
)

CONFIG_MSG = Message(
    CONFIG,
    "config",
    "as the answer of the queryable `hil/<platform_id>/config`",
    "The active configuration of the daemon, as the TOML file's tables (secrets replaced by "
    "`<redacted>`).",
    (
        *_header(),
        Field("config", "map", "-", "Section name -> table, as in config/example.toml."),
    ),
)

SIGNED_MSG = Message(
    SIGNED,
    None,
    "the payload of a query on `hil/<platform_id>/command`, and of its reply",
    "An authenticated envelope: `body` is the MessagePack encoding of a `hil.command` (request) "
    "or `hil.command_reply` (answer); `hmac` is HMAC-SHA256(secret, body), the secret being "
    "the UTF-8 bytes of `telemetry.command_secret`.",
    (
        *_id_fields(),
        Field("body", "bytes", "-", "The signed bytes, exactly as they were encoded."),
        Field(
            "hmac",
            "bytes",
            "-",
            "HMAC-SHA256 of `body` with the shared secret (32 bytes); "
            "empty when the signer has no secret.",
        ),
    ),
)

COMMAND_MSG = Message(
    COMMAND,
    None,
    "inside a `hil.signed` envelope, as the query payload",
    "A request to the control loop.",
    (
        *_id_fields(),
        Field("platform", "str", "-", "Platform id the request is meant for (must match)."),
        Field("op", "str", "-", "`set_targets`, `stop` or `resume`."),
        Field(
            "timestamp",
            "float",
            "s",
            "UNIX time when the request was made; refused when "
            "it differs from the daemon's clock by more than the allowed skew (5 s).",
        ),
        Field(
            "nonce",
            "str",
            "-",
            "16 to 64 characters, unique per request (e.g. 32 hex "
            "digits of a random 128-bit number); a nonce seen before is refused.",
        ),
        Field(
            "qr_des",
            "float[]",
            "rad",
            "set_targets: new arm targets [q1..q7], finite and inside the joint limits.",
            7,
            optional=True,
        ),
        Field(
            "gamma_des",
            "float",
            "rad",
            "set_targets: new yaw target, finite, in [-pi, pi].",
            optional=True,
        ),
    ),
)

COMMAND_REPLY_MSG = Message(
    COMMAND_REPLY,
    None,
    "inside a `hil.signed` envelope, as the reply to a command query",
    "The outcome of a command.",
    (
        *_id_fields(),
        Field("platform", "str", "-", "Platform id of the daemon that answered."),
        Field("wall_time", "float", "s", "UNIX time of the answer."),
        Field("nonce", "str", "-", "The request's nonce (empty when it could not be read)."),
        Field("op", "str", "-", "The request's op (empty when it could not be read)."),
        Field("accepted", "bool", "-", "True when the control loop applied the command."),
        Field(
            "code",
            "str",
            "-",
            "accepted, malformed, unauthorised, replayed, rate_limited, "
            "invalid, rejected (by the loop), timeout or unavailable.",
        ),
        Field("reason", "str", "-", "One line saying why."),
    ),
)

#: Every message, by schema name.
MESSAGES: dict[str, Message] = {
    m.name: m
    for m in (
        STATE_MSG,
        TIMING_MSG,
        LIFECYCLE_MSG,
        STATUS_MSG,
        CONFIG_MSG,
        SIGNED_MSG,
        COMMAND_MSG,
        COMMAND_REPLY_MSG,
    )
}
#: The messages published (or answered) under ``hil/<platform_id>/<key>``.
TOPIC_MESSAGES: dict[str, Message] = {m.key: m for m in MESSAGES.values() if m.key is not None}


# ---- encoding ---------------------------------------------------------------------------


def encode(name: str, fields: Mapping[str, Any]) -> bytes:
    """MessagePack payload of message `name` with `fields` (``schema``/``version`` prepended).

    Parameters
    ----------
    name
        Schema name, e.g. `STATE`.
    fields
        The other entries; plain Python values (float, int, str, bool, bytes, list, dict).

    Returns
    -------
    bytes
        The payload. It is not validated here (the publisher builds it from typed data);
        `decode` validates.
    """
    if name not in MESSAGES:
        raise SchemaError(f"unknown schema {name!r}")
    obj = {"schema": name, "version": SCHEMA_VERSION, **fields}
    out: bytes = msgpack.packb(obj, use_bin_type=True, default=_fallback)
    return out


def _fallback(obj: Any) -> Any:
    """Encode what msgpack does not know: numpy scalars and arrays, tuples, others as str."""
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    return str(obj)


def decode(data: bytes | bytearray | memoryview, expected: str | None = None) -> dict[str, Any]:
    """Decode and validate one payload.

    Parameters
    ----------
    data
        The MessagePack bytes.
    expected
        Schema name the payload must have (None: any known schema).

    Returns
    -------
    dict
        The entries, validated (`validate`).

    Raises
    ------
    SchemaError
        Not MessagePack, not a map, unknown schema, other version, or a field that does not
        match; the message names the field.
    """
    if len(data) > MAX_PAYLOAD_BYTES:
        raise SchemaError(f"payload of {len(data)} bytes is larger than {MAX_PAYLOAD_BYTES}")
    try:
        obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise SchemaError(f"not a MessagePack payload ({type(exc).__name__})") from None
    return validate(obj, expected)


def validate(obj: Any, expected: str | None = None) -> dict[str, Any]:
    """Check a decoded payload against its schema.

    Parameters
    ----------
    obj
        The decoded payload (a map).
    expected
        Schema name it must have (None: any known schema).

    Returns
    -------
    dict
        A copy with numbers normalized (``float`` fields as float, arrays as lists); unknown
        fields are kept as they are.

    Raises
    ------
    SchemaError
        Naming the first field that does not match, as ``schema.field``.
    """
    if not isinstance(obj, dict):
        raise SchemaError(f"payload is a {type(obj).__name__}, not a map")
    name = obj.get("schema")
    if not isinstance(name, str):
        raise SchemaError("payload has no string 'schema' entry")
    if expected is not None and name != expected:
        raise SchemaError(f"payload is {name!r}, expected {expected!r}")
    msg = MESSAGES.get(name)
    if msg is None:
        raise SchemaError(f"unknown schema {name!r}")
    version = obj.get("version")
    if version != SCHEMA_VERSION or isinstance(version, bool):
        raise SchemaError(
            f"{name} version {version!r}: this decoder reads version {SCHEMA_VERSION}"
        )
    out = dict(obj)
    for f in msg.fields:
        where = f"{name}.{f.name}"
        if f.name not in obj:
            if f.optional:
                continue
            raise SchemaError(f"{where}: missing")
        out[f.name] = _check(obj[f.name], f, where)
    return out


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _check(v: Any, f: Field, where: str) -> Any:
    t = f.type
    if t == "float":
        if not _is_number(v):
            raise SchemaError(f"{where}: expected a number, got {type(v).__name__}")
        return float(v)
    if t == "int":
        if not isinstance(v, int) or isinstance(v, bool):
            raise SchemaError(f"{where}: expected an integer, got {type(v).__name__}")
        return v
    if t == "str":
        if not isinstance(v, str):
            raise SchemaError(f"{where}: expected a string, got {type(v).__name__}")
        return v
    if t == "bool":
        if not isinstance(v, bool):
            raise SchemaError(f"{where}: expected true or false, got {type(v).__name__}")
        return v
    if t == "bytes":
        if not isinstance(v, bytes):
            raise SchemaError(f"{where}: expected bytes, got {type(v).__name__}")
        return v
    if t in ("float[]", "str[]"):
        if not isinstance(v, list | tuple):
            raise SchemaError(f"{where}: expected an array, got {type(v).__name__}")
        if f.length is not None and len(v) != f.length:
            raise SchemaError(f"{where}: expected {f.length} elements, got {len(v)}")
        if t == "float[]":
            if all(type(x) is float for x in v):  # the usual case, checked fast
                return list(v)
            for i, x in enumerate(v):
                if not _is_number(x):
                    raise SchemaError(f"{where}[{i}]: expected a number, got {type(x).__name__}")
            return [float(x) for x in v]
        for i, x in enumerate(v):
            if not isinstance(x, str):
                raise SchemaError(f"{where}[{i}]: expected a string, got {type(x).__name__}")
        return list(v)
    # maps
    if not isinstance(v, dict):
        raise SchemaError(f"{where}: expected a map, got {type(v).__name__}")
    for k, x in v.items():
        if not isinstance(k, str):
            raise SchemaError(f"{where}: map key {k!r} is not a string")
        if t == "map[str,int]" and (not isinstance(x, int) or isinstance(x, bool)):
            raise SchemaError(f"{where}[{k!r}]: expected an integer, got {type(x).__name__}")
    return dict(v)


# ---- JSON (MCAP recordings) --------------------------------------------------------------


def to_json(obj: Any) -> Any:
    """A JSON-ready copy of a decoded payload: NaN and infinities become null, bytes hex."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): to_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_json(v) for v in obj]
    if isinstance(obj, bytes):
        return obj.hex()
    return obj


def from_json(obj: Any, expected: str | None = None) -> dict[str, Any]:
    """Inverse of `to_json` for a payload of a known schema: null floats become NaN; validated.

    Raises
    ------
    SchemaError
        As `validate`.
    """
    if not isinstance(obj, dict) or not isinstance(obj.get("schema"), str):
        raise SchemaError("JSON message is not a map with a 'schema' entry")
    msg = MESSAGES.get(obj["schema"])
    if msg is None:
        raise SchemaError(f"unknown schema {obj['schema']!r}")
    out = dict(obj)
    for f in msg.fields:
        v = out.get(f.name)
        if f.type == "float" and v is None and f.name in out:
            out[f.name] = math.nan
        elif f.type == "float[]" and isinstance(v, list):
            out[f.name] = [math.nan if x is None else x for x in v]
    return validate(out, expected)


def _json_type(f: Field) -> dict[str, Any]:
    number: dict[str, Any] = {"type": ["number", "null"]}
    t = f.type
    spec: dict[str, Any]
    if t == "float":
        spec = dict(number)
    elif t == "int":
        spec = {"type": "integer"}
    elif t == "str":
        spec = {"type": "string"}
    elif t == "bool":
        spec = {"type": "boolean"}
    elif t == "bytes":
        spec = {"type": "string", "contentEncoding": "base16"}
    elif t in ("float[]", "str[]"):
        spec = {"type": "array", "items": number if t == "float[]" else {"type": "string"}}
        if f.length is not None:
            spec["minItems"] = spec["maxItems"] = f.length
    elif t == "map[str,int]":
        spec = {"type": "object", "additionalProperties": {"type": "integer"}}
    else:
        spec = {"type": "object"}
    spec["description"] = f"{f.doc} [{f.unit}]" if f.unit != "-" else f.doc
    return spec


def json_schema(name: str) -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of message `name` as recorded in MCAP (null = NaN)."""
    msg = MESSAGES[name]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": f"{msg.name}/{SCHEMA_VERSION}",
        "title": msg.name,
        "description": msg.doc,
        "type": "object",
        "properties": {f.name: _json_type(f) for f in msg.fields},
        "required": [f.name for f in msg.fields if not f.optional],
    }


# ---- documentation ----------------------------------------------------------------------

DOC_BEGIN = "<!-- schema:begin (generated by python -m hil.telemetry.schema; do not edit) -->"
DOC_END = "<!-- schema:end -->"


def markdown() -> str:
    """The Markdown tables of every message (the generated part of docs/telemetry.md)."""
    lines = [
        f"Schema version: **{SCHEMA_VERSION}**. Encoding: `{MEDIA_TYPE}` "
        "(MessagePack map, string keys).",
        "",
    ]
    for msg in MESSAGES.values():
        where = f"`hil/<platform_id>/{msg.key}`" if msg.key else "command channel"
        lines += [
            f"### `{msg.name}`",
            "",
            f"{msg.doc}",
            "",
            f"- Where: {where}.",
            f"- When: {msg.how}.",
            f"- zenoh encoding: `{msg.zenoh_encoding}`",
            "",
            "| field | type | unit | meaning |",
            "|---|---|---|---|",
        ]
        for f in msg.fields:
            tp = f.type if f.length is None else f"{f.type[:-2]}[{f.length}]"
            opt = " (optional)" if f.optional else ""
            doc = f.doc.replace("|", "\\|")
            lines.append(f"| `{f.name}` | {tp}{opt} | {f.unit} | {doc} |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def update_doc(path: str | Path) -> bool:
    """Rewrite the generated block of `path` between `DOC_BEGIN` and `DOC_END`.

    Returns
    -------
    bool
        True when the file changed.
    """
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    head, sep, rest = text.partition(DOC_BEGIN)
    _, sep2, tail = rest.partition(DOC_END)
    if not sep or not sep2:
        raise SchemaError(f"{p}: no {DOC_BEGIN!r} ... {DOC_END!r} block")
    new = f"{head}{DOC_BEGIN}\n\n{markdown()}\n{DOC_END}{tail}"
    if new != text:
        p.write_text(new, encoding="utf-8")
        return True
    return False


def _main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "--update":
        changed = update_doc(argv[1])
        print(f"{argv[1]}: {'updated' if changed else 'up to date'}")
        return 0
    if argv:
        print("usage: python -m hil.telemetry.schema [--update docs/telemetry.md]", file=sys.stderr)
        return 2
    sys.stdout.write(markdown())
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_main(sys.argv[1:]))
