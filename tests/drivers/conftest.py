"""Fixtures for the driver tests: CAN bus backends, each with an echo peer on the other end.

- ``virtual``: python-can's in-process bus, the peer in a thread.
- ``udp_multicast``: the peer is a second process inside a private network namespace made with
  ``unshare -n`` (only ``lo``, multicast routed to it); the test process enters that namespace
  just long enough to create its own socket there (``setns``), so every packet stays inside it.
- ``socketcan``: a real ``vcan0`` (natively, or inside ``vcan-guest``), the peer a second process.
"""

from __future__ import annotations

import ctypes
import os
import select
import shlex
import shutil
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import pytest

from drivers.can.bus import UDP_MULTICAST_GROUP, CanEndpoint, open_bus
from drivers.can.echo import echo_ids, run_echo

ROOT = Path(__file__).resolve().parents[2]
ECHO_OFFSET = 0x400
_CLONE_NEWNET = 0x40000000
NETNS_SETUP = "ip link set lo up && ip route add 224.0.0.0/4 dev lo"
T = TypeVar("T")


def _here(fn: Callable[[], T]) -> T:
    return fn()


@dataclass
class Backend:
    """A bus to test on, with an echo peer that answers id X on id X + ``offset``.

    Attributes
    ----------
    name
        python-can interface.
    open_endpoint
        Opens the endpoint under test, given its own ids.
    offset
        The echo peer's id offset.
    loops_back_own
        True when the bus hands a node's own frames back to it (udp_multicast).
    slack
        Timing tolerance for this environment [s].
    pace
        Pause between frames a sender should keep [s].
    inside
        Runs a function where the bus lives (inside the private network namespace of
        udp_multicast), e.g. to make a raw socket there.
    """

    name: str
    open_endpoint: Callable[[Iterable[int]], CanEndpoint]
    offset: int
    loops_back_own: bool
    slack: float
    pace: float
    inside: Callable[[Callable[[], Any]], Any] = _here


def _setns(fd: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.setns(fd, _CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"setns: {os.strerror(err)}")


@contextmanager
def inside_netns_of(pid: int) -> Iterator[None]:
    """Run the body with this thread in process ``pid``'s network namespace, then come back.

    Sockets created in the body stay in that namespace for their whole life.
    """
    own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    target = os.open(f"/proc/{pid}/ns/net", os.O_RDONLY)
    try:
        _setns(target)
        try:
            yield
        finally:
            try:
                _setns(own)
            except OSError as exc:  # never run the rest of the session in the wrong namespace
                pytest.exit(f"could not return to the test's network namespace: {exc}", 3)
    finally:
        os.close(own)
        os.close(target)


def _in_netns(pid: int, fn: Callable[[], T]) -> T:
    with inside_netns_of(pid):
        return fn()


@pytest.fixture(scope="session")
def unshare_ok() -> None:
    """Skip unless this user may make a private network namespace with ``unshare -n``."""
    if shutil.which("unshare") is None:
        pytest.skip("no `unshare` command (util-linux) on this machine")
    probe = subprocess.run(
        ["unshare", "-n", "sh", "-c", NETNS_SETUP], capture_output=True, text=True, timeout=30
    )
    if probe.returncode != 0:
        why = (probe.stderr or probe.stdout).strip().splitlines()
        pytest.skip(f"`unshare -n` is not permitted here: {why[-1] if why else probe.returncode}")


def _wait_ready(proc: subprocess.Popen[str], timeout: float) -> None:
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            break
        line = proc.stdout.readline()
        if line.strip() == "ready":
            return
        if not line:  # EOF: the peer died
            err = proc.stderr.read() if proc.stderr else ""
            raise RuntimeError(f"echo peer exited ({proc.wait()}): {err.strip()}")
    raise RuntimeError(f"echo peer not ready after {timeout} s")


@contextmanager
def echo_process(
    wrap: Callable[[str], list[str]], interface: str, channel: str, timeout: float
) -> Iterator[subprocess.Popen[str]]:
    """Start ``python -m drivers.can.echo`` (its command line passed through ``wrap``).

    Stopped at the end by its own pid (SIGTERM, then SIGKILL after 10 s).
    """
    cmd = (
        f"{shlex.quote(sys.executable)} -m drivers.can.echo --interface {interface} "
        f"--channel {channel} --offset {ECHO_OFFSET:#x} --max-seconds 600"
    )
    proc = subprocess.Popen(
        wrap(cmd), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        _wait_ready(proc, timeout)
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def in_private_netns(cmd: str) -> list[str]:
    """``cmd`` run by sh inside a fresh network namespace whose multicast stays on ``lo``."""
    return ["unshare", "-n", "sh", "-c", f"{NETNS_SETUP} && exec {cmd}"]


@contextmanager
def _virtual_backend() -> Iterator[Backend]:
    channel = f"contract-{uuid.uuid4().hex}"
    peer = CanEndpoint(open_bus("virtual", channel), echo_ids(ECHO_OFFSET))
    stop = threading.Event()
    thread = threading.Thread(target=run_echo, args=(peer, ECHO_OFFSET, stop), daemon=True)
    thread.start()
    try:
        yield Backend(
            "virtual",
            lambda own: CanEndpoint.open("virtual", channel, own),
            ECHO_OFFSET,
            loops_back_own=False,
            slack=0.1,
            pace=0.0,
        )
    finally:
        stop.set()
        thread.join(timeout=5)
        peer.close()


@contextmanager
def _udp_backend() -> Iterator[Backend]:
    with echo_process(in_private_netns, "udp_multicast", UDP_MULTICAST_GROUP, 30) as proc:
        pid = proc.pid

        def open_endpoint(own: Iterable[int]) -> CanEndpoint:
            return _in_netns(pid, lambda: CanEndpoint.open("udp_multicast", None, own))

        try:
            open_endpoint(()).close()
        except OSError as exc:
            pytest.skip(f"cannot enter the private network namespace: {exc}")
        yield Backend(
            "udp_multicast",
            open_endpoint,
            ECHO_OFFSET,
            loops_back_own=True,
            slack=0.1,
            pace=0.0,
            inside=lambda fn: _in_netns(pid, fn),
        )


@contextmanager
def _socketcan_backend() -> Iterator[Backend]:
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip(
            "no SocketCAN vcan0 here; run `tools/run-vcan-lane` (vcan-guest) or "
            "`ip link add dev vcan0 type vcan && ip link set up vcan0`"
        )
    # The vcan guest runs Python ~25x slower than the host: generous timing, paced senders.
    with echo_process(shlex.split, "socketcan", "vcan0", timeout=120):
        yield Backend(
            "socketcan",
            lambda own: CanEndpoint.open("socketcan", "vcan0", own),
            ECHO_OFFSET,
            loops_back_own=False,
            slack=1.5,
            pace=0.002,
        )


@pytest.fixture(
    scope="module",
    params=["virtual", "udp_multicast", pytest.param("socketcan", marks=pytest.mark.vcan)],
)
def backend(request: pytest.FixtureRequest) -> Iterator[Backend]:
    """Each bus backend in turn, with its echo peer running."""
    if request.param == "udp_multicast":
        request.getfixturevalue("unshare_ok")
        factory = _udp_backend
    elif request.param == "socketcan":
        factory = _socketcan_backend
    else:
        factory = _virtual_backend
    with factory() as b:
        yield b
