"""Signing across restarts, with injected clocks: the sender's timestamp follows the clock, a
fresh receiver accepts a live stream at once and refuses an old capture, clock skew against the
window, and refusals logged at a bounded rate (never by pymavlink, frame by frame).

Every frame travels over UDP on 127.0.0.1 to a real `ImuReceiver`; only the clocks are made up.
"""

from __future__ import annotations

import logging
import select
import socket
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from drivers.mavlink import dialect
from drivers.mavlink.errors import MavlinkConfigError
from drivers.mavlink.link import ImuReceiver, ImuSender, ReceiverConfig
from drivers.mavlink.signing import SigningState, Verdict, signing_timestamp

KEY = bytes(range(32))
LOCAL = "127.0.0.1"
#: The wall clock at t = 0 [s since the Unix epoch] (2025-06-01 UTC).
WALL0 = 1748736000.0


class Clock:
    """One made-up time `t` [s]: `mono` as time.monotonic, `wall` as time.time."""

    def __init__(self, t: float = 0.0, offset_s: float = 0.0) -> None:
        self.t = t
        self.offset_s = offset_s

    def mono(self) -> float:
        return self.t

    def wall(self) -> float:
        return WALL0 + self.t + self.offset_s


def new_receiver(
    clock: Clock, fast_path: bool = True, endpoint: str = f"udpin:{LOCAL}:0", **settings: Any
) -> ImuReceiver:
    cfg = ReceiverConfig(endpoint, heartbeat_interval_s=None, signing_key=KEY, **settings)
    rx = ImuReceiver(cfg, clock=clock.mono, wall_clock=clock.wall, fast_path=fast_path)
    rx.open()
    return rx


@pytest.fixture
def sock() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOCAL, 0))
    yield s
    s.close()


def deliver(s: socket.socket, rx: ImuReceiver, *frames: bytes) -> int:
    """Send each frame to `rx` and poll until it has read it; the samples handed over."""
    got = 0
    for frame in frames:
        address = rx.local_address
        assert address is not None
        expected = rx.stats.bytes_received + len(frame)
        s.sendto(frame, address)
        while rx.stats.bytes_received < expected:
            assert select.select([rx.fileno()], [], [], 2.0)[0], "datagram lost"
            got += len(rx.poll())
    return got


class Imu:
    """Signed ATTITUDE_QUATERNION frames of the IMU (1, 200), stamped by the clock `wall`."""

    def __init__(self, clock: Clock, link_id: int = 0) -> None:
        self.clock = clock
        self.codec = dialect.new_codec(None, 1, 200, wall_clock=clock.wall)
        dialect.enable_signing(self.codec, KEY, link_id)

    def frame(self) -> bytes:
        t_ms = round(self.clock.t * 1000)
        msg = self.codec.attitude_quaternion_encode(t_ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        frame = bytes(msg.pack(self.codec))
        self.codec.seq = (self.codec.seq + 1) % 256
        return frame


def timestamp_of(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


def test_the_signing_timestamp_is_max_of_previous_plus_one_and_now() -> None:
    clock = Clock(100.0)
    imu = Imu(clock)
    now = signing_timestamp(clock.wall())
    standing = [timestamp_of(imu.frame()) for _ in range(3)]
    assert standing == [now, now + 1, now + 2]  # the clock stands: +1 a frame
    clock.t += 1.0
    assert timestamp_of(imu.frame()) == now + 100_000  # it moved 1 s: the clock's value
    clock.t -= 10.0  # stepped back: the timestamp never does
    assert timestamp_of(imu.frame()) == now + 100_001


def test_a_restarted_receiver_accepts_a_long_running_signed_stream_at_once() -> None:
    clock = Clock()
    first = new_receiver(clock)
    address = first.local_address
    assert address is not None
    with ImuSender(f"udpout:{LOCAL}:{address[1]}", signing_key=KEY, wall_clock=clock.wall) as tx:
        start = signing_timestamp(clock.wall())
        accepted = 0
        for k in range(9000):  # 3 minutes at 50 Hz, every frame read by the receiver
            clock.t += 0.02
            expected = first.stats.bytes_received + 1
            tx.send_attitude_quaternion(20 * k, (0.01, 0.0, 0.0), np.zeros(3))
            while first.stats.bytes_received < expected:
                assert select.select([first.fileno()], [], [], 2.0)[0], "datagram lost"
                accepted += len(first.poll())
        assert accepted == 9000
        first.close()
        clock.t += 0.5  # the restart: a new receiver on the same port, the sender goes on
        second = new_receiver(clock, endpoint=f"udpin:{LOCAL}:{address[1]}")
        tx.send_attitude_quaternion(20 * 9000 + 500, (0.01, 0.0, 0.0), np.zeros(3))
        assert select.select([second.fileno()], [], [], 2.0)[0]
        got = second.poll()
    st = second.stats
    assert (len(got), st.quaternions, st.outside_window, st.replayed) == (1, 1, 0, 0)
    link = second._link
    assert link is not None
    assert list(link.codec.signing.stream_timestamps.values()) == [signing_timestamp(clock.wall())]
    second.close()
    # pymavlink's rule, 1 per frame from the start, would have put that frame 180 s behind the
    # clock: outside any window a fresh receiver could allow
    fresh = SigningState(clock.wall)
    assert not fresh.admit((0, 1, 200), start + 9001)
    assert fresh.last_verdict is Verdict.TOO_OLD
    assert fresh.last_offset_s == pytest.approx(-180.5 + 0.09, abs=1e-3)  # 9001 frames: 0.09 s


def test_a_capture_replayed_into_a_fresh_receiver_is_refused_and_counted(
    sock: socket.socket, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    clock = Clock(14.0)
    live = new_receiver(clock)
    imu = Imu(clock)
    capture = []
    for _ in range(400):  # 14 s .. 15.995 s at 200 Hz, read by the running receiver
        capture.append(imu.frame())
        assert deliver(sock, live, capture[-1]) == 1
        clock.t += 0.005
    clock.t = 21.0
    # replayed into the receiver that saw them: not newer than the stream's newest
    assert deliver(sock, live, *capture) == 0
    assert (live.stats.replayed, live.stats.quaternions) == (400, 400)
    live.close()
    # the daemon restarted at 21 s: the capture is 5 to 7 s old, outside the 5 s window
    fresh = new_receiver(clock)
    assert deliver(sock, fresh, *capture) == 0
    st = fresh.stats
    assert (st.outside_window, st.quaternions, st.bad_signature, st.replayed) == (400, 0, 0, 0)
    fresh.close()
    lines = [r.getMessage() for r in caplog.records if r.name == "drivers.mavlink.receiver"]
    assert len(lines) == 2  # one summary per receiver, not one line per frame
    assert "400 frames refused" not in lines[0]  # the first refusal is told at once ...
    assert lines[1].endswith(
        "1 frames refused by signing: outside_window=1 (newest -7.0 s from this end's clock,"
        " window +-5 s)"
    )
    assert not [r for r in caplog.records if r.name.startswith("pymavlink")]
    # the limit: within the window, a fresh receiver cannot tell a capture from the IMU
    clock.t = 18.5
    within = new_receiver(clock)
    assert deliver(sock, within, *capture) == 400
    within.close()


@pytest.mark.parametrize(
    ("offset_s", "window_s", "accepted"),
    [(-4.0, 5.0, 10), (4.0, 5.0, 10), (-6.0, 5.0, 0), (6.0, 5.0, 0), (6.0, 10.0, 10)],
)
def test_a_sender_clock_off_by_more_than_the_window_is_refused(
    sock: socket.socket, offset_s: float, window_s: float, accepted: int
) -> None:
    clock = Clock(50.0)
    rx = new_receiver(clock, signing_window_s=window_s)
    imu = Imu(Clock(50.0, offset_s))
    got = 0
    for _ in range(10):
        got += deliver(sock, rx, imu.frame())
        clock.t += 0.005
        imu.clock.t += 0.005
    assert (got, rx.stats.outside_window) == (accepted, 10 - accepted)
    rx.close()


@pytest.mark.parametrize("fast_path", [True, False], ids=["fast", "pymavlink"])
def test_refusals_are_summed_up_at_a_bounded_rate_and_pymavlink_logs_none(
    sock: socket.socket, caplog: pytest.LogCaptureFixture, fast_path: bool
) -> None:
    caplog.set_level(logging.DEBUG)
    clock = Clock(3.0)
    rx = new_receiver(clock, fast_path=fast_path)
    imu = Imu(clock)
    frame = imu.frame()
    assert deliver(sock, rx, frame) == 1
    for _ in range(1000):  # 2 s of one frame replayed at 500 Hz
        clock.t += 0.002
        deliver(sock, rx, frame)
    assert rx.stats.replayed == 1000
    lines = [r for r in caplog.records if r.name == "drivers.mavlink.receiver"]
    assert [r.getMessage() for r in lines] == [
        f"IMU link {rx.config.endpoint}: 1 frames refused by signing: replayed=1"
    ]
    assert lines[0].levelno == logging.WARNING
    clock.t = 13.5  # the interval (10 s) has passed: the next refusal sums up the rest
    deliver(sock, rx, frame)
    last = [r.getMessage() for r in caplog.records if r.name == "drivers.mavlink.receiver"][-1]
    assert last.endswith("1000 frames refused by signing in the last 10.5 s: replayed=1000")
    assert not [r for r in caplog.records if r.name.startswith("pymavlink")]
    rx.close()


def test_the_window_must_be_a_positive_number() -> None:
    with pytest.raises(MavlinkConfigError, match="signing_window_s"):
        ReceiverConfig(f"udpin:{LOCAL}:0", signing_window_s=0.0)
    with pytest.raises(MavlinkConfigError, match="signing window"):
        dialect.new_codec(None, 1, 200, signing_window_s=float("nan"))
