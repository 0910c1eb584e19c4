"""One contract for the CAN bus endpoint, run on every backend (virtual, udp_multicast, socketcan).

The peer on the other end echoes each frame with id X back on id X + 0x400 (drivers.can.echo).
"""

from __future__ import annotations

import threading
import time
from typing import Any

import can
import pytest

from drivers.can.bus import CanEndpoint
from drivers.can.errors import BusError

# `backend` is conftest.Backend: name, open_endpoint(own_ids), offset, loops_back_own, slack, pace.
Backend = Any


def frames(base: int, n: int) -> list[can.Message]:
    """``n`` distinct standard frames on ids base.., DLC 0..8, varied payloads."""
    return [
        can.Message(
            arbitration_id=base + i,
            is_extended_id=False,
            data=bytes((17 * i + 3 * k + 1) & 0xFF for k in range(i % 9)),
        )
        for i in range(n)
    ]


def receive(ep: CanEndpoint, n: int, timeout: float) -> list[can.Message]:
    """Up to ``n`` frames from ``ep`` within ``timeout`` [s]."""
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while len(got) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        msg = ep.recv(left)
        if msg is not None:
            got.append(msg)
    return got


def settle(ep: CanEndpoint, quiet: float = 0.05) -> None:
    """Read until the bus has been quiet for ``quiet`` seconds (late echoes of earlier tests)."""
    while ep.recv(quiet) is not None:
        pass


def send_paced(ep: CanEndpoint, msgs: list[can.Message], pace: float) -> int:
    """Send ``msgs`` one by one, ``pace`` [s] apart (a sender's rate, not a wait for anything)."""
    sent = 0
    for m in msgs:
        sent += ep.send([m])
        if pace:
            time.sleep(pace)
    return sent


def signature(m: can.Message, id_shift: int = 0) -> tuple[int, int, bytes, bool, bool]:
    return (m.arbitration_id + id_shift, m.dlc, bytes(m.data), m.is_extended_id, m.is_remote_frame)


def test_frames_arrive_intact_and_in_order(backend: Backend) -> None:
    sent = frames(0x100, 24)
    with backend.open_endpoint({m.arbitration_id for m in sent}) as ep:
        settle(ep)
        assert send_paced(ep, sent, backend.pace) == len(sent)
        got = receive(ep, len(sent), timeout=5.0 + 20 * backend.slack)
    assert [signature(m) for m in got] == [signature(m, backend.offset) for m in sent]


def test_a_burst_in_one_send_call_arrives_complete(backend: Backend) -> None:
    sent = frames(0x200, 15)  # one control period's worth of frames
    with backend.open_endpoint({m.arbitration_id for m in sent}) as ep:
        settle(ep)
        assert ep.send(sent) == len(sent)
        got = receive(ep, len(sent), timeout=5.0 + 20 * backend.slack)
        assert ep.stats.send_dropped == 0
    assert [signature(m) for m in got] == [signature(m, backend.offset) for m in sent]


def test_own_frames_are_dropped_and_counted(backend: Backend) -> None:
    sent = frames(0x300, 10)
    own = {m.arbitration_id for m in sent}
    with backend.open_endpoint(own) as ep:
        settle(ep)
        send_paced(ep, sent, backend.pace)
        got = receive(ep, len(sent), timeout=5.0 + 20 * backend.slack)
        assert len(got) == len(sent)
        assert not own & {m.arbitration_id for m in got}
        # udp_multicast loops every frame back to its sender; the others never do.
        assert ep.stats.own_dropped == (len(sent) if backend.loops_back_own else 0)


def test_without_own_ids_a_looping_bus_returns_the_senders_frames(backend: Backend) -> None:
    """The control case of the test above: the own-id filter is what removes them."""
    sent = frames(0x300, 5)
    with backend.open_endpoint(()) as ep:
        settle(ep)
        send_paced(ep, sent, backend.pace)
        expected = 2 * len(sent) if backend.loops_back_own else len(sent)
        got = receive(ep, expected, timeout=5.0 + 20 * backend.slack)
        settle(ep)
    ids = sorted(m.arbitration_id for m in got)
    echoes = [m.arbitration_id + backend.offset for m in sent]
    own = [m.arbitration_id for m in sent] if backend.loops_back_own else []
    assert ids == sorted(echoes + own)


def test_recv_timeout_returns_none_in_time(backend: Backend) -> None:
    with backend.open_endpoint(()) as ep:
        settle(ep)
        for timeout in (0.0, 0.3):
            t0 = time.monotonic()
            assert ep.recv(timeout) is None
            elapsed = time.monotonic() - t0
            assert timeout - 1e-3 <= elapsed <= timeout + backend.slack


def test_own_frames_arriving_during_a_wait_do_not_extend_it(backend: Backend) -> None:
    """The timeout bounds the whole call, however many own frames are dropped meanwhile."""
    own = 0x7F0  # above every id the echo peer answers, so only this frame arrives
    with backend.open_endpoint({own}) as ep, backend.open_endpoint(()) as other:
        settle(ep)
        msg = can.Message(arbitration_id=own, is_extended_id=False, data=b"\x01")
        timer = threading.Timer(0.15, other.send, args=([msg],))
        t0 = time.monotonic()
        timer.start()
        try:
            assert ep.recv(0.3) is None
            elapsed = time.monotonic() - t0
        finally:
            timer.join()
        assert 0.3 - 1e-3 <= elapsed <= 0.3 + backend.slack
        deadline = time.monotonic() + 5 * backend.slack
        while ep.stats.own_dropped == 0 and time.monotonic() < deadline:
            ep.recv(0.05)
        assert ep.stats.own_dropped == 1  # it did arrive, and was dropped


def test_context_manager_closes_the_bus(backend: Backend) -> None:
    with backend.open_endpoint(()) as ep:
        bus = ep.bus
        assert not ep.closed
    assert ep.closed
    msg = can.Message(arbitration_id=0x1, is_extended_id=False, data=b"")
    with pytest.raises(BusError, match="closed"):
        ep.send([msg])
    with pytest.raises(BusError, match="closed"):
        ep.recv(0.0)
    with pytest.raises((can.CanError, OSError, ValueError)):
        bus.send(msg)  # python-can's own bus is shut down too
    ep.close()  # idempotent


def test_context_manager_closes_on_error(backend: Backend) -> None:
    with pytest.raises(RuntimeError, match="boom"), backend.open_endpoint(()) as ep:
        raise RuntimeError("boom")
    assert ep.closed
