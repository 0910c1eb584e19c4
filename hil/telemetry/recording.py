"""Recordings of the telemetry stream: MCAP files (JSON + JSON Schema), CSV export, plot input.

Why JSON in MCAP: Foxglove (and ``mcap``'s own tools) open JSON messages described by a JSON
Schema without any plugin, and a recording then stays readable in ten years by anything that
reads JSON. The schemas are generated from `hil.telemetry.schema`, so a recording carries its
own documentation. JSON has no NaN: non-finite numbers are recorded as ``null`` (and read back
as NaN). Each zenoh key expression is one channel (``hil/<platform_id>/state``, ...); the log
time is when the recorder received the sample, the publish time the daemon's ``wall_time``.
The daemon's configuration is stored as MCAP metadata ``hil.config`` (entry ``json``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer

from hil.analysis import RunTargets
from hil.telemetry.errors import SchemaError, TelemetryError
from hil.telemetry.schema import (
    LIFECYCLE,
    SCHEMA_VERSION,
    STATE,
    STATUS,
    TIMING,
    from_json,
    json_schema,
    to_json,
)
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


class McapRecorder:
    """Writes decoded telemetry payloads to an MCAP file; a context manager.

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
        """Store the daemon's active configuration (``hil.config`` payload's ``config``)."""
        self._writer.add_metadata("hil.config", {"json": json.dumps(to_json(dict(config)))})

    def _channel(self, topic: str, name: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._writer.register_schema(
                    name=name,
                    encoding="jsonschema",
                    data=json.dumps(json_schema(name)).encode("utf-8"),
                )
                self._schemas[name] = sid
            ch = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = ch
        return ch

    def write(self, topic: str, msg: Mapping[str, Any], log_time_ns: int) -> None:
        """Record one validated payload.

        Parameters
        ----------
        topic
            The key expression it came on.
        msg
            The decoded payload (``schema`` one of `RECORDED`).
        log_time_ns
            When it was received [ns, UNIX].
        """
        name = str(msg["schema"])
        if name not in self.counts:
            return
        wall = msg.get("wall_time")
        publish_ns = (
            int(wall * 1e9) if isinstance(wall, float) and math.isfinite(wall) else log_time_ns
        )
        seq = msg.get("seq", 0)
        self._writer.add_message(
            channel_id=self._channel(topic, name),
            log_time=log_time_ns,
            publish_time=publish_ns,
            sequence=seq & 0xFFFFFFFF if isinstance(seq, int) else 0,
            data=json.dumps(to_json(dict(msg)), separators=(",", ":")).encode("utf-8"),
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
        Validated payloads per schema name, in log-time order.
    config
        The daemon's configuration, when it was recorded.
    invalid
        Messages that did not match the schema (skipped).
    """

    path: Path
    platform: str
    messages: dict[str, list[dict[str, Any]]]
    config: dict[str, Any] | None = None
    invalid: int = 0
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def states(self) -> list[dict[str, Any]]:
        """The ``hil.state`` payloads."""
        return self.messages.get(STATE, [])

    def state_log(self) -> StateLog:
        """The states as a `StateLog` with the ``log.csv`` columns (`LOG_COLUMNS`)."""
        states = self.states
        n = len(states)
        cols: dict[str, np.ndarray] = {}
        cols["t"] = np.array([s["t"] for s in states], dtype=float)
        q = np.array([s["q"] for s in states], dtype=float).reshape(n, len(Q_COLUMNS))
        qd = np.array([s["qdot"] for s in states], dtype=float).reshape(n, len(QDOT_COLUMNS))
        xc = np.array([s["xc"] for s in states], dtype=float).reshape(n, 2)
        u = np.array([s["u"] for s in states], dtype=float).reshape(n, len(U_COLUMNS))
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
        if not self.states:
            return None
        last = self.states[-1]
        return RunTargets(
            gamma_des=float(last["gamma_des"]),
            qr_des=np.array(last["qr_des"], dtype=float),
            qm_star=np.array(last["qm_star"], dtype=float),
        )

    @property
    def law(self) -> str:
        """The law of the last state ('' without states)."""
        return str(self.states[-1]["law"]) if self.states else ""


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
    messages: dict[str, list[dict[str, Any]]] = {}
    invalid = 0
    metadata: dict[str, dict[str, str]] = {}
    try:
        with p.open("rb") as fh:
            reader = make_reader(fh)
            for schema, channel, message in reader.iter_messages():
                if channel.message_encoding != "json" or schema is None:
                    continue
                try:
                    msg = from_json(json.loads(message.data))
                except (SchemaError, ValueError):
                    invalid += 1
                    continue
                messages.setdefault(msg["schema"], []).append(msg)
            for md in reader.iter_metadata():
                metadata[md.name] = dict(md.metadata)
    except TelemetryError:
        raise
    except Exception as exc:  # mcap raises its own error types, and struct/EOF errors
        raise TelemetryError(f"{p}: unreadable MCAP ({type(exc).__name__}: {exc})") from None
    config = None
    if "hil.config" in metadata and "json" in metadata["hil.config"]:
        try:
            loaded = json.loads(metadata["hil.config"]["json"])
            config = loaded if isinstance(loaded, dict) else None
        except ValueError:
            config = None
    platform = metadata.get("hil.recording", {}).get("platform", "")
    if not platform:
        for msgs in messages.values():
            if msgs:
                platform = str(msgs[0].get("platform", ""))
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
