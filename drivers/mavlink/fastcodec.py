"""A precompiled MAVLink 2 codec for the frames this link carries, beside pymavlink's.

pymavlink parses byte by byte in Python and builds a message object per frame; on the IMU's
path (one ATTITUDE_QUATERNION or ATTITUDE per period, a HEARTBEAT per second) that is most of
the cost of a sample. `FastEncoder` and `FastDecoder` do the same work for HEARTBEAT (0),
ATTITUDE (30) and ATTITUDE_QUATERNION (31) with precompiled ``struct``s, pymavlink's own CRC
function (``fastcrc``'s MCRF4XX when installed) and one SHA-256 per signed frame.

Everything about a message comes from the generated dialect (`drivers.mavlink.dialect`): its
payload ``struct``, length and CRC_EXTRA, so the two codecs cannot disagree on the format.
Both work on the state of a pymavlink codec (sequence number, signing key, timestamps, the
replay table, the signature counters) and leave it as that codec would, so frames sent or
parsed either way interleave.

The decoder handles only the plain case: one UDP datagram holding exactly one well-formed
MAVLink 2 frame of a known id, CRC good and, with signing on, a good signature with a fresh
timestamp. It returns None for anything else, *without changing any state*, and the caller
hands the datagram to pymavlink's parser, which rejects and counts it. The signing
timestamp rule is the codec's own (`drivers.mavlink.signing.SigningState.admit`), asked by
both parsers.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from collections.abc import Callable
from typing import Any, NamedTuple

from drivers.mavlink import dialect
from drivers.mavlink.attitude import EulerAttitude, QuaternionAttitude

_common = dialect.mavlink

#: MAVLink 2 start-of-frame byte.
MAGIC_V2 = int(_common.PROTOCOL_MARKER_V2)  # 253
#: MAVLink 2 header length [bytes] (magic .. msgid).
HEADER_LEN = int(_common.HEADER_LEN_V2)  # 10
#: CRC length [bytes].
CRC_LEN = 2
#: Signature block length [bytes]: link id (1), timestamp (6), signature (6).
SIGNATURE_LEN = int(_common.MAVLINK_SIGNATURE_BLOCK_LEN)  # 13
#: incompat_flags bit of a signed frame.
IFLAG_SIGNED = int(_common.MAVLINK_IFLAG_SIGNED)  # 1

MSG_ID_HEARTBEAT = int(_common.MAVLINK_MSG_ID_HEARTBEAT)  # 0
MSG_ID_ATTITUDE = int(_common.MAVLINK_MSG_ID_ATTITUDE)  # 30
MSG_ID_ATTITUDE_QUATERNION = int(_common.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)  # 31

_HEADER = struct.Struct("<BBBBBBBHB")
_SIGN_PREFIX = struct.Struct("<BQ")


def _python_crc(data: bytes, crc: int) -> int:
    x = _common.x25crc()
    x.crc = crc
    x.accumulate(data)
    return int(x.crc)


#: CRC-16/MCRF4XX (MAVLink's x25 checksum) of `data` continuing from `crc`: pymavlink's own
#: choice (``fastcrc`` when installed, its pure-Python loop otherwise).
crc16: Callable[[bytes, int], int] = _common.mcrf4xx if _common.mcrf4xx is not None else _python_crc


class MessageLayout(NamedTuple):
    """The wire layout of one message, read from the generated dialect.

    Attributes
    ----------
    msg_id
        MAVLink message id.
    name
        Its name (``ATTITUDE_QUATERNION``...).
    crc_extra
        The CRC_EXTRA byte appended to the CRC's input.
    extra
        The same as one ``bytes`` object.
    payload
        The payload's ``struct`` (fields in wire order: by size, largest first).
    fields
        The field names in that order (an array field is one name holding several values).
    """

    msg_id: int
    name: str
    crc_extra: int
    extra: bytes
    payload: struct.Struct
    fields: tuple[str, ...]


def _layout(msg_id: int) -> MessageLayout:
    cls = _common.mavlink_map[msg_id]
    packer = struct.Struct(cls.unpacker.format)
    return MessageLayout(
        msg_id,
        str(cls.msgname),
        int(cls.crc_extra),
        bytes([int(cls.crc_extra)]),
        packer,
        tuple(cls.ordered_fieldnames),
    )


#: The messages both codecs handle, by id.
LAYOUTS: dict[int, MessageLayout] = {
    i: _layout(i) for i in (MSG_ID_HEARTBEAT, MSG_ID_ATTITUDE, MSG_ID_ATTITUDE_QUATERNION)
}

# The receiver and sender index payload tuples by position: make sure the dialect agrees.
_EXPECTED_FIELDS = {
    MSG_ID_HEARTBEAT: (
        "custom_mode",
        "type",
        "autopilot",
        "base_mode",
        "system_status",
        "mavlink_version",
    ),
    MSG_ID_ATTITUDE: (
        "time_boot_ms",
        "roll",
        "pitch",
        "yaw",
        "rollspeed",
        "pitchspeed",
        "yawspeed",
    ),
    MSG_ID_ATTITUDE_QUATERNION: (
        "time_boot_ms",
        "q1",
        "q2",
        "q3",
        "q4",
        "rollspeed",
        "pitchspeed",
        "yawspeed",
        "repr_offset_q",
    ),
}
for _id, _names in _EXPECTED_FIELDS.items():
    if LAYOUTS[_id].fields != _names:  # pragma: no cover - a pymavlink with another dialect
        raise ImportError(
            f"pymavlink's {LAYOUTS[_id].name} has fields {LAYOUTS[_id].fields}, expected {_names}"
        )

_ZEROS = bytes(max(layout.payload.size for layout in LAYOUTS.values()))


#: One decoded frame: (msg_id, system, component, values), with `values` the payload's fields
#: in wire order (`MessageLayout.fields`, an array field spread over its elements). A plain
#: tuple, because a NamedTuple's construction is a Python call per frame.
Frame = tuple[int, int, int, tuple[Any, ...]]


def message_values(msg: Any) -> tuple[Any, ...]:
    """A pymavlink message's fields in wire order, spread as `Frame.values` has them."""
    out: list[Any] = []
    for name in LAYOUTS[int(msg.get_msgId())].fields:
        value = getattr(msg, name)
        if isinstance(value, list):
            out.extend(value)
        else:
            out.append(value)
    return tuple(out)


class FastEncoder:
    """Packs HEARTBEAT, ATTITUDE and ATTITUDE_QUATERNION exactly as a pymavlink codec would.

    Parameters
    ----------
    codec
        The pymavlink codec whose ids, sequence number and signing state are used and advanced
        (``dialect.new_codec``, optionally with ``dialect.enable_signing``).

    Notes
    -----
    `pack` does what pymavlink's ``msg.pack(codec)`` does (signing timestamp advanced),
    `sent` what ``codec.send`` does after the write (sequence number and byte counters
    advanced): a frame is byte for byte the one pymavlink would have sent in its place.
    """

    def __init__(self, codec: Any) -> None:
        self._codec = codec
        self._signing = codec.signing
        self._hb = LAYOUTS[MSG_ID_HEARTBEAT]
        self._att = LAYOUTS[MSG_ID_ATTITUDE]
        self._attq = LAYOUTS[MSG_ID_ATTITUDE_QUATERNION]

    def pack(self, layout: MessageLayout, payload: bytes) -> bytes:
        """One complete frame (header, payload without trailing zeros, CRC, signature).

        Parameters
        ----------
        layout
            The message's `MessageLayout`.
        payload
            Its full payload (``layout.payload.pack(...)``).

        Returns
        -------
        bytes
            The frame; with signing on, signed with the codec's signing timestamp, max(previous
            + 1, now) (`drivers.mavlink.signing.SigningState`).
        """
        codec = self._codec
        signing = self._signing
        body = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 truncation, >= 1 byte
        sign = bool(signing.sign_outgoing)
        frame = (
            _HEADER.pack(
                MAGIC_V2,
                len(body),
                IFLAG_SIGNED if sign else 0,
                0,
                codec.seq,
                codec.srcSystem,
                codec.srcComponent,
                layout.msg_id & 0xFFFF,
                layout.msg_id >> 16,
            )
            + body
        )
        crc = crc16(layout.extra, crc16(frame[1:], 0xFFFF))
        frame += bytes((crc & 0xFF, crc >> 8))
        if sign:
            timestamp = signing.timestamp  # max(previous + 1, now): see drivers.mavlink.signing
            frame += _SIGN_PREFIX.pack(signing.link_id, timestamp)[:7]
            frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
            signing.timestamp = timestamp + 1
        return frame

    def sent(self, frame: bytes) -> None:
        """Account for `frame` having been written, as pymavlink's ``send`` does."""
        codec = self._codec
        codec.seq = (codec.seq + 1) % 256
        codec.total_packets_sent += 1
        codec.total_bytes_sent += len(frame)

    def heartbeat(
        self,
        mav_type: int,
        autopilot: int,
        base_mode: int,
        custom_mode: int,
        system_status: int,
        mavlink_version: int = 3,
    ) -> bytes:
        """HEARTBEAT frame (arguments as pymavlink's ``heartbeat_send``)."""
        payload = self._hb.payload.pack(
            custom_mode, mav_type, autopilot, base_mode, system_status, mavlink_version
        )
        return self.pack(self._hb, payload)

    def attitude(self, time_boot_ms: int, att: EulerAttitude) -> bytes:
        """ATTITUDE frame: time [ms], ZYX Euler angles [rad] and FRD body rates [rad/s]."""
        payload = self._att.payload.pack(time_boot_ms, *att)
        return self.pack(self._att, payload)

    def attitude_quaternion(self, time_boot_ms: int, att: QuaternionAttitude) -> bytes:
        """ATTITUDE_QUATERNION frame: time [ms], (w, x, y, z) and FRD body rates [rad/s].

        ``repr_offset_q`` is (0, 0, 0, 0), as pymavlink's default.
        """
        payload = self._attq.payload.pack(time_boot_ms, *att, 0, 0, 0, 0)
        return self.pack(self._attq, payload)


class FastDecoder:
    """Decodes a datagram that holds exactly one good frame of `LAYOUTS`; None for the rest.

    Parameters
    ----------
    codec
        The pymavlink codec that parses everything else: its signing key, replay table
        (``stream_timestamps``), timestamp and signature counters are read and, for a frame
        accepted here, advanced exactly as its parser would.
    """

    def __init__(self, codec: Any) -> None:
        self._codec = codec
        self._signing = codec.signing

    def decode(self, data: bytes) -> Frame | None:
        """The frame in `data`, or None (state untouched) when pymavlink must look at it.

        Parameters
        ----------
        data
            One whole UDP datagram.

        Returns
        -------
        Frame or None
            None for: not exactly one MAVLink 2 frame, an unknown id or a payload longer than
            the message's, a bad CRC, unknown incompat flags, and with signing on an unsigned
            frame, a wrong signature or a timestamp its signing rule refuses.
        """
        n = len(data)
        if n < HEADER_LEN + CRC_LEN:
            return None
        magic, mlen, flags, _, _, system, component, id_low, id_high = _HEADER.unpack_from(data)
        if magic != MAGIC_V2:
            return None
        if flags == 0:
            if n != HEADER_LEN + CRC_LEN + mlen:
                return None
        elif flags == IFLAG_SIGNED:
            if n != HEADER_LEN + CRC_LEN + SIGNATURE_LEN + mlen:
                return None
        else:
            return None
        layout = LAYOUTS.get(id_low | (id_high << 16))
        if layout is None:
            return None
        size = layout.payload.size
        if mlen > size:
            return None
        end = HEADER_LEN + mlen
        if crc16(layout.extra, crc16(data[1:end], 0xFFFF)) != data[end] | (data[end + 1] << 8):
            return None
        signing = self._signing
        key = signing.secret_key
        if flags:
            if key is not None:
                digest = hashlib.sha256(key + data[:-6]).digest()[:6]
                if not hmac.compare_digest(digest, data[-6:]):
                    return None
                timestamp = int.from_bytes(data[n - 12 : n - 6], "little")
                stream = (data[n - 13], system, component)
                if not signing.admit(stream, timestamp):
                    return None  # pymavlink's parser refuses it again, and it is counted
                signing.goodsig_count += 1
            signing.sig_count += 1
        elif key is not None:
            return None
        if mlen < size:
            values = layout.payload.unpack(data[HEADER_LEN:end] + _ZEROS[: size - mlen])
        else:
            values = layout.payload.unpack_from(data, HEADER_LEN)
        codec = self._codec
        codec.total_bytes_received += n
        codec.total_packets_received += 1
        return layout.msg_id, system, component, values
