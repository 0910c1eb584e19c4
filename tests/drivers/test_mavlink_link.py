"""The IMU link over real sockets on 127.0.0.1: ImuSender -> ImuReceiver, filters, errors."""

from __future__ import annotations

import math
import os
import select
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from description.names import QP
from description.params import SystemParams
from drivers.mavlink import attitude, dialect
from drivers.mavlink.attitude import EulerAttitude
from drivers.mavlink.errors import MavlinkConfigError, MavlinkLinkError
from drivers.mavlink.link import (
    AttitudeSample,
    ImuReceiver,
    ImuSender,
    ReceiverConfig,
    parse_endpoint,
)
from sim_bridge.plant import MujocoPlant
from tests.waiting import wait_until

pytestmark = pytest.mark.timeout(30)

# float32 on the wire: a value |x| < 4 is rounded by at most 2**-23 ~ 1.2e-7 (half an ulp at
# [2, 4)); through the conversions (a few such terms, divided by cos(beta) >= cos(0.5)) the
# error stays well below 1e-6, which is the tolerance of every wire round trip here.
WIRE_TOL = 1e-6
LOCAL = "127.0.0.1"
ROOT = Path(__file__).resolve().parents[2]


def angle_error(a: np.ndarray, b: np.ndarray) -> float:
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    return float(np.max(np.abs(np.remainder(d + np.pi, 2 * np.pi) - np.pi)))


def random_states(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(angles, angle rates): |alpha|, |beta| <= 0.5, gamma in (-pi, pi], rates ~N(0, 1)."""
    rng = np.random.default_rng(seed)
    return [
        (
            np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-np.pi, np.pi)]),
            rng.normal(size=3),
        )
        for _ in range(n)
    ]


def make_receiver(**overrides: object) -> ImuReceiver:
    settings: dict[str, object] = {"heartbeat_interval_s": None}
    settings.update(overrides)
    endpoint = str(settings.pop("endpoint", f"udpin:{LOCAL}:0"))
    rx = ImuReceiver(ReceiverConfig(endpoint, **settings))
    rx.open()
    return rx


@pytest.fixture
def rx() -> Iterator[ImuReceiver]:
    receiver = make_receiver()
    yield receiver
    receiver.close()


def port_of(rx: ImuReceiver) -> int:
    address = rx.local_address
    assert address is not None
    return address[1]


def collect(rx: ImuReceiver, n: int, within: float = 3.0) -> list[AttitudeSample]:
    """Poll until `n` samples arrived or `within` seconds passed."""
    out: list[AttitudeSample] = []
    deadline = time.monotonic() + within
    while len(out) < n and time.monotonic() < deadline:
        out.extend(rx.poll(0.05))
    return out


def drain(rx: ImuReceiver, quiet: float = 0.05) -> list[AttitudeSample]:
    """Poll until nothing arrived for `quiet` seconds."""
    out: list[AttitudeSample] = []
    while True:
        got = rx.poll(quiet)
        if not got:
            return out
        out.extend(got)


def encoded(system: int = 1, component: int = 200, t_ms: int = 10) -> bytes:
    """A valid MAVLink 2 ATTITUDE frame, as bytes."""
    codec = dialect.new_codec(None, system, component)
    msg = codec.attitude_encode(t_ms, 0.1, -0.2, 1.0, 0.01, 0.02, 0.03)
    return bytes(msg.pack(codec))


def plain_udp_send(port: int, *datagrams: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for data in datagrams:
            sock.sendto(data, (LOCAL, port))


# ---- round trips over UDP -------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["attitude", "quaternion"])
def test_udp_round_trip_at_non_trivial_attitudes(rx: ImuReceiver, kind: str) -> None:
    states = random_states(50, seed=11 if kind == "attitude" else 12)
    with ImuSender(f"udpout:{LOCAL}:{port_of(rx)}") as tx:
        for i, (angles, rates) in enumerate(states):
            omega = attitude.body_rates(attitude.as_vec3(rates), angles[1], angles[2])
            if kind == "attitude":
                tx.send_attitude(1000 + i, angles, omega)
            else:
                tx.send_attitude_quaternion(1000 + i, angles, omega)
        assert tx.stats.sent == 50 and tx.stats.dropped == 0
    got = collect(rx, 50)
    assert len(got) == 50
    for i, (sample, (angles, rates)) in enumerate(zip(got, states, strict=True)):
        assert sample.kind == kind
        assert (sample.system, sample.component) == (1, dialect.MAV_COMP_ID_IMU)
        assert sample.time_boot_s == pytest.approx((1000 + i) / 1000.0)
        assert angle_error(sample.angles, angles) < WIRE_TOL
        assert np.abs(sample.rates - rates).max() < WIRE_TOL
    counted = rx.stats.attitudes if kind == "attitude" else rx.stats.quaternions
    assert counted == 50 and rx.stats.bad_data == 0 and rx.stats.out_of_range == 0


def test_mujoco_platform_through_the_wire(rx: ImuReceiver) -> None:
    """The plant's own xmat and body rates go in; its q, qdot come out (to float32 precision)."""
    plant = MujocoPlant(SystemParams())
    rng = np.random.default_rng(13)
    truth = []
    with ImuSender(f"udpout:{LOCAL}:{port_of(rx)}") as tx:
        for i, (angles, rates) in enumerate(random_states(20, seed=13)):
            plant.reset(
                np.concatenate([angles, rng.uniform(-0.5, 0.5, 9)]),
                np.concatenate([rates, rng.normal(size=9)]),
            )
            tx.send_attitude(
                10 * i, plant.platform_rotation(), plant.platform_angular_velocity_body()
            )
            tx.send_attitude_quaternion(
                10 * i, plant.platform_rotation(), plant.platform_angular_velocity_body()
            )
            truth.append((plant.q()[QP], plant.qdot()[QP]))
    got = collect(rx, 40)
    assert len(got) == 40
    for k, sample in enumerate(got):
        q_true, qdot_true = truth[k // 2]
        assert sample.kind == ("attitude", "quaternion")[k % 2]
        assert angle_error(sample.angles, q_true) < WIRE_TOL
        assert np.abs(sample.rates - qdot_true).max() < WIRE_TOL


def test_heartbeat_is_reported(rx: ImuReceiver) -> None:
    with ImuSender(f"udpout:{LOCAL}:{port_of(rx)}", source_system=1, source_component=200) as tx:
        tx.send_heartbeat()
    t0 = time.monotonic()
    drain(rx, 0.2)
    hb = rx.last_heartbeat
    assert hb is not None and rx.stats.heartbeats == 1
    assert (hb.system, hb.component, hb.mav_type) == (1, 200, dialect.MAV_TYPE_GENERIC)
    assert hb.autopilot == dialect.MAV_AUTOPILOT_INVALID and hb.mavlink_version == 3
    assert t0 - 1.0 < hb.received_monotonic <= time.monotonic()


def test_wire_is_mavlink2_whatever_mavutil_chose() -> None:
    """Every frame starts with 0xFD (MAVLink 2), even though mavutil's global may be v1."""
    from pymavlink import mavutil

    if "MAVLINK20" not in os.environ:
        assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == "1.0"  # pymavlink's global default
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((LOCAL, 0))
        sock.settimeout(2.0)
        with ImuSender(f"udpout:{LOCAL}:{sock.getsockname()[1]}") as tx:
            tx.send_heartbeat()
            tx.send_attitude(1, (0.1, 0.2, 0.3), np.zeros(3))
            tx.send_attitude_quaternion(2, (0.1, 0.2, 0.3), np.zeros(3))
        frames_seen = [sock.recv(1024) for _ in range(3)]
    assert [f[0] for f in frames_seen] == [0xFD, 0xFD, 0xFD]
    assert [int.from_bytes(f[7:10], "little") for f in frames_seen] == [0, 30, 31]  # msg ids
    assert dialect.WIRE_PROTOCOL_VERSION == "2.0" and dialect.DIALECT_NAME == "common"


# ---- filters -----------------------------------------------------------------------------------
def test_wrong_system_and_component_are_ignored_and_counted() -> None:
    rx = make_receiver(expected_system=1, expected_component=200)
    port = port_of(rx)
    try:
        with ImuSender(f"udpout:{LOCAL}:{port}", source_system=7) as other_system:
            for i in range(5):
                other_system.send_attitude(i + 1, (0.1, 0.1, 0.1), np.zeros(3))
            other_system.send_heartbeat()
        with ImuSender(f"udpout:{LOCAL}:{port}", source_component=201) as other_component:
            for i in range(3):
                other_component.send_attitude(i + 1, (0.1, 0.1, 0.1), np.zeros(3))
        assert drain(rx, 0.2) == []
        assert rx.stats.wrong_system == 6 and rx.stats.wrong_component == 3
        assert rx.last_heartbeat is None
        with ImuSender(f"udpout:{LOCAL}:{port}") as good:
            good.send_attitude(1, (0.1, 0.1, 0.1), np.zeros(3))
        got = collect(rx, 1)
        assert len(got) == 1 and got[0].system == 1
    finally:
        rx.close()


def test_expected_system_zero_accepts_any() -> None:
    rx = make_receiver(expected_system=0)
    try:
        with ImuSender(f"udpout:{LOCAL}:{port_of(rx)}", source_system=42) as tx:
            tx.send_attitude(5, (0.2, -0.1, 1.0), np.zeros(3))
        got = collect(rx, 1)
        assert [s.system for s in got] == [42] and rx.stats.wrong_system == 0
    finally:
        rx.close()


@pytest.mark.parametrize(
    ("position", "what"),
    [(12, "payload byte"), (-1, "CRC byte"), (-2, "CRC byte"), (0, "magic"), (1, "length")],
)
def test_corrupted_datagram_counted_and_next_good_one_arrives(
    rx: ImuReceiver, position: int, what: str
) -> None:
    good = encoded(t_ms=20)
    bad = bytearray(encoded(t_ms=10))
    bad[position] ^= 0xFF if what != "length" else 0x40  # length: claims 64 more bytes
    plain_udp_send(port_of(rx), bytes(bad), good)
    got = collect(rx, 1)
    assert len(got) == 1 and got[0].time_boot_s == pytest.approx(0.020)
    assert rx.stats.bad_data >= 1 and rx.stats.bad_bytes >= 1
    assert rx.stats.attitudes == 1
    assert drain(rx) == []


def test_truncated_frame_and_garbage_counted(rx: ImuReceiver) -> None:
    frame = encoded(t_ms=30)
    plain_udp_send(port_of(rx), frame[:20], bytes(range(1, 100)), encoded(t_ms=40))
    got = collect(rx, 1)
    assert [s.time_boot_s for s in got] == [pytest.approx(0.040)]
    assert rx.stats.bad_data == 2 and rx.stats.bad_bytes == 20 + 99


def test_mavlink1_frames_are_understood(rx: ImuReceiver) -> None:
    codec = dialect.new_codec(None, 1, 200)
    v1 = bytes(
        codec.attitude_encode(70, 0.1, -0.2, 1.0, 0.0, 0.0, 0.0).pack(codec, force_mavlink1=True)
    )
    assert v1[0] == 0xFE
    plain_udp_send(port_of(rx), v1)
    got = collect(rx, 1)
    assert len(got) == 1 and got[0].time_boot_s == pytest.approx(0.070)
    with pytest.raises(ValueError):
        got[0].angles[0] = 0.0  # samples are read-only


def test_other_messages_ignored_and_counted(rx: ImuReceiver) -> None:
    codec = dialect.new_codec(None, 1, 200)
    sys_time = bytes(codec.system_time_encode(123, 456).pack(codec))
    plain_udp_send(port_of(rx), sys_time, sys_time, encoded(t_ms=50))
    got = collect(rx, 1)
    assert len(got) == 1 and rx.stats.ignored == 2 and rx.stats.messages == 3


def test_stale_backwards_and_reboot_timestamps(rx: ImuReceiver) -> None:
    with ImuSender(f"udpout:{LOCAL}:{port_of(rx)}") as tx:
        for t_ms in (1000, 1010, 1005, 1010, 1020, 100, 5, 10):
            tx.send_attitude(t_ms, (0.1, 0.2, 0.3), np.zeros(3))
        # the quaternion stream has a clock of its own: same time as ATTITUDE is not stale
        tx.send_attitude_quaternion(10, (0.1, 0.2, 0.3), np.zeros(3))
        # the new clock goes on, the old one stays silent: trusted at its 10th sample (50 ms)
        for t_ms in range(15, 60, 5):
            tx.send_attitude(t_ms, (0.1, 0.2, 0.3), np.zeros(3))
    got = collect(rx, 6)
    times_ms = [round(s.time_boot_s * 1000) for s in got]
    # 1005 (older), 1010 (duplicate), 100 (0.92 s back: within max_clock_jump_s=1) are stale;
    # 5 is 1.015 s back: a reboot candidate, rejected with the next 8 (clock_jumps = 9) until
    # its 10th consistent sample (50) makes it the clock (a clock reset)
    assert times_ms == [1000, 1010, 1020, 10, 50, 55]
    assert [s.kind for s in got][3] == "quaternion"
    assert rx.stats.stale == 3 and rx.stats.clock_jumps == 9 and rx.stats.clock_resets == 1
    assert drain(rx) == []


def test_configurable_clock_jump() -> None:
    rx = make_receiver(max_clock_jump_s=0.05, reboot_confirm_samples=2)
    try:
        with ImuSender(f"udpout:{LOCAL}:{port_of(rx)}") as tx:
            for t_ms in (1000, 960, 900, 905):
                tx.send_attitude(t_ms, (0.1, 0.2, 0.3), np.zeros(3))
        got = collect(rx, 2)
        assert [round(s.time_boot_s * 1000) for s in got] == [1000, 905]
        assert rx.stats.stale == 1 and rx.stats.clock_jumps == 1 and rx.stats.clock_resets == 1
    finally:
        rx.close()


def test_out_of_range_values_counted(rx: ImuReceiver) -> None:
    nan, inf = math.nan, math.inf
    unit_q = np.array(
        attitude.quaternion(attitude.swap_frames(attitude.model_rotation(0.1, 0.2, 0.3)))
    )
    with ImuSender(f"udpout:{LOCAL}:{port_of(rx)}") as tx:
        tx.send_raw_attitude(1, EulerAttitude(nan, 0.0, 0.0, 0.0, 0.0, 0.0))
        tx.send_raw_attitude(2, EulerAttitude(0.0, 0.0, 0.0, 0.0, inf, 0.0))
        tx.send_raw_attitude(3, EulerAttitude(0.0, 0.0, 4.0, 0.0, 0.0, 0.0))  # |yaw| > pi
        tx.send_raw_attitude(4, EulerAttitude(0.0, 1.7, 0.0, 0.0, 0.0, 0.0))  # |pitch| > pi/2
        tx.send_raw_attitude(5, EulerAttitude(0.0, 0.0, 0.0, 100.0, 0.0, 0.0))  # above max_rate
        # level, yaw East, NED pitch +pi/2 = model beta -pi/2: the Euler-rate singularity
        tx.send_raw_attitude(6, EulerAttitude(0.0, math.pi / 2, math.pi / 2, 0.1, 0.0, 0.0))
        tx.send_raw_attitude_quaternion(7, [nan, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        tx.send_raw_attitude_quaternion(8, 1.2 * unit_q, 0.0, 0.0, 0.0)  # non-unit
        tx.send_raw_attitude_quaternion(9, np.zeros(4), 0.0, 0.0, 0.0)
        tx.send_raw_attitude(10, EulerAttitude(0.1, -0.2, 1.0, 0.0, 0.0, 0.0))  # good
    got = collect(rx, 1)
    assert [round(s.time_boot_s * 1000) for s in got] == [10]
    assert drain(rx) == []
    assert rx.stats.out_of_range == 9 and rx.stats.attitudes == 1 and rx.stats.quaternions == 0


def test_bad_values_do_not_advance_the_clock(rx: ImuReceiver) -> None:
    """A rejected sample with a late time_boot_ms must not make the good ones look stale."""
    with ImuSender(f"udpout:{LOCAL}:{port_of(rx)}") as tx:
        tx.send_raw_attitude(900, EulerAttitude(math.nan, 0.0, 0.0, 0.0, 0.0, 0.0))
        tx.send_attitude(100, (0.1, 0.2, 0.3), np.zeros(3))
    got = collect(rx, 1)
    assert len(got) == 1 and rx.stats.stale == 0 and rx.stats.out_of_range == 1


# ---- poll never stalls -------------------------------------------------------------------------
def test_poll_returns_within_timeout_when_nothing_arrives(rx: ImuReceiver) -> None:
    t0 = time.monotonic()
    assert rx.poll(0.1) == []
    assert 0.09 <= time.monotonic() - t0 < 0.5
    t0 = time.monotonic()
    assert rx.poll(0.0) == []
    assert time.monotonic() - t0 < 0.05


def test_flood_of_garbage_is_bounded_per_poll() -> None:
    rx = make_receiver(max_reads_per_poll=100)
    try:
        port = port_of(rx)
        with (
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx,
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe,
        ):
            probe.bind((LOCAL, 0))
            for data in [b"\x00garbage\x01"] * 150 + [encoded(t_ms=60)]:
                tx.sendto(data, (LOCAL, port))
            # then a marker to a probe: once loopback delivered it, it delivered the flood before
            tx.sendto(b"marker", probe.getsockname())
            assert select.select([probe], [], [], 5.0)[0], "loopback delivered nothing in 5 s"
        t0 = time.monotonic()
        first = rx.poll(0.0)
        assert time.monotonic() - t0 < 0.5
        assert first == [] and rx.stats.bad_data == 100 and rx.stats.read_limit_hits == 1
        got = collect(rx, 1)
        assert len(got) == 1 and rx.stats.bad_data == 150
    finally:
        rx.close()


def test_fileno_turns_readable_and_poll_returns_what_is_pending(rx: ImuReceiver) -> None:
    """The thread-free receive path: select on fileno(), then poll() (timeout 0)."""
    fd = rx.fileno()
    assert select.select([fd], [], [], 0.0)[0] == []
    assert rx.poll() == []
    with ImuSender(f"udpout:{LOCAL}:{port_of(rx)}") as tx:
        for i in range(5):
            tx.send_attitude(100 + i, (0.1, -0.2, 0.3 + 0.1 * i), np.zeros(3))
        got: list[AttitudeSample] = []
        deadline = time.monotonic() + 3.0
        while len(got) < 5 and time.monotonic() < deadline:
            if select.select([fd], [], [], deadline - time.monotonic())[0]:
                got += rx.poll()
    assert [round(s.time_boot_s * 1000) for s in got] == [100, 101, 102, 103, 104]  # newest last
    assert got[-1].angles[2] == pytest.approx(0.7, abs=WIRE_TOL)
    assert select.select([fd], [], [], 0.0)[0] == []  # all read
    assert rx.poll() == [] and rx.fileno() == fd


def test_fileno_of_a_tcpin_receiver_follows_its_client() -> None:
    rx = make_receiver(endpoint=f"tcpin:{LOCAL}:0")
    try:
        listening = rx.fileno()
        with ImuSender(f"tcp:{LOCAL}:{port_of(rx)}") as tx:
            assert select.select([listening], [], [], 3.0)[0] == [listening]  # a client waits
            tx.send_attitude(7, (0.1, 0.2, 0.3), np.zeros(3))
            got = collect(rx, 1)
            assert [round(s.time_boot_s * 1000) for s in got] == [7]
            assert rx.fileno() != listening  # the client's socket now
        deadline = time.monotonic() + 3.0
        while rx.stats.peer_disconnects == 0 and time.monotonic() < deadline:
            rx.poll(0.05)
        assert rx.fileno() == listening  # back to listening once the client left
    finally:
        rx.close()


def test_fileno_of_a_closed_receiver_is_a_link_error() -> None:
    rx = make_receiver()
    rx.close()
    with pytest.raises(MavlinkLinkError, match="not open"):
        rx.fileno()


def test_poll_on_a_closed_receiver_is_a_link_error() -> None:
    rx = ImuReceiver(f"udpin:{LOCAL}:0")
    with pytest.raises(MavlinkLinkError, match="not open"):
        rx.poll(0.0)


# ---- heartbeats from the daemon's end; udpin senders learn their peer --------------------------
def test_udpin_sender_learns_the_receiver_from_its_heartbeat() -> None:
    with ImuSender(f"udpin:{LOCAL}:0") as tx:
        address = tx.local_address
        assert address is not None
        tx.send_attitude(1, (0.1, 0.2, 0.3), np.zeros(3))
        assert tx.stats.dropped == 1 and tx.stats.sent == 0  # nobody to send to yet
        rx = make_receiver(endpoint=f"udpout:{LOCAL}:{address[1]}", heartbeat_interval_s=0.05)
        try:
            assert rx.poll(0.0) == [] and rx.stats.heartbeats_sent == 1
            wait_until(tx.service, 3.0, "the receiver's heartbeat at the sender")  # learns it
            tx.send_attitude(2, (0.1, 0.2, 0.3), np.zeros(3))
            assert tx.stats.sent == 1
            got = collect(rx, 1)
            assert [round(s.time_boot_s * 1000) for s in got] == [2]
        finally:
            rx.close()


# ---- endpoints, TCP, errors --------------------------------------------------------------------
def test_tcp_refused_is_one_line_and_retry_succeeds_once_listening(
    capfd: pytest.CaptureFixture[str],
) -> None:
    reserved = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    reserved.bind((LOCAL, 0))  # bound, not listening: connections to it are refused
    port = reserved.getsockname()[1]
    rx = ImuReceiver(ReceiverConfig(f"tcp:{LOCAL}:{port}", heartbeat_interval_s=None))
    with pytest.raises(MavlinkLinkError) as info:
        rx.open()
    message = str(info.value)
    assert "\n" not in message and f"tcp:{LOCAL}:{port}" in message and "refused" in message
    assert rx.try_open() is False and rx.last_error is not None and "\n" not in rx.last_error
    assert not rx.is_open
    reserved.close()
    tx = ImuSender(f"tcpin:{LOCAL}:{port}")
    try:
        assert rx.try_open() is True and rx.is_open and rx.last_error is None
        got: list[AttitudeSample] = []
        deadline = time.monotonic() + 3.0
        i = 0
        while not got and time.monotonic() < deadline:
            i += 1
            tx.send_attitude(i, (0.2, -0.3, 2.0), np.array([0.1, 0.0, -0.1]))
            got = rx.poll(0.02)
        assert got and angle_error(got[0].angles, np.array([0.2, -0.3, 2.0])) < WIRE_TOL
        # the IMU goes away: the next poll reports a lost link (one line) and closes
        tx.close()
        with pytest.raises(MavlinkLinkError) as lost:
            for _ in range(100):
                rx.poll(0.02)
        assert "lost" in str(lost.value) and "\n" not in str(lost.value)
        assert not rx.is_open and rx.stats.link_losses == 1
        # ...and comes back: open again
        tx = ImuSender(f"tcpin:{LOCAL}:{port}")
        assert rx.try_open() and rx.stats.opens == 2
    finally:
        tx.close()
        rx.close()
    assert capfd.readouterr().out == ""  # nothing printed by pymavlink on the way


def test_tcpin_server_survives_its_client_leaving() -> None:
    rx = make_receiver(endpoint=f"tcpin:{LOCAL}:0")
    try:
        port = port_of(rx)
        for round_ in range(2):
            with ImuSender(f"tcp:{LOCAL}:{port}") as tx:
                tx.send_attitude(100 * (round_ + 1), (0.1, 0.2, 0.3), np.zeros(3))
                got = collect(rx, 1)
                assert [round(s.time_boot_s * 1000) for s in got] == [100 * (round_ + 1)]
            rx.poll(0.05)  # sees the client leave, keeps listening
            assert rx.is_open and rx.stats.peer_disconnects == round_ + 1
    finally:
        rx.close()


def test_missing_serial_device_is_one_line() -> None:
    rx = ImuReceiver(ReceiverConfig("/dev/ttyNOSUCHDEVICE0", baud=921600))
    assert rx.try_open() is False
    assert rx.last_error is not None and "\n" not in rx.last_error
    assert "/dev/ttyNOSUCHDEVICE0" in rx.last_error


def test_serial_link_over_a_pty() -> None:
    """A pseudo-terminal stands in for /dev/ttyUSB0: frames in, heartbeats out, unplugging."""
    pytest.importorskip("serial", reason="serial endpoints need pyserial")
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.close(slave)
    rx = ImuReceiver(ReceiverConfig(f"{path},921600", heartbeat_interval_s=0.01))
    try:
        rx.open()
        os.write(master, encoded(t_ms=80) + encoded(t_ms=90))
        got = collect(rx, 2)
        assert [round(s.time_boot_s * 1000) for s in got] == [80, 90]
        assert rx.stats.heartbeats_sent >= 1
        assert os.read(master, 1024)[0] == 0xFD  # our heartbeat went down the line
        os.close(master)  # the device goes away
        master = -1
        with pytest.raises(MavlinkLinkError, match="lost") as lost:
            for _ in range(100):
                rx.poll(0.01)
        assert "\n" not in str(lost.value) and not rx.is_open
    finally:
        rx.close()
        if master >= 0:
            os.close(master)


@pytest.mark.parametrize(
    "endpoint",
    [
        "",
        "flight.tlog",
        "udpin:127.0.0.1",
        "udpin:127.0.0.1:x",
        "udpout:127.0.0.1:0",
        "tcp:127.0.0.1:70000",
        "mcast:",
        "/dev/ttyUSB0,fast",
    ],
)
def test_bad_endpoints_are_config_errors(endpoint: str) -> None:
    with pytest.raises(MavlinkConfigError) as info:
        parse_endpoint(endpoint)
    assert "\n" not in str(info.value)


def test_endpoint_forms() -> None:
    assert parse_endpoint("udp:127.0.0.1:14550").scheme == "udpin"
    serial = parse_endpoint("/dev/ttyUSB0,921600")
    assert (serial.scheme, serial.device, serial.baud) == ("serial", "/dev/ttyUSB0", 921600)
    assert parse_endpoint("/dev/ttyACM0", baud=57600).baud == 57600
    tcp = parse_endpoint("tcp:localhost:5760")
    assert (tcp.scheme, tcp.host, tcp.port, tcp.datagram) == ("tcp", "localhost", 5760, False)


@pytest.mark.parametrize(
    "overrides",
    [
        {"expected_system": 300},
        {"max_clock_jump_s": 0.0},
        {"heartbeat_interval_s": -1.0},
        {"max_reads_per_poll": 0},
        {"source_system": 0},
        {"quaternion_tolerance": math.nan},
    ],
)
def test_bad_receiver_settings_name_the_field(overrides: dict[str, object]) -> None:
    with pytest.raises(MavlinkConfigError) as info:
        ReceiverConfig(f"udpin:{LOCAL}:0", **overrides)
    name = next(iter(overrides))
    assert name in str(info.value) or "source ids" in str(info.value)


def test_bad_sender_arguments() -> None:
    with pytest.raises(MavlinkConfigError):
        ImuSender(f"udpout:{LOCAL}:9", source_system=0)
    with ImuSender(f"udpout:{LOCAL}:9") as tx, pytest.raises(MavlinkConfigError):
        tx.send_attitude(-1, (0.0, 0.0, 0.0), np.zeros(3))
    with ImuSender(f"udpout:{LOCAL}:9") as tx, pytest.raises(MavlinkConfigError):
        tx.send_attitude(1, np.zeros(4), np.zeros(3))
    tx.close()  # idempotent
    assert tx.closed
    with pytest.raises(MavlinkLinkError, match="closed"):
        tx.send_heartbeat()


# ---- across processes --------------------------------------------------------------------------
SENDER_SCRIPT = textwrap.dedent(
    """
    import os, sys, time
    os.environ.pop("MAVLINK20", None)
    from pymavlink import mavutil  # mavutil first, with its MAVLink 1 default
    import numpy as np
    from drivers.mavlink.link import ImuSender

    port, n = int(sys.argv[1]), int(sys.argv[2])
    with ImuSender(f"udpout:127.0.0.1:{port}") as tx:
        tx.send_heartbeat()
        start = time.monotonic()
        for i in range(n):
            while time.monotonic() < start + i * 1e-3:  # 1 kHz
                pass
            angles = (0.4 * np.sin(0.05 * i), -0.3 * np.cos(0.07 * i), 3.0 * np.sin(0.01 * i))
            tx.send_attitude(i + 1, angles, (0.5, -0.25, 0.125))
        print(tx.stats.sent, mavutil.mavlink.WIRE_PROTOCOL_VERSION)
    """
)


@pytest.mark.e2e
def test_sender_in_another_process(rx: ImuReceiver) -> None:
    n = 200
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen(
        [sys.executable, "-c", SENDER_SCRIPT, str(port_of(rx)), str(n)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        got = collect(rx, n, within=15.0)
        out, err = child.communicate(timeout=15.0)
    finally:
        if child.poll() is None:
            child.terminate()
            child.wait(5.0)
    assert child.returncode == 0, err
    assert out.split() == [str(n + 1), "1.0"]  # n + heartbeat sent; mavutil's global stayed v1
    assert len(got) == n and rx.stats.heartbeats == 1 and rx.stats.bad_data == 0
    for sample in got:
        i = round(sample.time_boot_s * 1000) - 1
        angles = np.array([0.4 * np.sin(0.05 * i), -0.3 * np.cos(0.07 * i), 3.0 * np.sin(0.01 * i)])
        assert angle_error(sample.angles, angles) < WIRE_TOL
        expected_rates = attitude.model_rates((0.5, -0.25, 0.125), angles[1], angles[2])
        assert np.abs(sample.rates - np.array(expected_rates)).max() < WIRE_TOL
