"""The fast MAVLink codec is pymavlink's, byte for byte and counter for counter.

The encoder's frames equal pymavlink's for random messages, signed and unsigned; the decoder
reads what pymavlink reads from them; and two receivers, one on the fast path and one with
every datagram through pymavlink, fed the same good, corrupted, truncated, replayed, forged and
foreign datagrams over UDP on 127.0.0.1, hand over the same samples and count the same.
"""

from __future__ import annotations

import itertools
import math
import random
import select
import socket
import struct
from typing import Any

import numpy as np
import pytest

from drivers.mavlink import dialect
from drivers.mavlink.attitude import (
    EulerAttitude,
    QuaternionAttitude,
    model_rotation,
    ned_attitude,
)
from drivers.mavlink.fastcodec import (
    LAYOUTS,
    MSG_ID_ATTITUDE,
    MSG_ID_ATTITUDE_QUATERNION,
    MSG_ID_HEARTBEAT,
    FastDecoder,
    FastEncoder,
    message_values,
)
from drivers.mavlink.link import AttitudeSample, ImuReceiver, ImuSender, ReceiverConfig

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
LOCAL = "127.0.0.1"
#: The wall clock the tests' codecs start at [s since the Unix epoch] (2025-06-01 UTC).
WALL0 = 1748736000.0


class Wall:
    """An injected wall clock [s since the Unix epoch], moved by the test."""

    def __init__(self, now: float = WALL0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


class Sink:
    """A codec's ``file``: keeps what it is given."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: Any) -> None:
        self.frames.append(bytes(buf))


def codec_pair(key: bytes | None, wall: Wall) -> tuple[Any, Any]:
    """Two codecs in the same state, their signing timestamps following the same clock."""
    a = dialect.new_codec(Sink(), 1, 200, wall_clock=wall)
    b = dialect.new_codec(Sink(), 1, 200, wall_clock=wall)
    if key is not None:
        dialect.enable_signing(a, key)
        dialect.enable_signing(b, key)
    return a, b


def signing_state(codec: Any) -> dict[str, Any]:
    s = codec.signing
    return {
        "timestamp": s.timestamp,
        "stream_timestamps": dict(s.stream_timestamps),
        "counts": (s.sig_count, s.goodsig_count, s.badsig_count),
        "totals": (codec.total_packets_received, codec.total_bytes_received),
        "sent": (codec.seq, codec.total_packets_sent, codec.total_bytes_sent),
    }


def a_float(rnd: random.Random) -> float:
    """A float32-representable value, often one that truncates the frame (zeros) or is odd."""
    choice = rnd.random()
    if choice < 0.25:
        return rnd.choice([0.0, -0.0, 1.0, -1.0, math.nan, math.inf, -math.inf])
    value = rnd.uniform(-4.0, 4.0) * 10 ** rnd.randint(-8, 3)
    return float(np.float32(value))


def same_values(a: tuple[Any, ...], b: tuple[Any, ...]) -> bool:
    """Equal field for field, NaN equal to NaN and the sign of zero included."""
    return [struct.pack("<d", float(x)) for x in a] == [struct.pack("<d", float(x)) for x in b]


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_encoder_frames_are_pymavlinks_and_decode_to_the_same_values(key: bytes | None) -> None:
    rnd = random.Random(7)
    wall = Wall()
    ref, fast = codec_pair(key, wall)
    encoder = FastEncoder(fast)
    sent: list[bytes] = []
    for i in range(3000):
        # a clock that stands (the timestamp counts on by one a frame) or moves on (it jumps)
        wall.now += rnd.choice([0.0, 0.0, 3e-6, 1e-5, 1e-3, 0.5])
        t = rnd.choice([0, 1, 2**32 - 1, rnd.randrange(2**32)])
        v = [a_float(rnd) for _ in range(7)]
        kind = i % 3
        if kind == 0:
            ref.attitude_quaternion_send(t, *v)
            frame = encoder.attitude_quaternion(t, QuaternionAttitude(*v))
        elif kind == 1:
            ref.attitude_send(t, *v[:6])
            frame = encoder.attitude(t, EulerAttitude(*v[:6]))
        else:
            hb = [rnd.randrange(256) for _ in range(6)]
            custom = rnd.choice([0, rnd.randrange(2**32)])
            ref.heartbeat_send(hb[0], hb[1], hb[2], custom, hb[3], hb[4])
            frame = encoder.heartbeat(hb[0], hb[1], hb[2], custom, hb[3], hb[4])
        encoder.sent(frame)
        assert frame == ref.file.frames[-1], f"frame {i}"
        sent.append(frame)
    assert signing_state(fast) == signing_state(ref)
    # a frame whose payload is all zeros keeps one byte, as pymavlink's
    assert len(encoder.heartbeat(0, 0, 0, 0, 0, 0)) == 10 + 1 + 2 + (13 if key else 0)

    if key is not None:  # every frame's timestamp followed the clock: max(previous + 1, now)
        stamps = [int.from_bytes(f[-12:-6], "little") for f in sent]
        assert all(b > a for a, b in itertools.pairwise(stamps))
        assert stamps[-1] >= dialect.signing_timestamp(wall.now) > stamps[0] + 100_000
    receiver_wall = Wall()  # the receivers' clock: where the stream began
    parser = dialect.new_codec(None, 1, 191, wall_clock=receiver_wall)
    other = dialect.new_codec(None, 1, 191, wall_clock=receiver_wall)
    if key is not None:
        dialect.enable_signing(parser, key)
        dialect.enable_signing(other, key)
    decoder = FastDecoder(other)
    kinds = set()
    for frame in sent:
        msg = parser.parse_char(frame)
        got = decoder.decode(frame)
        assert got is not None and msg is not None
        msg_id, system, component, values = got
        assert (msg_id, system, component) == (
            msg.get_msgId(),
            msg.get_srcSystem(),
            msg.get_srcComponent(),
        )
        assert same_values(values, message_values(msg))
        kinds.add(LAYOUTS[msg_id].name)
    assert kinds == {"HEARTBEAT", "ATTITUDE", "ATTITUDE_QUATERNION"}
    assert signing_state(other)["stream_timestamps"] == signing_state(parser)["stream_timestamps"]
    assert signing_state(other)["counts"] == signing_state(parser)["counts"]
    assert signing_state(other)["totals"] == signing_state(parser)["totals"]


def test_the_sender_puts_the_same_bytes_on_the_wire_either_way() -> None:
    """ImuSender with and without the fast path: the same datagrams, for every send method."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind((LOCAL, 0))
    sink.settimeout(2.0)
    port = sink.getsockname()[1]
    received: list[list[bytes]] = []
    for fast in (False, True):
        rng = np.random.default_rng(3)
        got: list[bytes] = []
        with ImuSender(  # both runs: the same signing clock
            f"udpout:{LOCAL}:{port}", signing_key=KEY, wall_clock=Wall(), fast_path=fast
        ) as tx:
            for i in range(200):
                angles = rng.uniform(-1.2, 1.2, 3)
                omega = rng.normal(size=3)
                R = np.reshape(model_rotation(*angles), (3, 3))
                tx.send_attitude_quaternion(i, R, omega)
                tx.send_attitude(i, R, omega)
                tx.send_attitude(i, angles, omega)
                tx.send_raw_attitude_quaternion(i, (1.0, 0.0, 0.0, 0.0), 0.0, -0.0, math.nan)
                tx.send_raw_attitude(i, EulerAttitude(math.inf, 0.0, 0.0, 0.0, 0.0, 0.0))
                if i % 50 == 0:
                    tx.send_heartbeat()
                got.extend(sink.recv(1024) for _ in range(6 if i % 50 == 0 else 5))
            assert tx.stats.sent == len(got)
        received.append(got)
    sink.close()
    assert len(received[0]) == 1004
    assert received[0] == received[1]


# ---- the two receivers ---------------------------------------------------------------------
ATT = ned_attitude(model_rotation(0.2, -0.1, 0.4), (0.1, 0.2, -0.3))


class Imu:
    """Frames from a pymavlink codec, made (and, with a key, signed) in the order asked for."""

    def __init__(self, key: bytes | None, wall: Wall, link_id: int = 0) -> None:
        self.codec = dialect.new_codec(None, 1, 200, wall_clock=wall)
        if key is not None:
            dialect.enable_signing(self.codec, key, link_id)

    def pack(self, msg: Any) -> bytes:
        frame = bytes(msg.pack(self.codec))
        self.codec.seq = (self.codec.seq + 1) % 256
        return frame

    def quaternion(self, t_ms: int, w: float = ATT.quaternion[0]) -> bytes:
        _, x, y, z = ATT.quaternion
        return self.pack(
            self.codec.attitude_quaternion_encode(t_ms, w, x, y, z, ATT.p, ATT.q, ATT.r)
        )

    def euler(self, t_ms: int, p: float = 0.0) -> bytes:
        return self.pack(self.codec.attitude_encode(t_ms, ATT.roll, ATT.pitch, ATT.yaw, p, 0, 0))


def odd_datagrams(key: bytes | None, wall: Wall) -> list[bytes]:
    """Good, corrupted, truncated, doubled, replayed, foreign and garbage datagrams, in order.

    With a key, every frame is signed when it is made (at `wall`), so the signing timestamps
    rise in the order the good frames are first sent; two more streams (link ids 1 and 2)
    come from clocks 60 s behind and 60 s ahead of `wall`.
    """
    imu, foreign = Imu(key, wall), Imu(OTHER_KEY if key is not None else KEY, wall)
    mav1 = dialect.new_codec(None, 1, 200)
    v1 = bytes(mav1.attitude_encode(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav1, force_mavlink1=True))

    def flip(frame: bytes, index: int) -> bytes:
        b = bytearray(frame)
        b[index] ^= 0x40
        return bytes(b)

    hb = imu.pack(imu.codec.heartbeat_encode(0, 8, 0, 0, 4))
    q1, a1 = imu.quaternion(10), imu.euler(10)
    longer = bytearray(hb[: 10 + 1])  # header and the first byte of HEARTBEAT's payload
    longer[1] = 12  # a payload longer than HEARTBEAT's 9 bytes (pymavlink: bad CRC)
    longer += bytes(13)
    out = [
        hb,
        q1,
        a1,
        q1,  # a duplicate: stale (with signing: a replay)
        flip(q1, 20),  # payload corrupted: bad CRC
        flip(q1, len(q1) - 1),  # the last byte: the signature, or the CRC
        flip(q1, 2),  # unknown incompat flags
        q1[:-1],  # truncated
        q1 + q1,  # two frames in one datagram
        imu.quaternion(20) + b"\x00\x01",  # trailing garbage
        b"\x01\x02\x03" + imu.euler(20),  # leading garbage
        b"\xfd",
        b"\xfd\x05",
        bytes(range(40)),
        v1,  # MAVLink 1 (unsigned)
        foreign.quaternion(30),  # another key, or signed where signing is off
        imu.pack(imu.codec.system_time_encode(1, 2)),  # another message type
        imu.quaternion(31, w=math.nan),
        imu.euler(32, p=99.0),  # a rate above max_rate
        bytes(longer),
    ]
    imu.codec.srcSystem = 7
    out.append(imu.euler(33))
    imu.codec.srcSystem = 1
    if key is not None:
        out += [
            Imu(key, Wall(wall.now - 60.0), link_id=1).quaternion(34),  # an old capture
            Imu(key, Wall(wall.now + 60.0), link_id=2).quaternion(35),  # a clock ahead
        ]
    out += [imu.quaternion(40), imu.euler(40), imu.quaternion(50), imu.euler(50)]
    return out


def sample_fields(s: AttitudeSample) -> tuple[Any, ...]:
    return (s.time_boot_s, s.kind, s.system, s.component, s.repeats, *s.angles, *s.rates)


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_fast_and_pymavlink_receivers_hand_over_and_count_the_same(key: bytes | None) -> None:
    now = [100.0]
    wall = Wall()
    receivers = [
        ImuReceiver(
            ReceiverConfig(f"udpin:{LOCAL}:0", heartbeat_interval_s=None, signing_key=key),
            clock=lambda: now[0],
            wall_clock=lambda: wall.now + now[0],
            fast_path=fast,
        )
        for fast in (False, True)
    ]
    samples: list[list[tuple[Any, ...]]] = [[], []]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for rx in receivers:
            rx.open()
        datagrams = odd_datagrams(key, Wall(wall.now + now[0]))
        for datagram in datagrams:
            now[0] += 0.005
            for k, rx in enumerate(receivers):
                address = rx.local_address
                assert address is not None
                expected = rx.stats.bytes_received + len(datagram)
                tx.sendto(datagram, address)
                while rx.stats.bytes_received < expected:
                    assert select.select([rx.fileno()], [], [], 2.0)[0], "datagram lost"
                    samples[k].extend(sample_fields(s) for s in rx.poll())
    slow, fast = receivers
    assert slow.stats.as_dict() == fast.stats.as_dict()
    assert same_values(
        tuple(x for s in samples[0] for x in s if not isinstance(x, str)),
        tuple(x for s in samples[1] for x in s if not isinstance(x, str)),
    )
    assert [s[1] for s in samples[0]] == [s[1] for s in samples[1]]
    assert slow.last_heartbeat is not None and fast.last_heartbeat is not None
    assert slow.last_heartbeat == fast.last_heartbeat
    # the sequence's outcomes, worked out datagram by datagram (see odd_datagrams)
    counts = {k: v for k, v in fast.stats.as_dict().items() if v and k != "bytes_received"}
    common = {"opens": 1, "heartbeats": 1, "ignored": 1, "wrong_system": 1, "out_of_range": 2}
    if key is None:
        # the duplicate, the pair and the MAVLink 1 frame are stale; the foreign one is a sample
        assert counts == {
            **common,
            "messages": 18,
            "quaternions": 5,
            "attitudes": 4,
            "stale": 4,
            "bad_data": 10,
            "bad_bytes": 247,
        }
    else:
        # the duplicate and the pair are replays, the flipped last byte and the foreign key bad
        # signatures, the streams 60 s behind and ahead outside the window; the MAVLink 1
        # frame is unsigned
        assert counts == {
            **common,
            "messages": 13,
            "quaternions": 4,
            "attitudes": 4,
            "bad_signature": 2,
            "replayed": 3,
            "outside_window": 2,
            "unsigned": 1,
            "bad_data": 9,
            "bad_bytes": 242,
        }
    codecs = [rx._link.codec for rx in receivers if rx._link is not None]
    assert len(codecs) == 2 and signing_state(codecs[0]) == signing_state(codecs[1])
    for rx in receivers:
        rx.close()


def test_a_sample_built_on_the_fast_path_is_a_frozen_attitude_sample() -> None:
    now = [5.0]
    with (
        ImuReceiver(
            ReceiverConfig(f"udpin:{LOCAL}:0", heartbeat_interval_s=None), clock=lambda: now[0]
        ) as rx,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx,
    ):
        address = rx.local_address
        assert address is not None
        tx.sendto(Imu(None, Wall()).quaternion(10), address)
        assert select.select([rx.fileno()], [], [], 2.0)[0]
        (sample,) = rx.poll()
    assert type(sample) is AttitudeSample
    assert sample == AttitudeSample(
        sample.time_boot_s,
        sample.received_monotonic,
        sample.angles,
        sample.rates,
        sample.kind,
        sample.system,
        sample.component,
        sample.repeats,
    )
    assert (sample.time_boot_s, sample.received_monotonic, sample.kind) == (0.01, 5.0, "quaternion")
    with pytest.raises(AttributeError):
        sample.kind = "attitude"  # type: ignore[misc]
    with pytest.raises(ValueError):
        sample.angles[0] = 1.0
    np.testing.assert_allclose(sample.angles, [0.2, -0.1, 0.4], atol=1e-6)


def test_layouts_come_from_the_dialect() -> None:
    for msg_id, name, size, extra in (
        (MSG_ID_HEARTBEAT, "HEARTBEAT", 9, 50),
        (MSG_ID_ATTITUDE, "ATTITUDE", 28, 39),
        (MSG_ID_ATTITUDE_QUATERNION, "ATTITUDE_QUATERNION", 48, 246),
    ):
        layout = LAYOUTS[msg_id]
        assert (layout.name, layout.payload.size, layout.crc_extra) == (name, size, extra)
