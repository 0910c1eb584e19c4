"""The IMU link's trust rules: MAVLink 2 signing, the peer filter, frozen and jumping clocks."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.mavlink import dialect
from drivers.mavlink.errors import MavlinkConfigError
from drivers.mavlink.keys import load_signing_key, write_signing_key
from drivers.mavlink.link import AttitudeSample, ImuReceiver, ImuSender, ReceiverConfig

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
LOCAL = "127.0.0.1"


def receiver(**overrides: object) -> ImuReceiver:
    settings: dict[str, object] = {"heartbeat_interval_s": None}
    settings.update(overrides)
    rx = ImuReceiver(ReceiverConfig(f"udpin:{LOCAL}:0", **settings))  # type: ignore[arg-type]
    rx.open()
    return rx


@pytest.fixture
def signed_rx() -> Iterator[ImuReceiver]:
    rx = receiver(signing_key=KEY)
    yield rx
    rx.close()


def port(rx: ImuReceiver) -> int:
    address = rx.local_address
    assert address is not None
    return address[1]


def collect(rx: ImuReceiver, until: int, within: float = 3.0) -> list[AttitudeSample]:
    """Poll until `until` samples or `within` seconds; then drain what is left (50 ms quiet)."""
    out: list[AttitudeSample] = []
    deadline = time.monotonic() + within
    while len(out) < until and time.monotonic() < deadline:
        out.extend(rx.poll(0.05))
    while got := rx.poll(0.05):
        out.extend(got)
    return out


def raw_send(rx: ImuReceiver, *datagrams: bytes, source: str = LOCAL) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((source, 0))
        for d in datagrams:
            s.sendto(d, (LOCAL, port(rx)))


def signed_frame(key: bytes, t_ms: int, timestamp: int | None = None) -> bytes:
    codec = dialect.new_codec(None, 1, 200)
    dialect.enable_signing(codec, key)
    if timestamp is not None:
        codec.signing.timestamp = timestamp
    return bytes(codec.attitude_encode(t_ms, 0.1, -0.2, 1.0, 0.0, 0.0, 0.0).pack(codec))


def test_signed_frames_pass_and_unsigned_or_foreign_ones_are_counted(
    signed_rx: ImuReceiver,
) -> None:
    with ImuSender(f"udpout:{LOCAL}:{port(signed_rx)}", signing_key=KEY) as good:
        good.send_attitude(10, (0.1, 0.2, 0.3), np.zeros(3))
    with ImuSender(f"udpout:{LOCAL}:{port(signed_rx)}") as unsigned:
        unsigned.send_attitude(20, (0.1, 0.2, 0.3), np.zeros(3))
    with ImuSender(f"udpout:{LOCAL}:{port(signed_rx)}", signing_key=OTHER_KEY) as forger:
        forger.send_attitude(30, (0.1, 0.2, 0.3), np.zeros(3))
    codec = dialect.new_codec(None, 1, 200)
    v1 = bytes(codec.attitude_encode(40, 0.1, 0, 0, 0, 0, 0).pack(codec, force_mavlink1=True))
    raw_send(signed_rx, v1)
    got = collect(signed_rx, 1)
    assert [round(s.time_boot_s * 1000) for s in got] == [10]
    st = signed_rx.stats
    assert (st.unsigned, st.bad_signature, st.attitudes, st.bad_data) == (2, 1, 1, 0)


def test_frame_flagged_signed_with_a_zero_signature_is_rejected(signed_rx: ImuReceiver) -> None:
    frame = bytearray(signed_frame(KEY, 10))
    frame[-13:] = bytes(13)  # link id, 48-bit timestamp and signature all zero
    raw_send(signed_rx, bytes(frame), signed_frame(KEY, 20))
    got = collect(signed_rx, 1)
    assert [round(s.time_boot_s * 1000) for s in got] == [20]
    assert signed_rx.stats.bad_signature == 1


def test_forged_future_timestamp_does_not_lock_out_the_real_stream(
    signed_rx: ImuReceiver,
) -> None:
    # pymavlink alone would record the forged timestamp before checking the signature and then
    # reject every real frame as "old"; the signature is checked first here
    forged = bytearray(signed_frame(OTHER_KEY, 10, timestamp=2**47))
    now = dialect.signing_timestamp()
    raw_send(signed_rx, bytes(forged), signed_frame(KEY, 20, now), signed_frame(KEY, 30, now + 1))
    got = collect(signed_rx, 2)
    assert [round(s.time_boot_s * 1000) for s in got] == [20, 30]
    assert signed_rx.stats.bad_signature == 1


def test_replayed_signed_frame_is_rejected(signed_rx: ImuReceiver) -> None:
    frame = signed_frame(KEY, 10)
    raw_send(signed_rx, frame, frame)
    assert len(collect(signed_rx, 1)) == 1
    st = signed_rx.stats
    assert (st.replayed, st.bad_signature) == (1, 0)  # same signing timestamp: a replay


def test_without_a_key_signed_frames_are_not_checked() -> None:
    rx = receiver()
    try:
        frame = bytearray(signed_frame(KEY, 10))
        frame[-6:] = bytes(6)
        raw_send(rx, bytes(frame))
        assert len(collect(rx, 1)) == 1 and rx.stats.bad_signature == 0
    finally:
        rx.close()


def test_peer_filter_drops_datagrams_from_other_addresses() -> None:
    codec = dialect.new_codec(None, 1, 200)
    frame = bytes(codec.attitude_encode(10, 0.1, 0, 0, 0, 0, 0).pack(codec))
    rx = receiver(peer="127.0.0.2")
    try:
        raw_send(rx, frame, source="127.0.0.1")
        raw_send(rx, bytes(codec.attitude_encode(20, 0.1, 0, 0, 0, 0, 0).pack(codec)),
                 source="127.0.0.2")  # fmt: skip
        got = collect(rx, 1)
        assert [round(s.time_boot_s * 1000) for s in got] == [20]
        assert rx.stats.wrong_peer == 1 and rx.stats.messages == 1
    finally:
        rx.close()


def test_identical_samples_count_up_as_repeats() -> None:
    rx = receiver()
    try:
        with ImuSender(f"udpout:{LOCAL}:{port(rx)}") as tx:
            for k in range(101):
                tx.send_attitude(10 + 5 * k, (0.1, 0.2, 0.3), np.zeros(3))
            tx.send_attitude(10 + 5 * 101, (0.1, 0.2, 0.31), np.zeros(3))
        got = collect(rx, 102)
        assert [s.repeats for s in got] == [*range(101), 0]
    finally:
        rx.close()


def test_clock_far_ahead_is_rejected_and_the_real_stream_goes_on() -> None:
    rx = receiver()
    try:
        with ImuSender(f"udpout:{LOCAL}:{port(rx)}") as tx:
            for k in range(20):
                tx.send_attitude(1000 + 5 * k, (0.1, 0.2, 0.3), np.zeros(3))
                if k % 5 == 2:  # a forger with the IMU's ids and a clock 0.5 s ahead
                    tx.send_attitude(1500 + 5 * k, (0.0, 0.05, 0.3), np.zeros(3))
        got = collect(rx, 20)
        assert [round(s.time_boot_s * 1000) for s in got] == [1000 + 5 * k for k in range(20)]
        assert rx.stats.clock_jumps == 4 and rx.stats.clock_resets == 0 and rx.stats.stale == 0
    finally:
        rx.close()


def test_clock_running_backwards_is_never_trusted() -> None:
    rx = receiver()
    try:
        with ImuSender(f"udpout:{LOCAL}:{port(rx)}") as tx:
            tx.send_attitude(5000, (0.1, 0.2, 0.3), np.zeros(3))
            for k in range(30):  # 1.1 s back, and further back each time
                tx.send_attitude(3900 - 5 * k, (0.1, 0.2, 0.3), np.zeros(3))
        got = collect(rx, 1)
        assert len(got) == 1 and rx.stats.clock_resets == 0 and rx.stats.clock_jumps == 30
    finally:
        rx.close()


def test_key_file_hex_or_raw_and_its_errors_never_show_the_key(tmp_path: Path) -> None:
    hex_file = tmp_path / "hex.key"
    write_signing_key(hex_file)
    assert oct(hex_file.stat().st_mode & 0o777) == "0o600"
    assert len(load_signing_key(hex_file)) == 32
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    raw.chmod(0o640)
    assert load_signing_key(raw) == KEY
    short = tmp_path / "short.key"
    short.write_text("ab" * 31)
    short.chmod(0o600)
    with pytest.raises(MavlinkConfigError, match="32 raw bytes or 64 hex digits") as info:
        load_signing_key(short)
    assert "ab" * 31 not in str(info.value)
    raw.chmod(0o644)
    with pytest.raises(MavlinkConfigError, match="readable by every user"):
        load_signing_key(raw)
    with pytest.raises(MavlinkConfigError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")
    with pytest.raises(MavlinkConfigError, match="not a regular file"):
        load_signing_key(tmp_path)
    os.chmod(raw, 0o600)
    with pytest.raises(MavlinkConfigError, match="32 bytes"):
        ReceiverConfig("udpin:127.0.0.1:0", signing_key=b"short")


def _mutations() -> st.SearchStrategy[bytes]:
    good = signed_frame(KEY, 10)
    return st.one_of(
        st.binary(max_size=300),
        st.builds(
            lambda i, b: good[:i] + bytes([b]) + good[i + 1 :],
            st.integers(0, len(good) - 1),
            st.integers(0, 255),
        ),
        st.builds(lambda n: good[:n], st.integers(0, len(good))),
    )


@settings(max_examples=400, deadline=None)
@given(st.lists(_mutations(), min_size=1, max_size=5), st.booleans())
def test_property_the_receive_path_never_raises_and_passes_only_sane_samples(
    datagrams: list[bytes], signing: bool
) -> None:
    rx = ImuReceiver(ReceiverConfig(f"udpin:{LOCAL}:0", signing_key=KEY if signing else None))
    rx.open()
    try:
        link = rx._link
        assert link is not None
        out: list[AttitudeSample] = []
        for i, data in enumerate(datagrams):
            rx._feed(link, data, float(i), out)
        st_ = rx.stats
        assert st_.bytes_received == sum(map(len, datagrams))
        for s in out:
            assert np.all(np.isfinite(s.angles)) and np.all(np.isfinite(s.rates))
            assert (s.system, s.component) == (1, 200) or rx.config.expected_component == 0
        if signing:
            assert st_.attitudes + st_.quaternions <= 1  # only the one good signed frame
    finally:
        rx.close()
