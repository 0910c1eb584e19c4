"""The thread-free receive path on every backend: `CanEndpoint.poll`/`fileno`, `FrameReader`,
own echoes dropped before decoding, and undecodable datagrams on the bench bus (udp_multicast).

The peer on the other end echoes each frame with id X < 0x400 back on id X + 0x400
(drivers.can.echo).
"""

from __future__ import annotations

import select
import socket
import time
from typing import Any

import can
import msgpack
import numpy as np
import pytest

from drivers.can.bus import UDP_MULTICAST_GROUP, CanEndpoint
from drivers.can.errors import BusError
from drivers.can.frames import FeedbackFrame, Frame, HeartbeatFrame, Node, NodeError, NodeState
from drivers.can.protocol import CanProtocol
from drivers.can.reader import FrameReader

Backend = Any  # conftest.Backend

#: python-can's udp_multicast port (UdpMulticastBus's default).
UDP_MULTICAST_PORT = 43113


def settle(ep: CanEndpoint, quiet: float = 0.05) -> None:
    """Read until the bus has been quiet for ``quiet`` seconds (late echoes of earlier tests)."""
    while ep.poll(quiet):
        pass


def frames(base: int, n: int) -> list[can.Message]:
    return [
        can.Message(arbitration_id=base + i, is_extended_id=False, data=bytes([i] * (i % 9)))
        for i in range(n)
    ]


def test_poll_returns_every_pending_frame_then_nothing(backend: Backend) -> None:
    sent = frames(0x220, 15)
    with backend.open_endpoint({m.arbitration_id for m in sent}) as ep:
        settle(ep)
        assert ep.send(sent) == len(sent)
        got: list[can.Message] = []
        deadline = time.monotonic() + 5.0 + 20 * backend.slack
        while len(got) < len(sent) and time.monotonic() < deadline:
            got += ep.poll(deadline - time.monotonic())
        assert [m.arbitration_id for m in got] == [m.arbitration_id + 0x400 for m in sent]
        assert [bytes(m.data) for m in got] == [bytes(m.data) for m in sent]
        assert ep.poll(0.0) == []  # nothing left, and no wait for it
        assert ep.stats.own_dropped == (len(sent) if backend.loops_back_own else 0)


def test_fileno_turns_readable_when_a_frame_waits(backend: Backend) -> None:
    with backend.open_endpoint({0x231}) as ep:
        if not ep.selectable:  # python-can's in-process virtual bus
            with pytest.raises(BusError, match="no file descriptor"):
                ep.fileno()
            return
        fd = ep.fileno()
        settle(ep)
        assert select.select([fd], [], [], 0.0)[0] == []
        ep.send([can.Message(arbitration_id=0x231, is_extended_id=False, data=b"\x05")])
        got: list[can.Message] = []
        deadline = time.monotonic() + 5.0 + 20 * backend.slack
        while not got and time.monotonic() < deadline:
            if select.select([fd], [], [], deadline - time.monotonic())[0]:
                got = ep.poll(0.0)  # the own loopback alone makes it readable, and gives []
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x631, b"\x05")]
        assert select.select([fd], [], [], 0.0)[0] == []
        assert ep.fileno() == fd


def test_poll_and_fileno_of_a_closed_endpoint_raise(backend: Backend) -> None:
    ep = backend.open_endpoint(())
    ep.close()
    with pytest.raises(BusError, match="closed"):
        ep.poll(0.0)
    with pytest.raises(BusError, match="closed"):
        ep.fileno()


def test_reader_decodes_what_is_pending_and_drops_own_echoes_before_decoding(
    backend: Backend,
) -> None:
    proto = CanProtocol()
    own = proto.transmit_ids(Node.CONTROLLER)
    drive_proto = CanProtocol()
    with (
        backend.open_endpoint(own) as ep,
        backend.open_endpoint(drive_proto.transmit_ids(Node.MASS_DRIVE_X)) as drive,
    ):
        ep.stats = proto.stats  # the whole link reports in one place, as in the daemon
        reader = FrameReader(ep, proto)
        settle(ep)
        proto.stats.unknown_id = 0
        ep.send_data(proto.encode_commands(np.zeros(proto.nu), 9))
        drive.send_data(
            [
                drive_proto.encode_mass_state(0, 0.25, -0.5, 12.0, 9),
                drive_proto.encode_heartbeat(Node.MASS_DRIVE_X, NodeState.OPERATIONAL, 3),
            ]
        )
        decoded: list[Frame] = []
        # 6 command echoes (0x501..0x506) and the state's (0x581) are not in the DBC
        deadline = time.monotonic() + 5.0 + 20 * backend.slack
        while (len(decoded) < 2 or reader.rejected < 7) and time.monotonic() < deadline:
            decoded += reader.poll(deadline - time.monotonic())
    assert decoded == [
        FeedbackFrame("MASS_X_STATE", Node.MASS_DRIVE_X, "mass", 0, 0.25, -0.5, 12.0, 9),
        HeartbeatFrame(Node.MASS_DRIVE_X, NodeState.OPERATIONAL, 3, NodeError.NONE),
    ]
    assert reader.rejected == 7 and proto.stats.unknown_id == 7
    assert reader.last_error is not None and "unknown arbitration id" in reader.last_error
    # the controller's own six commands never reached the decoder
    assert proto.stats.frames_ok == 2
    assert proto.stats.own_dropped == (6 if backend.loops_back_own else 0)


def test_reader_of_a_virtual_bus_has_no_fileno_but_polls() -> None:
    proto = CanProtocol()
    with (
        CanEndpoint.open("virtual", "reader-virtual") as ep,
        CanEndpoint.open("virtual", "reader-virtual") as other,
    ):
        reader = FrameReader(ep, proto)
        with pytest.raises(BusError, match="no file descriptor"):
            reader.fileno()
        assert reader.poll(0.0) == []
        other.send_data([proto.encode_heartbeat(Node.ARM, NodeState.IDLE, 1)])
        assert reader.poll(1.0) == [HeartbeatFrame(Node.ARM, NodeState.IDLE, 1, NodeError.NONE)]


def test_an_undecodable_datagram_on_the_bench_bus_is_counted_and_skipped(
    backend: Backend,
) -> None:
    if backend.name != "udp_multicast":
        pytest.skip("datagrams are udp_multicast's; other buses carry CAN frames only")
    garbage = [
        b"not a CAN frame",
        msgpack.packb({"hello": 1}),  # msgpack, but no message
        msgpack.packb({"arbitration_id": 0x1FFF_FFFF + 1, "is_extended_id": True}),
        b"",
    ]
    sock: socket.socket = backend.inside(lambda: socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
    with sock, backend.open_endpoint({0x240}) as ep:
        settle(ep)
        before = ep.stats.undecodable
        for datagram in garbage:
            sock.sendto(datagram, (UDP_MULTICAST_GROUP, UDP_MULTICAST_PORT))
        ep.send([can.Message(arbitration_id=0x240, is_extended_id=False, data=b"\x07")])
        got: list[can.Message] = []
        deadline = time.monotonic() + 5.0
        while not got and time.monotonic() < deadline:
            got = ep.poll(deadline - time.monotonic())
        # the echo peer saw the same datagrams and still answers
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x640, b"\x07")]
        assert ep.stats.undecodable - before == len(garbage)
