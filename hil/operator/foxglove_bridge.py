"""The live Foxglove view: a daemon's zenoh telemetry served by foxglove-sdk's WebSocket server.

Channels (topic, schema, encoding), the same as a recording's so that one layout
(docs/foxglove/layout.json) shows both:

- ``hil/<id>/state``, ``.../timing``, ``.../lifecycle``, ``.../status``: the telemetry messages
  as JSON with their JSON Schemas (`hil.telemetry.schema_doc.json_schema`), exactly what
  `McapRecorder` records;
- ``hil/<id>/scene``: ``foxglove.SceneUpdate`` (protobuf, the sdk's schema), the 3D scene of
  each state (`hil.operator.scene`);
- ``hil/<id>/tf``: ``foxglove.FrameTransforms``, the frames of the platform, masses and links.

The server offers no capability to its clients (no client publishing, no services, no
parameters): a client can watch, never command. What a client sends, junk included, is the
sdk's to refuse; each client has a bounded queue (`BACKLOG`, oldest data dropped first), and
the states (with their scenes) go out at most `max_rate_hz`.

The geometry is the controller's model from the daemon's ``hil.config`` answer; it is asked
for again when the daemon restarts (its message counters start again from 0) or comes back
after a silence.
"""

from __future__ import annotations

import json
import math
import queue
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import foxglove
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import (
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)
from foxglove.websocket import ChannelView, Client, ServerListener

from hil.operator.client import query, subscribe
from hil.operator.recording import McapRecorder
from hil.operator.scene import WORLD, Box, Line, Scene, SceneBuilder, Sphere, Text, quaternion
from hil.telemetry.errors import SchemaError
from hil.telemetry.keys import Keys
from hil.telemetry.messages import (
    LIFECYCLE,
    MESSAGES,
    STATE,
    STATUS,
    TIMING,
    Config,
    Lifecycle,
    Message,
    State,
)
from hil.telemetry.schema import decode_any, to_json
from hil.telemetry.schema_doc import json_schema

if TYPE_CHECKING:
    import zenoh

#: The telemetry channels served and recorded (one per topic).
SERVED: tuple[str, ...] = (STATE, TIMING, LIFECYCLE, STATUS)
#: Default WebSocket port (Foxglove's own default).
DEFAULT_PORT = 8765
#: States (and scenes) per second to the clients, at most [Hz].
DEFAULT_MAX_RATE_HZ = 50.0
#: Messages queued per client before the oldest data is dropped.
BACKLOG = 256
#: Samples held between zenoh and the bridge's thread; beyond, new samples are dropped and
#: counted.
INBOX = 1024
#: No sample for this long marks the stream stale (a status shown in Foxglove) [s].
STALE_S = 2.0
#: The topic names below ``hil/<id>/``.
SCENE_TOPIC = "scene"
TF_TOPIC = "tf"


def _ts(wall_time: float) -> Timestamp:
    if not math.isfinite(wall_time) or wall_time < 0:
        wall_time = time.time()
    sec = int(wall_time)
    return Timestamp(sec, min(round((wall_time - sec) * 1e9), 999_999_999))


def _vec(p: Any) -> Vector3:
    return Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _pose(position: Any, rotation: Any | None = None) -> Pose:
    x, y, z, w = quaternion(rotation) if rotation is not None else (0.0, 0.0, 0.0, 1.0)
    return Pose(position=_vec(position), orientation=Quaternion(x=x, y=y, z=z, w=w))


def _colour(c: tuple[float, float, float, float]) -> Color:
    return Color(r=c[0], g=c[1], b=c[2], a=c[3])


def scene_update(scene: Scene) -> SceneUpdate:
    """The Foxglove ``SceneUpdate`` of a scene: one entity per part, in the world frame.

    Each update replaces the entities of the same id (no lifetime: they stay until replaced).
    """
    stamp = _ts(scene.wall_time)
    entities = []
    for eid, prims in scene.entities.items():
        cubes, spheres, lines, texts = [], [], [], []
        for prim in prims:
            if isinstance(prim, Box):
                cubes.append(
                    CubePrimitive(
                        pose=_pose(prim.centre, prim.rotation),
                        size=Vector3(x=prim.size[0], y=prim.size[1], z=prim.size[2]),
                        color=_colour(prim.colour),
                    )
                )
            elif isinstance(prim, Sphere):
                d = prim.diameter
                spheres.append(
                    SpherePrimitive(
                        pose=_pose(prim.centre),
                        size=Vector3(x=d, y=d, z=d),
                        color=_colour(prim.colour),
                    )
                )
            elif isinstance(prim, Line):
                lines.append(
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip,
                        pose=_pose((0.0, 0.0, 0.0)),
                        thickness=prim.thickness,
                        points=[
                            Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in prim.points
                        ],
                        color=_colour(prim.colour),
                    )
                )
            elif isinstance(prim, Text):
                texts.append(
                    TextPrimitive(
                        pose=_pose(prim.position),
                        billboard=True,
                        font_size=14.0,
                        scale_invariant=True,
                        color=_colour(prim.colour),
                        text=prim.text,
                    )
                )
        entities.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=WORLD,
                id=eid,
                cubes=cubes,
                spheres=spheres,
                lines=lines,
                texts=texts,
            )
        )
    return SceneUpdate(entities=entities)


def frame_transforms(scene: Scene) -> FrameTransforms:
    """The Foxglove ``FrameTransforms`` of a scene (platform, masses, arm links)."""
    stamp = _ts(scene.wall_time)
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=tf.parent,
                child_frame_id=tf.child,
                translation=_vec(tf.translation),
                rotation=Quaternion(**dict(zip("xyzw", quaternion(tf.rotation), strict=True))),
            )
            for tf in scene.transforms
        ]
    )


def _schema_triple(cls: Any) -> tuple[str, str, bytes]:
    s = cls.get_schema()
    return (str(s.name), str(s.encoding), bytes(s.data))


class SceneRecorder(McapRecorder):
    """`McapRecorder` that also records the 3D scene of every state (``hil/<id>/scene``,
    ``hil/<id>/tf``, protobuf), so that a recording plays back in Foxglove as the live view.

    The scene's geometry is the daemon's model from the configuration (`add_config`); states
    that come before it wait for it (up to `PENDING` of them), and at `close` a recording
    without any configuration gets the description's defaults.
    """

    #: States held for their scene until the configuration is known.
    PENDING = 2000

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._builder: SceneBuilder | None = None
        self._pending: list[tuple[State, int]] = []
        self._lifecycle = ""
        self.scenes = 0
        keys = Keys(self.platform_id)
        self._topics = (f"{keys.prefix}/{SCENE_TOPIC}", f"{keys.prefix}/{TF_TOPIC}")

    def add_config(self, config: Any) -> None:
        super().add_config(config)
        try:
            self._builder = SceneBuilder.from_config(config)
        except Exception as exc:  # a model the description refuses: the scene is left out
            print(f"hil record: no scene ({exc})", file=sys.stderr)
            self._builder = None
            self._pending.clear()
            return
        pending, self._pending = self._pending, []
        for msg, t_ns in pending:
            self._write_scene(msg, t_ns)

    def write(self, topic: str, msg: Message, log_time_ns: int) -> None:
        super().write(topic, msg, log_time_ns)
        if isinstance(msg, Lifecycle):
            self._lifecycle = msg.state
        if not isinstance(msg, State):
            return
        if self._builder is None:
            if len(self._pending) < self.PENDING:
                self._pending.append((msg, log_time_ns))
            return
        self._write_scene(msg, log_time_ns)

    def _write_scene(self, msg: State, log_time_ns: int) -> None:
        assert self._builder is not None
        scene = self._builder.build(msg)
        publish = int(msg.wall_time * 1e9) if math.isfinite(msg.wall_time) else log_time_ns
        for topic, cls, encoded in (
            (self._topics[0], SceneUpdate, scene_update(scene)),
            (self._topics[1], FrameTransforms, frame_transforms(scene)),
        ):
            self.write_encoded(
                topic,
                _schema_triple(cls),
                "protobuf",
                encoded.encode(),
                log_time_ns,
                publish,
                msg.seq,
            )
        self.scenes += 1

    def close(self, *args: Any, **kwargs: Any) -> Any:
        if self._pending and self._builder is None and not getattr(self, "_closed", False):
            print(
                "hil record: no configuration came: the scene is drawn with the "
                "description's default geometry",
                file=sys.stderr,
            )
            self._builder = SceneBuilder.from_config(None)
            pending, self._pending = self._pending, []
            for msg, t_ns in pending:
                self._write_scene(msg, t_ns)
        return super().close(*args, **kwargs)


class _Listener(ServerListener):
    """Counts the clients' subscriptions (the server's callbacks; nothing else happens)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.subscriptions: dict[str, int] = {}

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self.lock:
            self.subscriptions[channel.topic] = self.subscriptions.get(channel.topic, 0) + 1

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self.lock:
            n = self.subscriptions.get(channel.topic, 0) - 1
            if n > 0:
                self.subscriptions[channel.topic] = n
            else:
                self.subscriptions.pop(channel.topic, None)


class FoxgloveBridge:
    """Serves one platform's telemetry and 3D scene over Foxglove's WebSocket protocol.

    Parameters
    ----------
    session
        An open zenoh session that reaches the daemon.
    platform_id
        Which platform.
    host, port
        Where the WebSocket server listens (port 0: any free one; see `port`).
    max_rate_hz
        States (and their scenes) per second at most to the clients [Hz].
    log
        Where the bridge's one-line notes go (stderr by default).
    """

    def __init__(
        self,
        session: zenoh.Session,
        platform_id: str,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        max_rate_hz: float = DEFAULT_MAX_RATE_HZ,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.session = session
        self.keys = Keys(platform_id)
        self.max_rate_hz = max_rate_hz
        self._log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self.context = foxglove.Context()
        prefix = self.keys.prefix
        self.channels: dict[str, foxglove.Channel] = {
            name: foxglove.Channel(
                f"{prefix}/{MESSAGES[name].KEY}",
                schema=foxglove.Schema(
                    name=name,
                    encoding="jsonschema",
                    data=json.dumps(json_schema(MESSAGES[name])).encode("utf-8"),
                ),
                message_encoding="json",
                context=self.context,
            )
            for name in SERVED
        }
        self.scene_channel = SceneUpdateChannel(f"{prefix}/{SCENE_TOPIC}", context=self.context)
        self.tf_channel = FrameTransformsChannel(f"{prefix}/{TF_TOPIC}", context=self.context)
        self.listener = _Listener()
        self.server = foxglove.start_server(
            name=f"pendulum-hil {platform_id}",
            host=host,
            port=port,
            capabilities=[],
            server_listener=self.listener,
            context=self.context,
            message_backlog_size=BACKLOG,
        )
        self.port = self.server.port
        self._inbox: queue.Queue[tuple[str, bytes, int]] = queue.Queue(maxsize=INBOX)
        self._stop = threading.Event()
        self._builder: SceneBuilder | None = None
        self._need_config = True
        self._last_seq: dict[str, int] = {}
        self._last_sample = 0.0
        self._stale = False
        self._next_state = 0.0
        #: Counters: forwarded per schema, scenes, states skipped by the rate bound, samples
        #: dropped at the inbox, invalid payloads, daemon (re)starts seen, config answers.
        self.counts: dict[str, int] = {name: 0 for name in SERVED}
        self.scenes = self.rate_skipped = self.inbox_drops = self.invalid = 0
        self.restarts = self.configs = 0
        self._sub: Any = None
        self._thread = threading.Thread(target=self._run, name="foxglove-bridge", daemon=True)

    def start(self) -> None:
        """Subscribe to the platform's streams and start forwarding."""
        self._sub = subscribe(self.session, self.keys, self._put)
        self._thread.start()

    def _put(self, key: str, data: bytes, t_ns: int) -> None:
        try:
            self._inbox.put_nowait((key, data, t_ns))
        except queue.Full:
            self.inbox_drops += 1

    def _ask_config(self) -> None:
        answer = query(self.session, self.keys.config, Config, timeout_s=1.0)
        if answer is None:
            if self._builder is None:
                self._log(
                    "foxglove: no configuration answer yet: the scene uses the description's "
                    "default geometry until one comes"
                )
                self._builder = SceneBuilder.from_config(None)
            return
        try:
            self._builder = SceneBuilder.from_config(answer.config)
        except Exception as exc:  # the description refuses the model: keep what we had
            self._log(f"foxglove: the daemon's model is not drawable ({exc})")
            self._builder = self._builder or SceneBuilder.from_config(None)
        self._need_config = False
        self.configs += 1

    def _restarted(self, msg: Message) -> bool:
        """Whether `msg` comes from a daemon that started again (its counter went back)."""
        seq = getattr(msg, "seq", None)
        if seq is None:
            return False
        last = self._last_seq.get(msg.schema)
        self._last_seq[msg.schema] = seq
        if last is None or seq >= last:
            return False
        self._last_seq = {msg.schema: seq}  # the other topics start again too: one restart
        return True

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                _key, data, t_ns = self._inbox.get(timeout=0.1)
            except queue.Empty:
                self._check_stale()
                continue
            try:
                msg = decode_any(data)
            except SchemaError:
                self.invalid += 1
                continue
            now = time.monotonic()
            if self._stale or self._last_sample == 0.0:
                self._need_config = True
            self._last_sample = now
            if self._stale:
                self._stale = False
                self.server.remove_status(["stale"])
                self._log("foxglove: telemetry flowing again")
            if self._restarted(msg):
                self.restarts += 1
                self._need_config = True
                self._next_state = 0.0
                if self._builder is not None:
                    self._builder.reset()
                self._log("foxglove: the daemon started again; asking for its configuration")
            if self._need_config:
                self._ask_config()
            self._forward(msg, t_ns)

    def _forward(self, msg: Message, t_ns: int) -> None:
        name = msg.schema
        channel = self.channels.get(name)
        if channel is None:
            return
        if isinstance(msg, State):
            now = time.monotonic()
            if now < self._next_state:
                self.rate_skipped += 1
                return
            # on a grid of one period; a state up to half a period early passes (arrival
            # jitter), and the grid never falls behind by more than that (no bursts)
            period = 1.0 / self.max_rate_hz
            self._next_state = max(self._next_state + period, now + period / 2)
        channel.log(to_json(msg), log_time=t_ns)
        self.counts[name] += 1
        if isinstance(msg, State) and self._builder is not None:
            scene = self._builder.build(msg)
            self.scene_channel.log(scene_update(scene), log_time=t_ns)
            self.tf_channel.log(frame_transforms(scene), log_time=t_ns)
            self.scenes += 1

    def _check_stale(self) -> None:
        if self._last_sample and not self._stale:
            silent = time.monotonic() - self._last_sample
            if silent > STALE_S:
                self._stale = True
                text = f"no telemetry from platform {self.keys.platform_id!r} for {silent:.0f} s"
                self.server.publish_status(text, foxglove.StatusLevel.Warning, id="stale")
                self._log(f"foxglove: {text} (stale)")

    @property
    def stale(self) -> bool:
        """Whether nothing came for `STALE_S` seconds."""
        return self._stale

    def close(self) -> None:
        """Stop forwarding, undeclare the subscription and stop the server."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        if self._sub is not None:
            from hil.telemetry.session import zcall

            zcall(self._sub.undeclare)
            self._sub = None
        self.server.stop()
