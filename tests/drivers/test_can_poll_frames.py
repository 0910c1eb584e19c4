"""The batch receive path: `CanEndpoint.poll_frames` and the bus edge of `CanProtocol.decode`.

On the bench bus a datagram's records are decoded straight into frames (no ``can.Message``
each); these tests hold that path to the per-message one (``poll`` + `decode_message`): the
same frames, the same errors, the same counters. The bench
bus's sockets live in a private network namespace (`hil.desk.netns`), as in test_can_benchbus.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from drivers.can import benchbus, codec
from drivers.can.bus import CanEndpoint
from drivers.can.errors import (
    FrameError,
    FrameLengthError,
    FrameTypeError,
    SignalRangeError,
    UnknownFrameError,
)
from drivers.can.frames import (
    EstopAction,
    EstopReason,
    FeedbackFrame,
    HeartbeatFrame,
    Node,
    NodeError,
    NodeState,
)
from drivers.can.message import decode_message, to_message, to_messages
from drivers.can.protocol import CanProtocol
from drivers.can.reader import FrameReader
from hil.desk.netns import PrivateNetns, netns_available

ROOT = Path(__file__).resolve().parents[2]


def _out_of_range_state(proto: CanProtocol) -> can.Message:
    """MASS_X_STATE with a position one raw step beyond the DBC's range (fits its bits)."""
    fs = proto.spec.frame("MASS_X_STATE")
    sig = fs.signals["position"]
    values = {"position": 0.0, "velocity": 0.0, "force": 0.0, "seq": 1}
    values["position"] = sig.conversion.raw_to_scaled(sig.raw_max + 1, False)
    data = codec.CODECS[fs.frame_id].encode(values)
    return can.Message(arbitration_id=fs.frame_id, is_extended_id=False, data=data)


def _burst(proto: CanProtocol) -> list[can.Message]:
    """What a drive (plus a faulty or foreign node) puts on the bus: good and bad frames."""
    good = to_messages(
        [
            proto.encode_mass_state(0, 0.25, -0.5, 12.0, 9),
            proto.encode_heartbeat(Node.ARM, NodeState.OPERATIONAL, 3, NodeError.AT_END_STOP),
            *proto.encode_arm_state(np.linspace(-1, 1, 7), np.zeros(7), np.ones(7), 200),
            proto.encode_estop(Node.YAW_ESC, EstopAction.STOP, EstopReason.SENSOR_STALE, 4),
        ]
    )
    estop_id = proto.frame_id("ESTOP_ARM")
    hb_id = proto.heartbeat_id(Node.MASS_DRIVE_Y)
    return [
        *good[:2],
        to_message(
            proto.encode_commands(np.zeros(proto.nu), 5)[0]
        ),  # a CONTROLLER id: the receiver's own
        can.Message(arbitration_id=0x555, is_extended_id=False, data=b"\x01\x02"),  # unknown
        can.Message(arbitration_id=hb_id, is_extended_id=True, data=b"\x02\x00\x00"),  # ext.
        can.Message(arbitration_id=hb_id, is_extended_id=False, data=b"\x02\x00"),  # short
        can.Message(arbitration_id=hb_id, is_extended_id=False, is_remote_frame=True, dlc=3),
        _out_of_range_state(proto),
        # ESTOP_ARM's id, but source_node = YAW_ESC: not the owner of the id
        can.Message(arbitration_id=estop_id, is_extended_id=False, data=b"\x13\x01\x00\x00"),
        *good[2:],
    ]


def test_decode_of_id_and_payload_is_decode_message_with_the_same_counters() -> None:
    fast, slow = CanProtocol(), CanProtocol()
    msgs = [m for m in _burst(fast) if not (m.is_extended_id or m.is_remote_frame)]
    got: list[object] = []
    want: list[object] = []
    for msg in msgs:
        try:
            got.append(fast.decode(msg.arbitration_id, bytes(msg.data)))
        except FrameError as exc:
            got.append((type(exc), str(exc)))
        try:
            want.append(decode_message(slow, msg))
        except FrameError as exc:
            want.append((type(exc), str(exc)))
    assert got == want
    assert [type(x) for x in got].count(tuple) == 4  # unknown id, short, out of range, ESTOP
    assert fast.stats.as_dict() == slow.stats.as_dict()
    assert (fast.stats.frames_ok, fast.stats.unknown_id, fast.stats.malformed) == (11, 1, 1)
    assert fast.stats.out_of_range == 2


def test_bus_edge_messages_equal_python_cans_own_in_every_slot() -> None:
    proto = CanProtocol()
    for msg in to_messages(proto.encode_commands(np.linspace(-5, 5, proto.nu), 17)):
        ref = can.Message(
            arbitration_id=msg.arbitration_id, is_extended_id=False, dlc=msg.dlc, data=msg.data
        )
        for slot in can.Message.__slots__:
            if slot != "__weakref__":
                assert getattr(msg, slot) == getattr(ref, slot), slot
        assert isinstance(msg.data, bytearray)


# A receiver on two endpoints of the same bench group: `fast` reads with poll_frames, `slow`
# with poll + decode; it says READY, reads until both have everything (10 s at most), prints
# both outcomes and the first, bounded call's frames as one JSON line.
RECEIVER = """
import json, os, sys, time
from drivers.can.bus import CanEndpoint
from drivers.can.errors import FrameError
from drivers.can.frames import Node
from drivers.can.message import decode_message
from drivers.can.protocol import CanProtocol
expected = int(sys.argv[1])
fast_p, slow_p = CanProtocol(), CanProtocol()
own = fast_p.transmit_ids(Node.CONTROLLER)
with CanEndpoint.open("bench", None, own, stats=fast_p.stats) as fast, \\
        CanEndpoint.open("bench", None, own, stats=slow_p.stats) as slow:
    print("READY", flush=True)
    end = time.monotonic() + 10.0
    first = fast.poll_frames(fast_p, 10.0, max_frames=2)
    frames, errors = list(first.frames), [str(e) for e in first.rejected]
    while len(frames) + len(errors) < expected and time.monotonic() < end:
        got = fast.poll_frames(fast_p, 0.5)
        frames += got.frames
        errors += [str(e) for e in got.rejected]
    ref_frames, ref_errors = [], []
    while len(ref_frames) + len(ref_errors) < expected and time.monotonic() < end:
        for msg in slow.poll(0.5):
            try:
                ref_frames.append(decode_message(slow_p, msg))
            except FrameError as exc:
                ref_errors.append(str(exc))
    print(json.dumps({
        "first": [repr(f) for f in first.frames],
        "frames": [repr(f) for f in frames], "errors": errors,
        "ref_frames": [repr(f) for f in ref_frames], "ref_errors": ref_errors,
        "stats": fast_p.stats.as_dict(), "ref_stats": slow_p.stats.as_dict(),
        "pending": fast.bus.pending, "netns": os.readlink("/proc/self/ns/net"),
    }), flush=True)
"""

# A sender: junk first (one raw datagram), then the burst of the test in one datagram.
SENDER = """
import json, socket, sys
import can
from drivers.can import benchbus, codec
from drivers.can.bus import CanEndpoint
spec = json.loads(sys.argv[1])
msgs = [can.Message(arbitration_id=i, is_extended_id=x, is_remote_frame=r, dlc=d,
                    data=bytes.fromhex(h)) for i, x, r, d, h in spec]
raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
raw.sendto(b"no bench datagram", (benchbus.DEFAULT_GROUP, benchbus.DEFAULT_PORT))
with CanEndpoint.open("bench") as ep:
    print(json.dumps({"sent": ep.send(msgs), "datagrams": ep.bus.datagrams_sent}), flush=True)
"""


@pytest.fixture(scope="module")
def netns() -> Iterator[PrivateNetns]:
    if not netns_available():
        pytest.skip("cannot make a private network namespace here (needs unshare -n, nsenter)")
    with PrivateNetns() as ns:
        yield ns


def _exchange(ns: PrivateNetns, msgs: list[can.Message], expected: int) -> dict[str, Any]:
    spec = [
        [m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data).hex()]
        for m in msgs
    ]
    receiver = subprocess.Popen(
        ns.wrap([sys.executable, "-c", RECEIVER, str(expected)]),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert receiver.stdout is not None
        line = receiver.stdout.readline().strip()
        assert line == "READY", receiver.stderr.read() if receiver.stderr else line
        sender = subprocess.run(
            ns.wrap([sys.executable, "-c", SENDER, json.dumps(spec)]),
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert sender.returncode == 0, sender.stderr
        assert json.loads(sender.stdout) == {"sent": len(msgs), "datagrams": 1}
        out, err = receiver.communicate(timeout=60)
        assert receiver.returncode == 0, err
    finally:
        if receiver.poll() is None:
            receiver.kill()
            receiver.wait()
    result: dict[str, Any] = json.loads(out)
    return result


def test_poll_frames_on_the_bench_bus_equals_the_per_message_path(netns: PrivateNetns) -> None:
    proto = CanProtocol()
    burst = _burst(proto)
    rx = _exchange(netns, burst, expected=len(burst) - 1)  # one is the receiver's own id
    assert rx["netns"] != os.readlink("/proc/self/ns/net")
    # the first call took two frames of the datagram; the rest waited in the bus for the next
    assert rx["first"] == rx["ref_frames"][:2]
    assert rx["frames"] == rx["ref_frames"] and len(rx["frames"]) == 10
    assert rx["errors"] == rx["ref_errors"] and len(rx["errors"]) == 6
    assert rx["stats"] == rx["ref_stats"]
    stats = rx["stats"]
    assert (stats["frames_ok"], stats["unknown_id"], stats["malformed"]) == (10, 1, 3)
    assert (stats["out_of_range"], stats["own_dropped"], stats["undecodable"]) == (2, 1, 1)
    assert rx["pending"] == 0
    want = [
        FeedbackFrame("MASS_X_STATE", Node.MASS_DRIVE_X, "mass", 0, 0.25, -0.5, 12.0, 9),
        HeartbeatFrame(Node.ARM, NodeState.OPERATIONAL, 3, NodeError.AT_END_STOP),
    ]
    assert rx["frames"][:2] == [repr(f) for f in want]
    kinds = [
        UnknownFrameError,
        FrameTypeError,
        FrameLengthError,
        FrameTypeError,
        SignalRangeError,
        SignalRangeError,
    ]
    reference = CanProtocol()
    expected_errors = []
    for msg in burst[3:9]:
        with pytest.raises(FrameError) as info:
            decode_message(reference, msg)
        expected_errors.append(str(info.value))
        assert type(info.value) is kinds[len(expected_errors) - 1]
    assert rx["errors"] == expected_errors


def test_poll_frames_elsewhere_takes_the_per_message_path() -> None:
    proto, peer = CanProtocol(), CanProtocol()
    with (
        CanEndpoint.open("virtual", "poll-frames") as ep,
        CanEndpoint.open("virtual", "poll-frames") as other,
    ):
        other.send(
            [to_message(peer.encode_heartbeat(Node.ARM, NodeState.IDLE, 1)), *_burst(peer)[3:5]]
        )
        got = ep.poll_frames(proto, 1.0)
        while len(got.frames) + len(got.rejected) < 3:
            more = ep.poll_frames(proto, 1.0)
            assert more.frames or more.rejected, "the virtual bus lost a frame"
            got = type(got)(got.frames + more.frames, got.rejected + more.rejected)
        assert got.frames == [HeartbeatFrame(Node.ARM, NodeState.IDLE, 1, NodeError.NONE)]
        assert [type(e) for e in got.rejected] == [UnknownFrameError, FrameTypeError]
        assert (proto.stats.frames_ok, proto.stats.unknown_id, proto.stats.malformed) == (1, 1, 1)
        reader = FrameReader(ep, proto)
        other.send(
            [to_message(peer.encode_heartbeat(Node.ARM, NodeState.IDLE, 2)), *_burst(peer)[3:4]]
        )
        frames = reader.poll(1.0)
        while reader.rejected < 1:
            frames += reader.poll(1.0)
        assert frames == [HeartbeatFrame(Node.ARM, NodeState.IDLE, 2, NodeError.NONE)]
        assert reader.last_error is not None and "unknown arbitration id" in reader.last_error


def test_a_bench_datagram_of_pairs_is_the_one_of_their_messages() -> None:
    proto = CanProtocol()
    u = np.array([5.0, 400.0, -1e4, 1.0, -2.0, 3.0, 0.0, 0.5, -0.5, 99.0])  # two clamped
    qm, qr = np.array([0.1, -9.0]), np.linspace(-1.0, 1.0, 7)  # qm[1] beyond its range
    got = proto.encode_commands(u, 17) + proto.encode_feedback(qm, qm, qm, qr, qr, qr, 17)
    want = to_messages(got)
    assert proto.stats.clamped == 2 + 1
    # one bench datagram of them, byte for byte the one of the messages
    stamp, sender = 1_700_000_000.25, 0x1234_5678
    assert benchbus.encode_data_batch(got, sender, stamp) == benchbus.encode_batch(
        want, sender, stamp
    )
    for bad in ([], [(0x800, b"")], [(0x100, bytes(9))], [(0x100, b"")] * 65):
        with pytest.raises(can.CanOperationError):
            benchbus.encode_data_batch(bad, sender, stamp)


def test_send_data_elsewhere_sends_the_same_frames_as_send() -> None:
    proto = CanProtocol()
    with (
        CanEndpoint.open("virtual", "send-data") as ep,
        CanEndpoint.open("virtual", "send-data") as other,
    ):
        pairs = proto.encode_commands(np.linspace(-1.0, 1.0, proto.nu), 3)
        assert ep.send_data(pairs) == 6
        got = other.poll(1.0)
        while len(got) < 6:
            more = other.poll(1.0)
            assert more, "the virtual bus lost a frame"
            got += more
        assert [(m.arbitration_id, m.dlc, bytes(m.data), m.is_extended_id) for m in got] == [
            (i, len(d), d, False) for i, d in pairs
        ]


# One process: `fast` waits in ONE poll_frames call; a second bus on the group first sends a
# datagram of frames with fast's own ids only (dropped), then, once fast has dropped them,
# a heartbeat. The call must wait on for the heartbeat, as poll does, not return empty.
WAIT_ON = """
import json, threading, time
from drivers.can.bus import CanEndpoint
from drivers.can.frames import Node, NodeState
from drivers.can.protocol import CanProtocol
import numpy as np
proto = CanProtocol()
own = proto.transmit_ids(Node.CONTROLLER)
with CanEndpoint.open("bench", None, own, stats=proto.stats) as fast, \\
        CanEndpoint.open("bench") as forger:
    forged = proto.encode_commands(np.zeros(proto.nu), 1)
    def play():
        forger.send_data(forged)
        end = time.monotonic() + 10.0
        while fast.stats.own_dropped < len(forged) and time.monotonic() < end:
            time.sleep(0.001)
        forger.send_data([proto.encode_heartbeat(Node.ARM, NodeState.IDLE, 7)])
    thread = threading.Thread(target=play)
    t0 = time.monotonic()
    thread.start()
    got = fast.poll_frames(proto, 10.0)
    waited = time.monotonic() - t0
    thread.join()
    print(json.dumps({"frames": [repr(f) for f in got.frames], "rejected": len(got.rejected),
                      "own_dropped": fast.stats.own_dropped, "within": waited < 10.0}))
"""


def test_poll_frames_waits_past_a_datagram_of_own_ids_for_the_first_frame(
    netns: PrivateNetns,
) -> None:
    proc = subprocess.run(
        netns.wrap([sys.executable, "-c", WAIT_ON]),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    want = HeartbeatFrame(Node.ARM, NodeState.IDLE, 7, NodeError.NONE)
    assert out == {"frames": [repr(want)], "rejected": 0, "own_dropped": 6, "within": True}
