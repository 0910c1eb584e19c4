"""``hil foxglove`` as the Foxglove app sees it: a WebSocket client speaking the SDK's protocol.

The daemon is the fake telemetry loop (a known function of controller time,
`telemetry_fake_loop.synthetic`); the bridge and the loop are separate processes on 127.0.0.1.
The client connects, reads serverInfo and advertise, subscribes, decodes the binary message
frames (the JSON states; the protobuf scenes with the schema the server advertised) and checks
them value by value against what the loop published.
"""

from __future__ import annotations

import json
import socket
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove_ws import FoxgloveClient, Protobuf
from telemetry_fake_loop import synthetic
from telemetry_helpers import Procs, free_port, read_json, stop, wait_stderr
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from description.params import SystemParams
from hil.operator.scene import STATE_COLOURS, Geometry

READY = "foxglove: serving "
TOPICS = ("state", "timing", "lifecycle", "status", "scene", "tf")


def start_bridge(procs: Procs, zport: int, *extra: str) -> tuple[subprocess.Popen[str], int]:
    ws_port = free_port()
    p = procs.hil("foxglove", "--connect", f"tcp/127.0.0.1:{zport}", "--port", str(ws_port), *extra)
    line = wait_stderr(p, READY, 30.0)
    assert f"ws://127.0.0.1:{ws_port}" in line
    return p, ws_port


def client(ws_port: int) -> FoxgloveClient:
    c = FoxgloveClient.open(f"ws://127.0.0.1:{ws_port}")
    c.pump_until(
        lambda: c.server_info and all(f"hil/platform1/{t}" in c.channels for t in TOPICS),
        10.0,
        "serverInfo and the advertise of every channel",
    )
    return c


def _close(a: np.ndarray, b: Any, tol: float = 1e-12) -> bool:
    return bool(np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float)).max() <= tol)


def _xyz(v: dict[str, Any]) -> np.ndarray:
    return np.array([v.get("x", 0.0), v.get("y", 0.0), v.get("z", 0.0)])


def _entity(update: dict[str, Any], eid: str) -> dict[str, Any]:
    found = [e for e in update["entities"] if e["id"] == eid]
    assert len(found) == 1, eid
    return found[0]


def test_a_foxglove_client_gets_every_state_and_its_scene_and_junk_clients_change_nothing(
    procs: Procs, port: int, tmp_path: Path
) -> None:
    go = tmp_path / "go"
    stats = tmp_path / "stats.json"
    loop = procs.fake_loop(
        port,
        "--duration",
        "4",
        "--wait-for",
        str(go),
        "--stats",
        str(stats),
        "--fault-every",
        "1.5",
    )
    bridge, ws_port = start_bridge(procs, port)
    c = client(ws_port)
    info = c.server_info
    # it watches, it never commands: no client publishing, services or parameters offered
    assert info["capabilities"] == [] or not {
        "clientPublish",
        "services",
        "parameters",
        "parametersSubscribe",
    } & set(info["capabilities"])
    state_ch = c.channels["hil/platform1/state"]
    assert state_ch["encoding"] == "json" and state_ch["schemaName"] == "hil.state"
    assert state_ch["schemaEncoding"] == "jsonschema"
    assert json.loads(state_ch["schema"])["title"] == "hil.state"
    assert c.channels["hil/platform1/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert c.channels["hil/platform1/tf"]["schemaName"] == "foxglove.FrameTransforms"
    c.subscribe(*(f"hil/platform1/{t}" for t in TOPICS))
    c.pump(0.5)  # the subscription reaches the server before the loop starts

    # junk clients: no subprotocol, garbage text and binary, unknown channels, a client
    # advertise, abrupt disconnects
    junk_sent = 0
    # without the subprotocol the handshake is refused (HTTP 400)
    with pytest.raises(InvalidStatus, match="400"):
        connect(f"ws://127.0.0.1:{ws_port}", open_timeout=10, legacy=True)
    junk_sent += 1
    go.touch()
    for k in range(10):
        j = FoxgloveClient.open(f"ws://127.0.0.1:{ws_port}")
        for frame in (
            "not json at all",
            json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 99999}]}),
            json.dumps({"op": "unsubscribe", "subscriptionIds": [12345]}),
            json.dumps({"op": "subscribe"}),
            json.dumps(
                {
                    "op": "advertise",
                    "channels": [
                        {
                            "id": 1,
                            "topic": "hil/platform1/command",
                            "encoding": "json",
                            "schemaName": "x",
                        }
                    ],
                }
            ),
            json.dumps({"op": "callService", "serviceId": 1}),
            json.dumps([1, 2, 3]),
            b"\x01\x00\x00\x00\x01garbage",
            b"\xff" * 64,
        ):
            j.ws.send(frame)
            junk_sent += 1
        if k % 2:
            j.ws.close()
        else:
            j.ws.socket.shutdown(socket.SHUT_RDWR)  # gone without a close frame
    # a slow client that subscribes and never reads
    slow = FoxgloveClient.open(f"ws://127.0.0.1:{ws_port}")
    slow.pump(0.5)
    if "hil/platform1/scene" in slow.channels:
        slow.subscribe("hil/platform1/scene")

    loop.wait(60)
    published = read_json(stats)["published"]
    c.pump_until(
        lambda: (
            len(c.received("hil/platform1/state")) >= published["state"]
            and len(c.received("hil/platform1/scene")) >= published["state"]
        ),
        20.0,
        "every state and its scene",
    )
    c.pump(0.3)
    assert bridge.poll() is None, "the bridge exited"

    states = c.json_messages("hil/platform1/state")
    assert len(states) == published["state"] > 60  # 4 s at 20 Hz
    seqs = [s["seq"] for s in states]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # no gap
    for s in states:
        ref = synthetic(s["t"])
        assert _close(ref["q"], s["q"]) and _close(ref["xc"], s["xc"]) and _close(ref["u"], s["u"])
    events = c.json_messages("hil/platform1/lifecycle")
    assert [e["state"] for e in events][:3] == ["running", "fault", "running"]

    # the scenes: one per state, the same log time, the geometry of the description's model
    # (the fake loop's configuration is the default one) at the state's q
    scene_pb: Protobuf = c.protobuf("hil/platform1/scene")
    tf_pb = c.protobuf("hil/platform1/tf")
    scenes = c.received("hil/platform1/scene")
    tfs = c.received("hil/platform1/tf")
    assert len(scenes) == len(tfs) == len(states)
    geo = Geometry(SystemParams())
    raw_states = c.received("hil/platform1/state")
    fault_colours = 0
    for st, raw, sc, tf in zip(states, raw_states, scenes, tfs, strict=True):
        assert sc.log_time == raw.log_time == tf.log_time
        update = scene_pb.decode("foxglove.SceneUpdate", sc.data)
        kin = geo.kinematics(np.array(st["q"]))
        masses = _entity(update, "masses")
        assert masses["frame_id"] == "world"
        assert _close(_xyz(masses["cubes"][0]["pose"]["position"]), kin.mass_x)
        assert _close(_xyz(masses["cubes"][1]["pose"]["position"]), kin.mass_y)
        platform = _entity(update, "platform")["cubes"][0]
        assert _close(_xyz(platform["pose"]["position"]), kin.centre)
        assert _close(_xyz(platform["size"]), SystemParams().platform_size)
        arm = _entity(update, "arm")["lines"][0]
        assert _close(np.array([_xyz(p) for p in arm["points"]]), kin.joints)
        com = _entity(update, "com")["spheres"][0]
        assert _close(_xyz(com["pose"]["position"])[:2], st["xc"])
        colour = platform["color"]
        rgba = (
            colour.get("r", 0.0),
            colour.get("g", 0.0),
            colour.get("b", 0.0),
            colour.get("a", 0.0),
        )
        assert _close(np.array(rgba), STATE_COLOURS[st["state"]], 1e-6)
        fault_colours += st["state"] == "fault"
        stamp = _entity(update, "platform")["timestamp"]
        assert abs(stamp.get("seconds", 0) + stamp.get("nanos", 0) * 1e-9 - st["wall_time"]) < 1e-6
        frames = tf_pb.decode("foxglove.FrameTransforms", tf.data)["transforms"]
        by_child = {f["child_frame_id"]: f for f in frames}
        assert by_child["platform"]["parent_frame_id"] == "world"
        assert {f"arm_link{i}" for i in range(1, 8)} <= set(by_child)
    assert fault_colours > 0  # the toggled fault shows in red
    rc, _, err = stop(bridge)
    assert rc == 0, err
    assert junk_sent > 80


def test_the_bridge_survives_the_daemons_restart_and_marks_the_silence(
    procs: Procs, port: int
) -> None:
    first = procs.fake_loop(port, "--duration", "4")
    bridge, ws_port = start_bridge(procs, port)
    c = client(ws_port)
    c.subscribe("hil/platform1/state", "hil/platform1/scene")
    first.wait(30)
    c.pump_until(
        lambda: any(s.get("op") == "status" and s.get("id") == "stale" for s in c.statuses),
        15.0,
        "the stale status after the daemon stopped",
    )
    before = len(c.received("hil/platform1/state"))
    assert before > 0
    procs.fake_loop(port, "--duration", "6")  # zenoh redials every 2 s at most
    c.pump_until(
        lambda: len(c.received("hil/platform1/state")) > before + 20,
        30.0,
        "states of the restarted daemon",
    )
    assert any(s.get("op") == "removeStatus" for s in c.statuses)
    seqs = [s["seq"] for s in c.json_messages("hil/platform1/state")]
    assert seqs[before] < seqs[before - 1]  # the new daemon counts from 0 again
    c.pump(0.3)  # the scene of the last state read
    seqs = [s["seq"] for s in c.json_messages("hil/platform1/state")]
    assert len(c.received("hil/platform1/scene")) == len(seqs)
    assert bridge.poll() is None
    rc, _, err = stop(bridge)
    assert rc == 0 and "daemon restarts seen 1" in err, err


def test_the_rate_to_the_clients_is_bounded(procs: Procs, port: int) -> None:
    loop = procs.fake_loop(port, "--duration", "3", "--state-rate", "200")
    bridge, ws_port = start_bridge(procs, port, "--max-rate", "20")
    c = client(ws_port)
    c.subscribe("hil/platform1/state", "hil/platform1/scene")
    c.pump_until(lambda: len(c.received("hil/platform1/state")) > 0, 10.0, "a first state")
    c.pump(2.0)
    got = c.received("hil/platform1/state")
    n = len(got)
    span = (got[-1].log_time - got[0].log_time) * 1e-9  # the bridge's receive times [s]
    rate = (n - 1) / span
    assert 20 * 0.75 <= rate <= 20 * 1.05, (n, span)  # 200 states/s in, 20 out
    c.pump(0.2)  # the scene of the last state
    assert len(c.received("hil/platform1/scene")) == len(c.received("hil/platform1/state"))
    loop.wait(30)
    rc, _, err = stop(bridge)
    assert rc == 0 and "over the rate bound" in err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--host", "not-an-address"], "--host"),
        (["--port", "70000"], "--port"),
        (["--max-rate", "0"], "--max-rate"),
        (["--duration", "-1"], "--duration"),
    ],
)
def test_bad_arguments_are_one_line_and_exit_2(procs: Procs, args: list[str], message: str) -> None:
    p = procs.hil("foxglove", *args)
    rc = p.wait(30)
    err = p.stderr.read() if p.stderr else ""
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hil: error: ") and message in lines[0]


def test_a_taken_port_is_one_line_and_exit_2(procs: Procs, port: int) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = s.getsockname()[1]
        p = procs.hil("foxglove", "--connect", f"tcp/127.0.0.1:{port}", "--port", str(taken))
        rc = p.wait(30)
        err = p.stderr.read() if p.stderr else ""
    assert rc == 2, err
    assert (
        err.strip().startswith("hil: error: cannot serve on 127.0.0.1:")
        and len(err.strip().splitlines()) == 1
    )


def test_a_recording_carries_the_scene_of_every_state(
    procs: Procs, port: int, tmp_path: Path
) -> None:
    from mcap.reader import make_reader

    from hil.operator.recording import read_recording

    go = tmp_path / "go"
    stats = tmp_path / "stats.json"
    loop = procs.fake_loop(port, "--duration", "2", "--wait-for", str(go), "--stats", str(stats))
    out = tmp_path / "run.mcap"
    rec = procs.hil("record", "--connect", f"tcp/127.0.0.1:{port}", "--out", str(out))
    wait_stderr(rec, "record: recording ", 30.0)
    go.touch()
    loop.wait(60)
    published = read_json(stats)["published"]["state"]
    rc, _, err = stop(rec)
    assert rc == 0, err
    recording = read_recording(out)
    assert recording.invalid == 0 and len(recording.states) == published > 30
    with out.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        channels = {ch.topic: ch for ch in summary.channels.values()}
        scene_ch = channels["hil/platform1/scene"]
        schema = summary.schemas[scene_ch.schema_id]
        assert (schema.name, schema.encoding, scene_ch.message_encoding) == (
            "foxglove.SceneUpdate",
            "protobuf",
            "protobuf",
        )
        assert summary.schemas[channels["hil/platform1/tf"].schema_id].name == (
            "foxglove.FrameTransforms"
        )
        pb = Protobuf(schema.data)
        scenes = [
            (m.log_time, pb.decode("foxglove.SceneUpdate", m.data))
            for _, _, m in reader.iter_messages(topics=["hil/platform1/scene"])
        ]
    assert len(scenes) == published
    png = tmp_path / "scene.png"
    p = procs.hil("plot", str(out), "--scene", "--out", str(png))
    rc, stdout, _ = p.wait(60), p.stdout.read() if p.stdout else "", ""
    assert rc == 0 and png.stat().st_size > 20_000 and "the scene at t = " in stdout
    geo = Geometry(SystemParams())
    for st, (_, update) in zip(recording.states, scenes, strict=True):
        kin = geo.kinematics(np.array(st.q))
        masses = _entity(update, "masses")
        assert _close(_xyz(masses["cubes"][0]["pose"]["position"]), kin.mass_x)
        arm = _entity(update, "arm")["lines"][0]
        assert _close(np.array([_xyz(p) for p in arm["points"]]), kin.joints)


def test_the_layout_plots_only_fields_the_bridge_serves() -> None:
    import re

    from hil.operator.foxglove_bridge import SCENE_TOPIC, SERVED, TF_TOPIC
    from hil.telemetry.messages import MESSAGES

    layout = json.loads((Path(__file__).parents[2] / "docs/foxglove/layout.json").read_text())
    panels = layout["configById"]
    assert {"3D!scene", "Plot!xc", "Plot!qm", "Plot!qp", "Plot!qr"} <= set(panels)
    fields = {
        f"hil/platform1/{MESSAGES[n].KEY}": set(MESSAGES[n].__struct_fields__) for n in SERVED
    }
    paths = [p["value"] for c in panels.values() for p in c.get("paths", [])]
    paths += [c["topicPath"] for c in panels.values() if "topicPath" in c]
    assert len(paths) >= 20
    for path in paths:
        m = re.fullmatch(r"(hil/platform1/\w+)\.(\w+)(\[\d+\])?", path)
        assert m is not None, path
        assert m.group(2) in fields[m.group(1)], path
    assert set(panels["3D!scene"]["topics"]) == {
        f"hil/platform1/{SCENE_TOPIC}",
        f"hil/platform1/{TF_TOPIC}",
    }
