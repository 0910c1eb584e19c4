"""Recordings of the telemetry stream: MCAP files (JSON + JSON Schema), CSV export, plot input.

Why JSON in MCAP: Foxglove (and ``mcap``'s own tools) open JSON messages described by a JSON
Schema without any plugin, and a recording then stays readable in ten years by anything that
reads JSON. The schemas are generated from the message structs (`hil.telemetry.schema_doc`), so
a recording carries its own documentation. JSON has no NaN: non-finite numbers are recorded as
``null`` (and read back as NaN). Each zenoh key expression is one channel
(``hil/<platform_id>/state``, ...); the log time is when the recorder received the sample, the
publish time the daemon's ``wall_time``.

The daemon's configuration (the ``hil.config`` answer's ``config``: exactly the daemon's
``config_dict()``) is the MCAP metadata record ``hil.config``. MCAP metadata values are strings,
so the tables are flattened (`flatten_config`): one entry per leaf, its key the dotted path
(``controller.rate_hz``), its value the leaf's JSON (``200.0``, ``"platform1"``, ``[1, 2]``; an
empty table ``{}``). Recordings made before this (one entry ``json``) still read.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import msgspec
import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer

from hil.analysis import RunTargets
from hil.telemetry.errors import SchemaError, TelemetryError
from hil.telemetry.messages import (
    LIFECYCLE,
    MESSAGES,
    SCHEMA_VERSION,
    STATE,
    STATUS,
    TIMING,
    Message,
    State,
)
from hil.telemetry.schema import from_json, to_json
from hil.telemetry.schema_doc import json_schema
from sim_bridge.truth_log import (
    LOG_COLUMNS,
    Q_COLUMNS,
    QDOT_COLUMNS,
    U_COLUMNS,
    StateLog,
    StateLogWriter,
)

#: The schemas recorded (one channel per topic).
RECORDED: tuple[str, ...] = (STATE, TIMING, LIFECYCLE, STATUS)
MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = "hil-telemetry"


def is_mcap(path: str | Path) -> bool:
    """Whether `path` starts with the MCAP magic bytes."""
    try:
        with Path(path).open("rb") as fh:
            return fh.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False


def flatten_config(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """`config` as MCAP metadata: dotted path of each leaf -> the leaf's JSON.

    Parameters
    ----------
    config
        Section name -> table (nested tables allowed).
    prefix
        Path of `config` itself (``""`` at the top).

    Returns
    -------
    dict
        E.g. ``{"controller.rate_hz": "200.0", "telemetry.listen": '["tcp/127.0.0.1:7447"]'}``;
        an empty table is one entry ``"{}"``; NaN is ``null``.
    """
    out: dict[str, str] = {}
    for key, value in config.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(flatten_config(value, path + "."))
        else:
            out[path] = msgspec.json.encode(value, enc_hook=str).decode("utf-8")
    return out


def unflatten_config(flat: Mapping[str, str]) -> dict[str, Any]:
    """Inverse of `flatten_config`.

    Raises
    ------
    ValueError
        A value is not JSON, or a path is both a leaf and a table.
    """
    out: dict[str, Any] = {}
    for path, text in flat.items():
        *tables, leaf = path.split(".")
        node = out
        for name in tables:
            child = node.setdefault(name, {})
            if not isinstance(child, dict):
                raise ValueError(f"{path}: {name} is both a value and a table")
            node = child
        try:
            node[leaf] = msgspec.json.decode(text)
        except msgspec.DecodeError as exc:
            raise ValueError(f"{path}: {exc}") from None
    return out


def _read_config(entry: Mapping[str, str] | None) -> dict[str, Any] | None:
    """The configuration of a ``hil.config`` metadata record (None when absent or unreadable)."""
    if not entry:
        return None
    try:
        if set(entry) == {"json"}:  # recordings made before the flattened form
            loaded = json.loads(entry["json"])
            return loaded if isinstance(loaded, dict) else None
        return unflatten_config(entry)
    except ValueError:
        return None


class McapRecorder:
    """Writes decoded telemetry messages to an MCAP file; a context manager.

    Parameters
    ----------
    path
        Output file (its folder is created).
    platform_id
        The platform recorded (stored as metadata ``hil.recording``).
    metadata
        More ``hil.recording`` entries (e.g. the endpoints).
    """

    def __init__(
        self, path: str | Path, platform_id: str, metadata: Mapping[str, str] | None = None
    ) -> None:
        self.path = Path(path)
        self.platform_id = platform_id
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = self.path.open("wb")
        except OSError as exc:
            raise TelemetryError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        self._writer = Writer(self._fh)
        self._writer.start(profile=PROFILE, library=f"pendulum-hil telemetry v{SCHEMA_VERSION}")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.counts: dict[str, int] = {name: 0 for name in RECORDED}
        self._closed = False
        self._writer.add_metadata(
            "hil.recording",
            {
                "platform": platform_id,
                "schema_version": str(SCHEMA_VERSION),
                **dict(metadata or {}),
            },
        )

    def add_config(self, config: Mapping[str, Any]) -> None:
        """Store the daemon's active configuration (the ``hil.config`` answer's ``config``) as
        it is: metadata ``hil.config``, flattened (`flatten_config`)."""
        self._writer.add_metadata("hil.config", flatten_config(config))

    def _channel(self, topic: str, name: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._writer.register_schema(
                    name=name,
                    encoding="jsonschema",
                    data=json.dumps(json_schema(MESSAGES[name])).encode("utf-8"),
                )
                self._schemas[name] = sid
            ch = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = ch
        return ch

    def write_encoded(
        self,
        topic: str,
        schema: tuple[str, str, bytes],
        message_encoding: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int,
        sequence: int = 0,
    ) -> None:
        """Record one message encoded elsewhere, on a channel of its own schema.

        For channels that are not telemetry messages (the Foxglove scene, in protobuf):
        `read_recording` reads the ``json`` channels only, so it passes these by.

        Parameters
        ----------
        topic
            The channel's topic (one schema per topic).
        schema
            (name, encoding, data) of the schema, e.g. ``("foxglove.SceneUpdate", "protobuf",
            <FileDescriptorSet>)``.
        message_encoding
            E.g. ``protobuf``.
        data
            The encoded message.
        log_time_ns, publish_time_ns
            Receive time and the daemon's time [ns, UNIX].
        sequence
            The message's sequence number.
        """
        ch = self._channels.get(topic)
        if ch is None:
            name, encoding, schema_data = schema
            sid = self._writer.register_schema(name=name, encoding=encoding, data=schema_data)
            ch = self._writer.register_channel(
                topic=topic, message_encoding=message_encoding, schema_id=sid
            )
            self._channels[topic] = ch
        self._writer.add_message(
            channel_id=ch,
            log_time=log_time_ns,
            publish_time=publish_time_ns,
            sequence=sequence & 0xFFFFFFFF,
            data=data,
        )

    def write(self, topic: str, msg: Message, log_time_ns: int) -> None:
        """Record one validated message.

        Parameters
        ----------
        topic
            The key expression it came on.
        msg
            The decoded message (kinds other than `RECORDED` are skipped).
        log_time_ns
            When it was received [ns, UNIX].
        """
        name = msg.schema
        if name not in self.counts:
            return
        wall = getattr(msg, "wall_time", math.nan)
        publish_ns = int(wall * 1e9) if math.isfinite(wall) else log_time_ns
        self._writer.add_message(
            channel_id=self._channel(topic, name),
            log_time=log_time_ns,
            publish_time=publish_ns,
            sequence=int(getattr(msg, "seq", 0)) & 0xFFFFFFFF,
            data=to_json(msg),
        )
        self.counts[name] += 1

    def close(self) -> None:
        """Write the summary and close the file."""
        if not self._closed:
            self._closed = True
            finish: Any = self._writer.finish  # untyped in mcap
            finish()
            self._fh.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


@dataclass(frozen=True)
class Recording:
    """A recording read back.

    Attributes
    ----------
    path
        The file.
    platform
        Platform id (from the metadata, else the first message).
    messages
        Validated messages per schema name, in log-time order.
    config
        The daemon's configuration, when it was recorded.
    invalid
        Messages that did not match the schema (skipped).
    metadata
        The MCAP metadata records, by name.
    """

    path: Path
    platform: str
    messages: dict[str, list[Message]]
    config: dict[str, Any] | None = None
    invalid: int = 0
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def states(self) -> list[State]:
        """The ``hil.state`` messages."""
        return [m for m in self.messages.get(STATE, []) if isinstance(m, State)]

    def state_log(self) -> StateLog:
        """The states as a `StateLog` with the ``log.csv`` columns (`LOG_COLUMNS`)."""
        states = self.states
        n = len(states)
        cols: dict[str, np.ndarray] = {}
        cols["t"] = np.array([s.t for s in states], dtype=float)
        q = np.array([s.q for s in states], dtype=float).reshape(n, len(Q_COLUMNS))
        qd = np.array([s.qdot for s in states], dtype=float).reshape(n, len(QDOT_COLUMNS))
        xc = np.array([s.xc for s in states], dtype=float).reshape(n, 2)
        u = np.array([s.u for s in states], dtype=float).reshape(n, len(U_COLUMNS))
        for i, name in enumerate(Q_COLUMNS):
            cols[name] = q[:, i].copy()
        cols["xc"], cols["yc"] = xc[:, 0].copy(), xc[:, 1].copy()
        for i, name in enumerate(QDOT_COLUMNS):
            cols[name] = qd[:, i].copy()
        for i, name in enumerate(U_COLUMNS):
            cols[name] = u[:, i].copy()
        return StateLog({name: cols[name] for name in LOG_COLUMNS})

    def targets(self) -> RunTargets | None:
        """The targets of the last state (None without states)."""
        states = self.states
        if not states:
            return None
        last = states[-1]
        return RunTargets(
            gamma_des=float(last.gamma_des),
            qr_des=np.array(last.qr_des, dtype=float),
            qm_star=np.array(last.qm_star, dtype=float),
        )

    @property
    def law(self) -> str:
        """The law of the last state ('' without states)."""
        states = self.states
        return states[-1].law if states else ""


def read_recording(path: str | Path) -> Recording:
    """Read an MCAP recording made by `McapRecorder` (or any with the same JSON channels).

    Raises
    ------
    TelemetryError
        The file cannot be read or is not MCAP.
    """
    p = Path(path)
    if not is_mcap(p):
        raise TelemetryError(f"{p}: not an MCAP file")
    messages: dict[str, list[Message]] = {}
    invalid = 0
    metadata: dict[str, dict[str, str]] = {}
    try:
        with p.open("rb") as fh:
            reader = make_reader(fh)
            for schema, channel, message in reader.iter_messages():
                if channel.message_encoding != "json" or schema is None:
                    continue
                try:
                    msg = from_json(message.data)
                except SchemaError:
                    invalid += 1
                    continue
                messages.setdefault(msg.schema, []).append(msg)
            for md in reader.iter_metadata():
                metadata[md.name] = dict(md.metadata)
    except TelemetryError:
        raise
    except Exception as exc:  # mcap raises its own error types, and struct/EOF errors
        raise TelemetryError(f"{p}: unreadable MCAP ({type(exc).__name__}: {exc})") from None
    config = _read_config(metadata.get("hil.config"))
    platform = metadata.get("hil.recording", {}).get("platform", "")
    if not platform:
        for msgs in messages.values():
            if msgs:
                platform = str(getattr(msgs[0], "platform", ""))
                break
    return Recording(p, platform, messages, config, invalid, metadata)


def export_csv(recording: Recording, csv_path: str | Path) -> int:
    """Write the recording's states as a ``log.csv`` file (`sim_bridge.truth_log` format).

    Returns
    -------
    int
        Rows written.
    """
    log = recording.state_log()
    try:
        writer = StateLogWriter(csv_path)
    except OSError as exc:
        raise TelemetryError(f"cannot write {csv_path}: {exc.strerror or exc}") from None
    with writer:
        q = log.stack(Q_COLUMNS)
        qd = log.stack(QDOT_COLUMNS)
        xc = log.stack(("xc", "yc"))
        u = log.stack(U_COLUMNS)
        for i in range(len(log)):
            writer.write(float(log.t[i]), q[i], qd[i], xc[i], u[i])
    return writer.rows
