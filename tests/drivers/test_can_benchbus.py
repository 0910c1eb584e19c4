"""The desk's bench bus: batches of frames per datagram, own echoes dropped by the header.

Every socket of these tests lives in a private network namespace (`hil.desk.netns`): the bus's
processes run there, and the test checks that their ``/proc/<pid>/ns/net`` is not its own.
"""

from __future__ import annotations

import errno
import json
import os
import struct
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import can
import pytest

from drivers.can import benchbus
from drivers.can.benchbus import (
    HEADER,
    MAGIC,
    MAX_BATCH,
    RECORD,
    BenchBus,
    decode_batch,
    encode_batch,
)
from drivers.can.bus import CanEndpoint
from hil.config import load_config
from hil.desk.netns import PrivateNetns, netns_available

ROOT = Path(__file__).resolve().parents[2]

# A receiver: opens the bench bus, says READY, reads `expected` frames (10 s at most), prints
# what it got, its counters and its network namespace as one JSON line.
RECEIVER = """
import json, os, sys, time
from drivers.can.bus import CanEndpoint
expected = int(sys.argv[1])
with CanEndpoint.open("bench") as ep:
    print("READY", flush=True)
    got, end = [], time.monotonic() + 10.0
    while len(got) < expected and time.monotonic() < end:
        got += ep.poll(0.5)
    print(json.dumps({
        "frames": [[m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame,
                    m.dlc, bytes(m.data).hex(), m.timestamp] for m in got],
        "own_dropped": ep.stats.own_dropped, "undecodable": ep.stats.undecodable,
        "datagrams": ep.bus.datagrams_received, "netns": os.readlink("/proc/self/ns/net"),
    }), flush=True)
"""

# A sender: sends junk (raw socket), a datagram with its own sender id and a body that is no
# batch at all, then the frames of argv[1] with one CanEndpoint.send; reads its own echoes.
SENDER = """
import json, os, socket, sys, time
import can
from drivers.can import benchbus
from drivers.can.bus import CanEndpoint
spec = json.loads(sys.argv[1])
frames = [can.Message(arbitration_id=i, is_extended_id=x, is_remote_frame=r, dlc=d,
                      data=bytes.fromhex(h), timestamp=t) for i, x, r, d, h, t in spec]
raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
dest = (benchbus.DEFAULT_GROUP, benchbus.DEFAULT_PORT)
with CanEndpoint.open("bench") as ep:
    junk = [b"x", b"not a bench datagram at all",
            benchbus.HEADER.pack(b"CB", 1, 2, 7) + b"\\0" * benchbus.RECORD.size,  # 2 said, 1 given
            benchbus.HEADER.pack(b"CB", 1, 1, 7) + benchbus.RECORD.pack(0.0, 1, 9, 0, b"\\0" * 8)]
    for j in junk:
        raw.sendto(j, dest)
    raw.sendto(benchbus.HEADER.pack(b"CB", 1, 3, ep.bus.sender) + b"garbage", dest)
    sent = ep.send(frames)
    echoed, end = [], time.monotonic() + 10.0
    while ep.stats.own_dropped < len(frames) + 3 and time.monotonic() < end:
        echoed += ep.poll(0.5)
    print(json.dumps({
        "sent": sent, "datagrams": ep.bus.datagrams_sent, "echoed": len(echoed),
        "own_dropped": ep.stats.own_dropped, "undecodable": ep.stats.undecodable,
        "netns": os.readlink("/proc/self/ns/net"),
    }), flush=True)
"""


@pytest.fixture(scope="module")
def netns() -> Iterator[PrivateNetns]:
    if not netns_available():
        pytest.skip("cannot make a private network namespace here (needs unshare -n, nsenter)")
    with PrivateNetns() as ns:
        yield ns


def _python(ns: PrivateNetns, code: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        ns.wrap([sys.executable, "-c", code, *args]),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _frames(n: int) -> list[list[Any]]:
    """`n` frames of every kind, in an order no sorting would give: ids fall, data sizes vary."""
    out: list[list[Any]] = []
    for k in range(n):
        extended = k % 5 == 3
        remote = k % 7 == 6
        dlc = k % 9
        data = "" if remote else bytes((k * 17 + b) % 256 for b in range(dlc)).hex()
        ident = (0x1ABC0000 + 1000 - k) if extended else (0x7FF - k) % 0x800
        out.append([ident, extended, remote, dlc, data, 1_700_000_000.0 + k * 1e-3])
    return out


def _exchange(ns: PrivateNetns, spec: list[list[Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
    receiver = _python(ns, RECEIVER, str(len(spec)))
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
        out, err = receiver.communicate(timeout=60)
        assert receiver.returncode == 0, err
    finally:
        if receiver.poll() is None:
            receiver.kill()
            receiver.wait()
    return json.loads(out), json.loads(sender.stdout)


def test_a_burst_crosses_processes_in_one_datagram_with_every_field_kept(
    netns: PrivateNetns,
) -> None:
    spec = _frames(11)
    rx, tx = _exchange(netns, spec)
    mine = os.readlink("/proc/self/ns/net")
    assert rx["netns"] != mine and tx["netns"] != mine  # the sockets were not in our namespace
    assert rx["netns"] == tx["netns"]
    assert tx["sent"] == 11 and tx["datagrams"] == 1  # eleven frames, one datagram
    got = [[i, x, r, e, d, h] for i, x, r, e, d, h, _ in rx["frames"]]
    assert got == [[i, x, r, False, d, h] for i, x, r, d, h, _ in spec]  # same frames, same order
    assert [f[6] for f in rx["frames"]] == [f[5] for f in spec]  # the sender's timestamps
    # the four junk datagrams and the sender's own-id one (its body is no batch) are counted
    assert rx["undecodable"] == 5 and rx["own_dropped"] == 0
    assert rx["datagrams"] == 6


def test_own_echoes_are_dropped_by_the_header_before_any_decoding(netns: PrivateNetns) -> None:
    _, tx = _exchange(netns, _frames(11))
    assert tx["echoed"] == 0  # a node never receives what it sent
    # 11 frames of the batch + the 3 of the datagram whose body was garbage: dropped as own by
    # the header alone, never decoded (not counted as undecodable)
    assert tx["own_dropped"] == 11 + 3
    assert tx["undecodable"] == 4  # only the junk of the raw socket


def test_a_long_burst_goes_in_as_few_datagrams_as_the_limit_allows(netns: PrivateNetns) -> None:
    spec = _frames(2 * MAX_BATCH + 22)
    rx, tx = _exchange(netns, spec)
    assert tx["sent"] == len(spec) and tx["datagrams"] == 3
    assert [f[0] for f in rx["frames"]] == [f[0] for f in spec]  # order kept across datagrams
    assert [f[5] for f in rx["frames"]] == [f[4] for f in spec]


def test_the_layout_is_eight_bytes_of_header_and_twenty_two_per_frame() -> None:
    msgs = [
        can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False),
        can.Message(arbitration_id=0x1FFFFFFF, data=bytes(range(8)), is_extended_id=True),
        can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=5, is_extended_id=False),
    ]
    data = encode_batch(msgs, sender=0xDEADBEEF, now=12.5)
    assert len(data) == 8 + 3 * 22 and HEADER.size == 8 and RECORD.size == 22
    assert data[:2] == MAGIC and data[2] == 1 and data[3] == 3
    assert struct.unpack_from("<I", data, 4)[0] == 0xDEADBEEF
    back = decode_batch(data, "g")
    assert back is not None
    for a, b in zip(msgs, back, strict=True):
        assert b.equals(a, timestamp_delta=None, check_channel=False)  # id, flags, dlc, data
        assert b.timestamp == 12.5 and b.channel == "g"


@pytest.mark.parametrize(
    "bad",
    [
        can.Message(arbitration_id=0x800, is_extended_id=False),
        can.Message(arbitration_id=0x20000000, is_extended_id=True, check=False),
        can.Message(arbitration_id=1, data=bytes(12), is_fd=True, is_extended_id=False),
    ],
    ids=["standard_id_too_large", "extended_id_too_large", "fd"],
)
def test_frames_the_bench_bus_cannot_carry_are_refused(bad: can.Message) -> None:
    with pytest.raises(can.CanOperationError):
        encode_batch([bad], sender=1)


def test_batches_are_one_to_max_batch_frames() -> None:
    one = can.Message(arbitration_id=1, is_extended_id=False)
    assert len(encode_batch([one] * MAX_BATCH, sender=1)) == 8 + MAX_BATCH * 22
    for n in (0, MAX_BATCH + 1):
        with pytest.raises(can.CanOperationError, match="1 to 64 frames"):
            encode_batch([one] * n, sender=1)


def test_the_config_accepts_the_bench_interface(tmp_path: Path) -> None:
    cfg = tmp_path / "bench.toml"
    cfg.write_text(f'[can]\ninterface = "{benchbus.INTERFACE}"\nchannel = "239.74.163.2"\n')
    assert load_config(cfg).can.interface == "bench"


class _QueueFullBench(BenchBus):
    """A bench bus without a socket whose transmit queue is full for the first `full` sends."""

    def __init__(self, full: int) -> None:
        can.BusABC.__init__(self, "239.74.163.2")
        self.full = full
        self.batches: list[list[int]] = []

    def send_batch(self, msgs: Sequence[can.Message], timeout: float | None = None) -> None:
        if self.full > 0:
            self.full -= 1
            raise can.CanOperationError("queue full", error_code=errno.ENOBUFS)
        self.batches.append([m.arbitration_id for m in msgs])

    def shutdown(self) -> None:
        can.BusABC.shutdown(self)


def _burst(n: int) -> list[can.Message]:
    return [can.Message(arbitration_id=k, is_extended_id=False) for k in range(n)]


def test_the_endpoint_retries_a_full_queue_then_sends_the_burst_in_batches() -> None:
    bus = _QueueFullBench(full=2)
    with CanEndpoint(bus) as ep:
        assert ep.send(_burst(MAX_BATCH + 6)) == MAX_BATCH + 6
        assert ep.stats.send_retries == 2 and ep.stats.send_dropped == 0
    assert [len(b) for b in bus.batches] == [MAX_BATCH, 6]
    assert [i for b in bus.batches for i in b] == list(range(MAX_BATCH + 6))


def test_the_endpoint_drops_and_counts_every_frame_of_a_batch_that_never_fits() -> None:
    with CanEndpoint(_QueueFullBench(full=10**9), retry_budget=0.002) as ep:
        assert ep.send(_burst(MAX_BATCH + 6)) == 0
        assert ep.stats.send_dropped == MAX_BATCH + 6 and ep.stats.send_retries > 0
