"""Opening CAN buses (errors a daemon can log and retry on), waiting for a bus, back-pressure."""

from __future__ import annotations

import errno
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import pytest

from drivers.can import bus as bus_module
from drivers.can.bus import CanEndpoint, open_bus, wait_for_bus
from drivers.can.errors import BusError
from drivers.can.stats import LinkStats

ROOT = Path(__file__).resolve().parents[2]


def _has_socketcan() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return True


def test_open_bus_virtual_is_classic_can() -> None:
    with open_bus("virtual", "test-open") as bus:
        assert bus.protocol == can.CanProtocol.CAN_20


def _open_error(interface: str, channel: str) -> BusError:
    with pytest.raises(BusError) as info:
        open_bus(interface, channel)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(f"CAN bus {interface}:{channel}: ")
    assert info.value.bus == f"{interface}:{channel}"
    return info.value


@pytest.mark.skipif(_has_socketcan(), reason="this kernel has SocketCAN")
def test_open_bus_without_socketcan_in_the_kernel_says_so() -> None:
    err = _open_error("socketcan", "vcan0")
    assert "no SocketCAN" in err.reason and "modprobe" in err.reason
    assert err.retryable


@pytest.mark.vcan
@pytest.mark.skipif(not _has_socketcan(), reason="no SocketCAN in this kernel")
def test_open_bus_on_an_absent_device_says_how_to_create_it() -> None:
    err = _open_error("socketcan", "vcan9")
    assert "no such CAN device 'vcan9'" in err.reason
    assert "ip link add dev vcan9 type vcan" in err.reason
    assert err.retryable


def test_open_bus_unknown_interface_is_not_retryable() -> None:
    with pytest.raises(
        BusError, match=r"CAN bus nosuchbus:x: cannot use python-can interface"
    ) as info:
        open_bus("nosuchbus", "x")
    assert not info.value.retryable


@pytest.mark.parametrize(
    ("interface", "passes_bitrate"),
    [("socketcan", False), ("virtual", False), ("udp_multicast", False), ("pcan", True)],
)
def test_bitrate_reaches_only_interfaces_that_configure_it(
    monkeypatch: pytest.MonkeyPatch, interface: str, passes_bitrate: bool
) -> None:
    seen: dict[str, Any] = {}

    def fake_bus(**kwargs: Any) -> str:
        seen.update(kwargs)
        return "bus"

    monkeypatch.setattr(bus_module.can, "Bus", fake_bus)
    assert open_bus(interface, bitrate=500_000) == "bus"
    assert ("bitrate" in seen) is passes_bitrate
    assert seen["ignore_config"] is True
    assert seen["channel"] == {"socketcan": "vcan0", "udp_multicast": "239.74.163.2"}.get(
        interface, seen["channel"]
    )
    if interface != "virtual":
        assert seen["fd"] is False  # udp_multicast would default to CAN FD


@pytest.mark.parametrize("interface", ["udp_multicast", "bench"])
def test_a_multicast_bus_without_a_route_says_how_to_add_one(
    interface: str, unshare_ok: None
) -> None:
    """Inside a fresh namespace with only lo up (no multicast route): a clear, retryable error."""
    code = (
        "from drivers.can.bus import open_bus\n"
        "from drivers.can.errors import BusError\n"
        f"try:\n    open_bus({interface!r})\n"
        "except BusError as e:\n    print(e.retryable, e)\n"
    )
    out = subprocess.run(
        [
            "unshare",
            "-n",
            "sh",
            "-c",
            'ip link set lo up && exec "$0" -c "$1"',
            sys.executable,
            code,
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    line = out.stdout.strip()
    assert line.startswith(f"True CAN bus {interface}:239.74.163.2: "), out
    assert "ip route add 224.0.0.0/4 dev lo" in line


def test_wait_for_bus_retries_retryable_errors_then_succeeds() -> None:
    attempts: list[int] = []
    logged: list[str] = []
    naps: list[float] = []

    def opener() -> str:
        attempts.append(1)
        if len(attempts) < 3:
            raise BusError("socketcan", "vcan0", "no such CAN device 'vcan0'", retryable=True)
        return "open"

    result = wait_for_bus(
        opener, interval=0.5, on_wait=lambda e: logged.append(f"waiting for {e}"), sleep=naps.append
    )
    assert result == "open" and len(attempts) == 3
    assert logged == ["waiting for CAN bus socketcan:vcan0: no such CAN device 'vcan0'"] * 2
    assert naps == [0.5, 0.5]


def test_wait_for_bus_gives_up_after_the_timeout() -> None:
    now = [0.0]

    def sleep(dt: float) -> None:
        now[0] += dt

    def opener() -> None:
        raise BusError("udp_multicast", "239.74.163.2", "no route", retryable=True)

    with pytest.raises(BusError, match=r"no route \(gave up after 3.0 s\)"):
        wait_for_bus(opener, timeout=3.5, interval=1.0, sleep=sleep, clock=lambda: now[0])
    assert now[0] == 3.0


def test_wait_for_bus_does_not_retry_configuration_errors() -> None:
    calls = []

    def opener() -> None:
        calls.append(1)
        raise BusError("nosuchbus", "x", "unknown interface", retryable=False)

    with pytest.raises(BusError, match="unknown interface"):
        wait_for_bus(opener, timeout=100, sleep=lambda _: None)
    assert len(calls) == 1


class FlakyBus(can.BusABC):
    """A bus whose transmit buffer is full for the first ``full_for`` sends."""

    def __init__(self, full_for: int, error: int = errno.ENOBUFS) -> None:
        super().__init__(channel="flaky")
        self.full_for = full_for
        self.error = error
        self.sent: list[can.Message] = []
        self.tries = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.tries += 1
        if self.tries <= self.full_for:
            raise can.CanOperationError("Failed to transmit: No buffer space", self.error)
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def _msgs(n: int) -> list[can.Message]:
    return [can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=b"") for i in range(n)]


def test_send_retries_a_full_buffer_instead_of_raising() -> None:
    flaky = FlakyBus(full_for=3)
    with CanEndpoint(flaky, retry_budget=0.05) as ep:
        assert ep.send(_msgs(4)) == 4
        assert ep.stats.send_retries == 3 and ep.stats.send_dropped == 0
    assert [m.arbitration_id for m in flaky.sent] == [0x100, 0x101, 0x102, 0x103]


def test_send_drops_and_counts_when_the_buffer_stays_full() -> None:
    stats = LinkStats()
    flaky = FlakyBus(full_for=10**9)
    with CanEndpoint(flaky, stats=stats, retry_budget=0.01) as ep:
        assert ep.send(_msgs(5)) == 0
    assert stats.send_dropped == 5 and stats.send_retries > 0


def test_send_raises_bus_error_for_other_failures() -> None:
    with (
        CanEndpoint(FlakyBus(full_for=1, error=errno.ENETDOWN), label="socketcan:can0") as ep,
        pytest.raises(BusError, match=r"CAN bus socketcan:can0: send failed"),
    ):
        ep.send(_msgs(1))


def test_endpoint_errors_name_the_bus_open_bus_made() -> None:
    ep = CanEndpoint(open_bus("virtual", "label-test"))
    ep.close()
    with pytest.raises(BusError, match=r"^CAN bus virtual:label-test: endpoint is closed$"):
        ep.recv(0.0)
