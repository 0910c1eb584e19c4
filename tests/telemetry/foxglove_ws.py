"""A Foxglove WebSocket client for the tests, and a protobuf reader driven by the schema.

The client offers the subprotocols the Foxglove app offers, the SDK's ``foxglove.sdk.v1``
(which foxglove-sdk's server requires) and ws-protocol's ``foxglove.websocket.v1``; both
frame messages as ws-protocol's docs/spec.md says: JSON text frames with an ``op``
(serverInfo, advertise, status, subscribe, ...), binary frames whose first byte is the
opcode; Message Data (opcode 1) is the uint32 subscription id, the uint64 log time [ns] and
the message, little-endian.

Protobuf messages (the sdk's ``foxglove.SceneUpdate``, ``FrameTransforms``) are read with the
``FileDescriptorSet`` the server advertises, by field name, so the test decodes what the app
would decode, with nothing generated.
"""

from __future__ import annotations

import base64
import json
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from websockets.sync.client import ClientConnection, connect

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
MESSAGE_DATA = 1


# ---- protobuf wire format ------------------------------------------------------------------


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7


def fields(buf: bytes) -> list[tuple[int, int, Any]]:
    """The (field number, wire type, raw value) of a protobuf message, in order."""
    out: list[tuple[int, int, Any]] = []
    i = 0
    while i < len(buf):
        tag, i = _varint(buf, i)
        num, wt = tag >> 3, tag & 7
        if wt == 0:
            v, i = _varint(buf, i)
        elif wt == 1:
            v, i = buf[i : i + 8], i + 8
        elif wt == 2:
            n, i = _varint(buf, i)
            v, i = buf[i : i + n], i + n
        elif wt == 5:
            v, i = buf[i : i + 4], i + 4
        else:
            raise ValueError(f"wire type {wt}")
        out.append((num, wt, v))
    return out


def _one(fs: list[tuple[int, int, Any]], num: int) -> list[Any]:
    return [v for n, _, v in fs if n == num]


@dataclass
class _Field:
    name: str
    number: int
    type: int
    repeated: bool
    type_name: str


_SCALAR_FIXED64 = {1: "<d", 6: "<Q", 16: "<q"}
_SCALAR_FIXED32 = {2: "<f", 7: "<I", 15: "<i"}
_VARINT_TYPES = {3, 4, 5, 8, 13, 14, 17, 18}


class Protobuf:
    """Decodes messages of a ``FileDescriptorSet`` into dicts keyed by field name."""

    def __init__(self, descriptor_set: bytes) -> None:
        self.messages: dict[str, dict[int, _Field]] = {}
        for file_bytes in _one(fields(descriptor_set), 1):
            f = fields(file_bytes)
            package = b"".join(_one(f, 2)).decode()
            for msg_bytes in _one(f, 4):
                self._add(package, msg_bytes)

    def _add(self, scope: str, msg_bytes: bytes) -> None:
        m = fields(msg_bytes)
        name = f"{scope}.{_one(m, 1)[0].decode()}"
        table: dict[int, _Field] = {}
        for fb in _one(m, 2):
            ff = fields(fb)
            table[_one(ff, 3)[0]] = _Field(
                name=_one(ff, 1)[0].decode(),
                number=_one(ff, 3)[0],
                type=_one(ff, 5)[0],
                repeated=(_one(ff, 4) or [1])[0] == 3,
                type_name=(_one(ff, 6) or [b""])[0].decode().lstrip("."),
            )
        self.messages[name] = table
        for nested in _one(m, 3):
            self._add(name, nested)

    def _scalar(self, f: _Field, wt: int, raw: Any) -> list[Any]:
        if f.type in _SCALAR_FIXED64:
            if wt == 2:
                return [v for (v,) in struct.iter_unpack(_SCALAR_FIXED64[f.type], raw)]
            return [struct.unpack(_SCALAR_FIXED64[f.type], raw)[0]]
        if f.type in _SCALAR_FIXED32:
            if wt == 2:
                return [v for (v,) in struct.iter_unpack(_SCALAR_FIXED32[f.type], raw)]
            return [struct.unpack(_SCALAR_FIXED32[f.type], raw)[0]]
        if f.type in _VARINT_TYPES:
            if wt == 2:  # packed
                vals, i = [], 0
                while i < len(raw):
                    v, i = _varint(raw, i)
                    vals.append(v)
                return vals
            return [raw]
        if f.type == 9:
            return [raw.decode()]
        if f.type == 12:
            return [bytes(raw)]
        raise ValueError(f"field {f.name}: type {f.type}")

    def decode(self, type_name: str, buf: bytes) -> dict[str, Any]:
        """The message `buf` of type `type_name` (e.g. ``foxglove.SceneUpdate``)."""
        table = self.messages[type_name]
        out: dict[str, Any] = {}
        for num, wt, raw in fields(buf):
            f = table.get(num)
            if f is None:
                continue
            vals = [self.decode(f.type_name, raw)] if f.type == 11 else self._scalar(f, wt, raw)
            if f.repeated:
                out.setdefault(f.name, []).extend(vals)
            else:
                out[f.name] = vals[-1]
        return out


# ---- the client ----------------------------------------------------------------------------


@dataclass
class Received:
    """One Message Data frame: subscription id, log time [ns], payload."""

    subscription: int
    log_time: int
    data: bytes


@dataclass
class FoxgloveClient:
    """A connected client: what the server said, and the messages of its subscriptions."""

    ws: ClientConnection
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)  # by topic
    statuses: list[dict[str, Any]] = field(default_factory=list)
    other: list[dict[str, Any]] = field(default_factory=list)
    messages: dict[int, list[Received]] = field(default_factory=dict)
    subscriptions: dict[str, int] = field(default_factory=dict)  # topic -> subscription id

    @classmethod
    def open(cls, url: str, timeout: float = 10.0) -> FoxgloveClient:
        ws = connect(
            url,
            subprotocols=list(SUBPROTOCOLS),  # type: ignore[arg-type]
            open_timeout=timeout,
            max_size=None,
            legacy=True,
        )
        assert ws.subprotocol in SUBPROTOCOLS
        return cls(ws)

    def pump(self, timeout: float) -> None:
        """Read what comes for `timeout` seconds."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            self._take(frame)

    def pump_until(self, cond: Any, timeout: float, what: str) -> None:
        """Read until `cond()` holds; fail after `timeout` seconds."""
        deadline = time.monotonic() + timeout
        while not cond():
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"{what}: not within {timeout:g} s")
            try:
                frame = self.ws.recv(timeout=min(left, 0.2))
            except TimeoutError:
                continue
            self._take(frame)

    def _take(self, frame: str | bytes) -> None:
        if isinstance(frame, bytes):
            assert frame[0] == MESSAGE_DATA, f"binary opcode {frame[0]}"
            sub, t = struct.unpack_from("<IQ", frame, 1)
            self.messages.setdefault(sub, []).append(Received(sub, t, frame[13:]))
            return
        msg = json.loads(frame)
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["topic"]] = ch
        elif op in ("status", "removeStatus"):
            self.statuses.append(msg)
        else:
            self.other.append(msg)

    def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sid = len(self.subscriptions) + 1
            self.subscriptions[topic] = sid
            subs.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def received(self, topic: str) -> list[Received]:
        return self.messages.get(self.subscriptions[topic], [])

    def json_messages(self, topic: str) -> list[dict[str, Any]]:
        return [json.loads(m.data) for m in self.received(topic)]

    def protobuf(self, topic: str) -> Protobuf:
        ch = self.channels[topic]
        assert ch["encoding"] == "protobuf" and ch["schemaEncoding"] == "protobuf"
        return Protobuf(base64.b64decode(ch["schema"]))

    def close(self) -> None:
        self.ws.close()
