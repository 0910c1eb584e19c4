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

Surviving a kill. While it records, `McapRecorder` writes unchunked (every record goes to the
file as it comes, nothing waits in an in-memory chunk) and flushes and fsyncs the file every
`SYNC_INTERVAL_S`, so a SIGKILL or a power cut loses at most about that much. A file that was
never finished has no summary and no footer, which mcap's `make_reader` needs; `recover`
reads it record by record (mcap's `StreamReader`) up to the first damaged or missing record
and rewrites what it read as a complete file. A clean stop finishes the file and compacts it
the same way (`rewrite`) into zstd chunks with their indexes: the small, indexed file Foxglove
opens quickly; the rewrite goes to a temporary file that replaces the recording only once it is
complete, so a kill during it leaves the finished unchunked file.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Iterator, Mapping
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, DataEnd, Footer, Header, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from description.state_log import (
    LOG_COLUMNS,
    Q_COLUMNS,
    QDOT_COLUMNS,
    U_COLUMNS,
    RunTargets,
    StateLog,
    StateLogWriter,
)
from drivers.closing import Closing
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

#: The schemas recorded (one channel per topic).
RECORDED: tuple[str, ...] = (STATE, TIMING, LIFECYCLE, STATUS)
MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = "hil-telemetry"
#: How often a recording in progress is flushed and fsynced: what a power cut may lose [s].
SYNC_INTERVAL_S = 1.0
#: The recorder's write buffer [bytes]: what a SIGKILL may lose (a few states); the kernel
#: has everything before it.
WRITE_BUFFER = 8192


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


def _fsync_dir(path: Path) -> None:
    """Make `path`'s entry in its folder durable (a power cut then keeps the file)."""
    try:
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on a folder; the data itself is synced
    finally:
        os.close(fd)


class McapRecorder(Closing):
    """Writes decoded telemetry messages to an MCAP file; a context manager.

    Every record goes to the file as it is written (no chunking), and the file is flushed and
    fsynced at least every `sync_interval_s` (on the next `write` or `tick`), so a process
    killed while recording leaves a file that `recover` turns into a complete one, short of
    at most that interval. `close` finishes the file and compacts it (`rewrite`: zstd chunks,
    indexed).

    Parameters
    ----------
    path
        Output file (its folder is created).
    platform_id
        The platform recorded (stored as metadata ``hil.recording``).
    metadata
        More ``hil.recording`` entries (e.g. the endpoints).
    sync_interval_s
        Longest time between two fsyncs of the file while recording [s].
    """

    def __init__(
        self,
        path: str | Path,
        platform_id: str,
        metadata: Mapping[str, str] | None = None,
        sync_interval_s: float = SYNC_INTERVAL_S,
    ) -> None:
        if not sync_interval_s > 0:
            raise ValueError("sync_interval_s must be positive")
        self.path = Path(path)
        self.platform_id = platform_id
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = self.path.open("wb", buffering=WRITE_BUFFER)
        except OSError as exc:
            raise TelemetryError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        self._writer = Writer(self._fh, use_chunking=False, compression=CompressionType.NONE)
        self._writer.start(profile=PROFILE, library=f"pendulum-hil telemetry v{SCHEMA_VERSION}")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.counts: dict[str, int] = {name: 0 for name in RECORDED}
        self._closed = False
        self._sync_interval = sync_interval_s
        self.syncs = 0
        self._writer.add_metadata(
            "hil.recording",
            {
                "platform": platform_id,
                "schema_version": str(SCHEMA_VERSION),
                **dict(metadata or {}),
            },
        )
        self.sync()
        _fsync_dir(self.path)

    def sync(self) -> None:
        """Flush what was written to the file and fsync it (it then survives a power cut)."""
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._last_sync = time.monotonic()
        self.syncs += 1

    def tick(self) -> None:
        """`sync` when the last one is `sync_interval_s` old (call it while idle too)."""
        if time.monotonic() - self._last_sync >= self._sync_interval:
            self.sync()

    def add_config(self, config: Mapping[str, Any]) -> None:
        """Store the daemon's active configuration (the ``hil.config`` answer's ``config``) as
        it is: metadata ``hil.config``, flattened (`flatten_config`)."""
        self._writer.add_metadata("hil.config", flatten_config(config))
        self.sync()  # asked for once: worth keeping at once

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
        self.tick()

    def close(self, compact: bool = True) -> RewriteReport | None:
        """Write the summary, close the file and (with `compact`) compact it.

        Returns
        -------
        RewriteReport or None
            The compaction's report (None without it, or when it failed: the finished
            unchunked file is then kept, complete).
        """
        if self._closed:
            return None
        self._closed = True
        finish: Any = self._writer.finish  # untyped in mcap
        finish()
        self.sync()
        self._fh.close()
        if not compact:
            return None
        tmp = self.path.with_name(f".{self.path.name}.compacting")
        try:
            report = rewrite(self.path, tmp)
            if not report.complete:  # cannot happen to a file just finished; keep it as it is
                tmp.unlink(missing_ok=True)
                return None
            os.replace(tmp, self.path)
            _fsync_dir(self.path)
        except (OSError, TelemetryError):
            tmp.unlink(missing_ok=True)
            return None
        return report


@dataclass
class _Salvage:
    """How far a record-by-record read of an MCAP file got."""

    size: int
    good_bytes: int = 0
    complete: bool = False
    error: str = ""


def _salvaged_records(fh: Any, state: _Salvage) -> Iterator[Any]:
    """The records of an MCAP file in order, up to its data end or its first damaged record.

    Parameters
    ----------
    fh
        The file, at its start (binary, seekable).
    state
        Filled in as the read goes: bytes read up to the end of the last whole record, whether
        the data section ended properly, and what stopped the read otherwise.
    """
    # a record longer than the file is damage; the limit keeps such a length from being
    # allocated
    records = StreamReader(fh, record_size_limit=max(state.size, 1)).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            state.complete = True
            return
        except Exception as exc:  # mcap's EndOfFile and own errors, short struct reads, ...
            if state.good_bytes >= state.size:
                state.error = "the file ends before its data end (never finished)"
            elif isinstance(exc, EndOfFile) or fh.tell() >= state.size:
                state.error = f"the file ends inside a record at byte {state.good_bytes}"
            else:
                detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                state.error = f"damaged record at byte {state.good_bytes} ({detail})"
            return
        state.good_bytes = fh.tell()
        if isinstance(record, DataEnd | Footer):
            state.complete = True
            return
        yield record


def _is_json(data: bytes) -> bool:
    try:
        msgspec.json.decode(data)
    except msgspec.DecodeError:
        return False
    return True


@dataclass(frozen=True)
class RewriteReport:
    """What `rewrite` (and `recover`) read and wrote.

    Attributes
    ----------
    messages
        Messages written.
    per_topic
        Messages written, by channel topic.
    first_ns, last_ns
        Smallest and largest log time of those messages [ns, UNIX]; 0 without messages.
    metadata
        Metadata records written.
    dropped
        Messages left out because their data is not what their channel says (JSON that does
        not parse: a write torn by a power cut).
    complete
        Whether the source file's data section ended properly (False: it was cut short or
        damaged, and `reason` says how).
    good_bytes, size
        Bytes of the source read up to the end of its last whole record, and its size.
    reason
        Why the read stopped early ('' when `complete`).
    """

    messages: int
    per_topic: dict[str, int]
    first_ns: int
    last_ns: int
    metadata: int
    dropped: int
    complete: bool
    good_bytes: int
    size: int
    reason: str

    @property
    def span_s(self) -> float:
        """Log time from the first to the last message [s]."""
        return (self.last_ns - self.first_ns) / 1e9 if self.messages else 0.0


def rewrite(src: str | Path, dst: str | Path) -> RewriteReport:
    """Read `src` record by record and write what it holds to `dst` as a complete MCAP file.

    Reads with mcap's `StreamReader` up to the data end, or up to the first damaged or cut
    record (a file whose writer was killed), and writes the header, schemas, channels,
    messages, metadata and attachments read, in their order, with mcap's `Writer` (zstd
    chunks, indexes and summary). Records after the first damage are not read: past a damaged
    length nothing says where the next record starts. A message of a ``json`` channel whose
    data does not parse (a frame written whole, its data not: a torn write) is left out and
    counted.

    Parameters
    ----------
    src
        An MCAP file, finished or not.
    dst
        The file to write (replaced).

    Raises
    ------
    TelemetryError
        `src` cannot be read or is not MCAP (no magic, no header); `dst` cannot be written.
    """
    src, dst = Path(src), Path(dst)
    if not is_mcap(src):
        raise TelemetryError(f"{src}: not an MCAP file")
    try:
        fin = src.open("rb")
    except OSError as exc:
        raise TelemetryError(f"cannot read {src}: {exc.strerror or exc}") from None
    with fin:
        state = _Salvage(size=os.fstat(fin.fileno()).st_size)
        records = _salvaged_records(fin, state)
        header = next(records, None)
        if not isinstance(header, Header):
            raise TelemetryError(f"{src}: no MCAP header")
        try:
            fout = dst.open("wb")
        except OSError as exc:
            raise TelemetryError(f"cannot write {dst}: {exc.strerror or exc}") from None
        with fout:
            writer = Writer(fout, compression=CompressionType.ZSTD)
            writer.start(profile=header.profile, library=header.library)
            copy = _RecordCopy(writer)
            for record in records:
                copy.add(record)
            finish: Any = writer.finish  # untyped in mcap
            finish()
            fout.flush()
            os.fsync(fout.fileno())
    return RewriteReport(
        messages=copy.messages,
        per_topic=copy.per_topic,
        first_ns=copy.first_ns,
        last_ns=copy.last_ns,
        metadata=copy.metadata,
        dropped=copy.dropped,
        complete=state.complete,
        good_bytes=state.good_bytes,
        size=state.size,
        reason=state.error,
    )


class _RecordCopy:
    """Writes the records read from one MCAP file to a `Writer`, its ids mapped, and counts.

    A message of a ``json`` channel whose data does not parse (a torn write) is left out and
    counted in `dropped`; records of unknown schemas or channels are left out.
    """

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self.messages = self.metadata = self.dropped = 0
        self.first_ns = self.last_ns = 0  # log times of the first and last message [ns]
        self.per_topic: dict[str, int] = {}
        self._schemas: dict[int, int] = {0: 0}
        self._channels: dict[int, tuple[int, str]] = {}
        self._json_channels: set[int] = set()

    def add(self, record: Any) -> None:
        """Copy one record (header and footer records are not copied)."""
        writer = self.writer
        if isinstance(record, Schema):
            self._schemas[record.id] = writer.register_schema(
                name=record.name, encoding=record.encoding, data=record.data
            )
        elif isinstance(record, Channel) and record.schema_id in self._schemas:
            if record.message_encoding == "json":
                self._json_channels.add(record.id)
            self._channels[record.id] = (
                writer.register_channel(
                    topic=record.topic,
                    message_encoding=record.message_encoding,
                    schema_id=self._schemas[record.schema_id],
                    metadata=dict(record.metadata),
                ),
                record.topic,
            )
        elif isinstance(record, McapMessage) and record.channel_id in self._channels:
            self._message(record)
        elif isinstance(record, Metadata):
            writer.add_metadata(record.name, dict(record.metadata))
            self.metadata += 1
        elif isinstance(record, Attachment):
            writer.add_attachment(
                create_time=record.create_time,
                log_time=record.log_time,
                name=record.name,
                media_type=record.media_type,
                data=record.data,
            )

    def _message(self, record: McapMessage) -> None:
        cid, topic = self._channels[record.channel_id]
        if record.channel_id in self._json_channels and not _is_json(record.data):
            self.dropped += 1  # a torn write: the record's frame is whole, its data not
            return
        self.writer.add_message(
            channel_id=cid,
            log_time=record.log_time,
            data=record.data,
            publish_time=record.publish_time,
            sequence=record.sequence,
        )
        n = self.messages
        self.first_ns = record.log_time if n == 0 else min(self.first_ns, record.log_time)
        self.last_ns = max(self.last_ns, record.log_time)
        self.messages = n + 1
        self.per_topic[topic] = self.per_topic.get(topic, 0) + 1


def recover(src: str | Path, dst: str | Path) -> RewriteReport:
    """Repair a recording whose writer was killed: `rewrite` it into a complete file.

    Parameters
    ----------
    src
        The recording, cut short or whole.
    dst
        The complete file to write; must not be `src`.

    Raises
    ------
    TelemetryError
        As `rewrite`, or `dst` is `src`.
    """
    src, dst = Path(src), Path(dst)
    if dst.exists() and src.exists() and dst.samefile(src):
        raise TelemetryError(f"{dst}: the recovered file must not replace {src}")
    return rewrite(src, dst)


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
    damaged
        Empty for a complete file; else why the file could only be read up to some record (a
        recorder killed while writing): what came before it is here, `recover` rewrites it.
    """

    path: Path
    platform: str
    messages: dict[str, list[Message]]
    config: dict[str, Any] | None = None
    invalid: int = 0
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    damaged: str = ""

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

    A complete file is read with mcap's `make_reader`; one that is not (no footer: its writer
    was killed) is read record by record up to its first damaged record, and the result says
    so (`Recording.damaged`).

    Raises
    ------
    TelemetryError
        The file cannot be read or is not MCAP.
    """
    p = Path(path)
    if not is_mcap(p):
        raise TelemetryError(f"{p}: not an MCAP file")
    try:
        messages, invalid, metadata = _read_complete(p)
        damaged = ""
    except Exception as exc:  # mcap raises its own error types, and struct/EOF errors
        try:
            messages, invalid, metadata, damaged = _read_salvaged(p)
        except OSError:
            raise TelemetryError(f"{p}: unreadable MCAP ({type(exc).__name__}: {exc})") from None
    config = _read_config(metadata.get("hil.config"))
    platform = metadata.get("hil.recording", {}).get("platform", "")
    if not platform:
        for msgs in messages.values():
            if msgs:
                platform = str(getattr(msgs[0], "platform", ""))
                break
    return Recording(p, platform, messages, config, invalid, metadata, damaged)


_Read = tuple[dict[str, list[Message]], int, dict[str, dict[str, str]]]


def _add(messages: dict[str, list[Message]], data: bytes) -> bool:
    """Decode one recorded message into `messages`; False when it is invalid."""
    try:
        msg = from_json(data)
    except SchemaError:
        return False
    messages.setdefault(msg.schema, []).append(msg)
    return True


def _read_complete(p: Path) -> _Read:
    messages: dict[str, list[Message]] = {}
    invalid = 0
    metadata: dict[str, dict[str, str]] = {}
    with p.open("rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding != "json" or schema is None:
                continue
            invalid += not _add(messages, message.data)
        for md in reader.iter_metadata():
            metadata[md.name] = dict(md.metadata)
    return messages, invalid, metadata


def _read_salvaged(p: Path) -> tuple[dict[str, list[Message]], int, dict[str, dict[str, str]], str]:
    messages: dict[str, list[Message]] = {}
    invalid = 0
    metadata: dict[str, dict[str, str]] = {}
    json_channels: set[int] = set()
    with p.open("rb") as fh:
        state = _Salvage(size=os.fstat(fh.fileno()).st_size)
        timed: list[tuple[int, bytes]] = []
        for record in _salvaged_records(fh, state):
            if isinstance(record, Channel):
                if record.message_encoding == "json" and record.schema_id != 0:
                    json_channels.add(record.id)
            elif isinstance(record, McapMessage) and record.channel_id in json_channels:
                timed.append((record.log_time, record.data))
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
    timed.sort(key=lambda item: item[0])  # log-time order, as make_reader gives
    for _, data in timed:
        invalid += not _add(messages, data)
    return messages, invalid, metadata, state.error or "its summary or footer is unreadable"


def export_csv(recording: Recording, csv_path: str | Path) -> int:
    """Write the recording's states as a ``log.csv`` file (`description.state_log` format).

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
    with closing(writer):
        q = log.stack(Q_COLUMNS)
        qd = log.stack(QDOT_COLUMNS)
        xc = log.stack(("xc", "yc"))
        u = log.stack(U_COLUMNS)
        for i in range(len(log)):
            writer.write(float(log.t[i]), q[i], qd[i], xc[i], u[i])
    return writer.rows
