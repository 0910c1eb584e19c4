"""The desk's bench bus: CAN frames in batches over UDP multicast, own echoes dropped by a header.

python-can's ``udp_multicast`` sends one msgpack'd frame per datagram, and every datagram is
delivered to every member of the group, its sender included, each of which unpacks it. On a
desk machine with two cores a multicast ``sendto`` costs tens of microseconds, so a node that
sends nine frames a period pays for nine datagrams and its peers for nine wake-ups and nine
unpackings, own echoes included. :class:`BenchBus` (interface name ``"bench"``) carries a whole
burst in one datagram with a fixed binary layout, and puts a random sender id in a header of
eight bytes that a receiver compares before it unpacks anything: its own echoes cost it one
``recv`` and one comparison.

Datagram layout (little-endian, no padding)::

    header, 8 bytes:   magic b"CB" | version u8 (1) | count u8 (1..MAX_BATCH) | sender u32
    count records of 22 bytes each:
                       timestamp f64 [s, time.time() at the send] | arbitration id u32
                       | dlc u8 (0..8) | flags u8 (bit 0 extended, 1 remote, 2 error frame)
                       | data 8 bytes (the first dlc are the frame's)

Classic CAN only (no FD). The set-up is udp_multicast's: the channel is an IPv4 multicast
group, and the bus belongs inside a private network namespace whose loopback carries the
multicast range (``hil.desk.netns``, TESTBENCH.md); the default port differs from udp_multicast's,
so that the two never read each other's datagrams.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import can

from drivers.can.stats import LinkStats

#: The interface name of this bus in ``[can] interface`` and :func:`drivers.can.bus.open_bus`.
INTERFACE = "bench"

#: The IPv4 group used when none is given (python-can udp_multicast's IPv4 default).
DEFAULT_GROUP = "239.74.163.2"

#: The UDP port used when none is given (udp_multicast uses 43113).
DEFAULT_PORT = 43114

MAGIC = b"CB"
VERSION = 1
HEADER = struct.Struct("<2sBBI")
RECORD = struct.Struct("<dIBB8s")

#: Most frames in one datagram: 8 + 64 * 22 = 1416 bytes, under an Ethernet MTU.
MAX_BATCH = 64

FLAG_EXTENDED = 0x01
FLAG_REMOTE = 0x02
FLAG_ERROR = 0x04
_KNOWN_FLAGS = FLAG_EXTENDED | FLAG_REMOTE | FLAG_ERROR
_MAX_DATAGRAM = HEADER.size + MAX_BATCH * RECORD.size
_RECV_BUFFER = 65536  # larger than any datagram of ours: a longer junk one is still read whole


def encode_batch(msgs: Sequence[can.Message], sender: int, now: float | None = None) -> bytes:
    """One datagram carrying ``msgs`` in order.

    Parameters
    ----------
    msgs
        1 to :data:`MAX_BATCH` classic CAN frames.
    sender
        The sending bus's id, 0 .. 2**32 - 1.
    now
        Timestamp given to frames whose ``timestamp`` is 0 [s, ``time.time()``]; None reads
        the clock.

    Returns
    -------
    bytes
        ``8 + 22 * len(msgs)`` bytes.

    Raises
    ------
    can.CanOperationError
        For an empty or too long batch, an FD frame, more than 8 data bytes, or an
        arbitration id out of its range.
    """
    n = len(msgs)
    if not 1 <= n <= MAX_BATCH:
        raise can.CanOperationError(f"a bench datagram carries 1 to {MAX_BATCH} frames, not {n}")
    stamp = time.time() if now is None else now
    parts = [HEADER.pack(MAGIC, VERSION, n, sender)]
    pack = RECORD.pack
    for msg in msgs:
        if msg.is_fd:
            raise can.CanOperationError("the bench bus carries classic CAN only, not CAN FD")
        data = bytes(msg.data)
        if len(data) > 8 or msg.dlc > 8:
            raise can.CanOperationError(f"a classic CAN frame has at most 8 data bytes: {msg}")
        limit = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
        if not 0 <= msg.arbitration_id <= limit:
            raise can.CanOperationError(
                f"arbitration id 0x{msg.arbitration_id:X} out of range (0..0x{limit:X})"
            )
        flags = (
            (FLAG_EXTENDED if msg.is_extended_id else 0)
            | (FLAG_REMOTE if msg.is_remote_frame else 0)
            | (FLAG_ERROR if msg.is_error_frame else 0)
        )
        dlc = max(msg.dlc, len(data))
        parts.append(
            pack(msg.timestamp or stamp, msg.arbitration_id, dlc, flags, data.ljust(8, b"\0"))
        )
    return b"".join(parts)


def encode_data_batch(
    frames: Sequence[tuple[int, bytes]], sender: int, now: float | None = None
) -> bytes:
    """One datagram carrying standard (11-bit) data frames given as (id, payload) pairs.

    The same bytes as :func:`encode_batch` of the equivalent ``can.Message`` objects (no
    timestamp of their own), without them.

    Parameters
    ----------
    frames
        1 to :data:`MAX_BATCH` pairs (arbitration id 0..0x7FF, payload of 0 to 8 bytes).
    sender
        The sending bus's id, 0 .. 2**32 - 1.
    now
        Timestamp of every frame [s, ``time.time()``]; None reads the clock.

    Raises
    ------
    can.CanOperationError
        For an empty or too long batch, more than 8 data bytes, or an id out of 0..0x7FF.
    """
    n = len(frames)
    if not 1 <= n <= MAX_BATCH:
        raise can.CanOperationError(f"a bench datagram carries 1 to {MAX_BATCH} frames, not {n}")
    stamp = time.time() if now is None else now
    parts = [HEADER.pack(MAGIC, VERSION, n, sender)]
    pack = RECORD.pack
    for ident, data in frames:
        if len(data) > 8 or not 0 <= ident <= 0x7FF:
            raise can.CanOperationError(
                f"not a standard data frame: id 0x{ident:X} with {len(data)} data bytes"
            )
        parts.append(pack(stamp, ident, len(data), 0, data))  # "8s" pads with zero bytes
    return b"".join(parts)


#: One frame of a bench datagram: (timestamp [s], arbitration id, dlc, flags, the dlc data
#: bytes); ``flags`` as in the datagram (:data:`FLAG_EXTENDED`, :data:`FLAG_REMOTE`,
#: :data:`FLAG_ERROR`; 0 for a standard data frame).
Record = tuple[float, int, int, int, bytes]


def decode_records(data: bytes) -> list[Record] | None:
    """The frames of one datagram as records, in order; None when it is no bench datagram.

    Parameters
    ----------
    data
        The datagram.

    Returns
    -------
    list of Record or None
        None for a wrong magic or version, a count that does not match the length, or a
        record out of range (dlc over 8, unknown flags, id too large): nothing of such a
        datagram is used.
    """
    if len(data) < HEADER.size + RECORD.size:
        return None
    magic, version, count, _ = HEADER.unpack_from(data)
    if magic != MAGIC or version != VERSION or len(data) != HEADER.size + count * RECORD.size:
        return None
    out: list[Record] = []
    for stamp, ident, dlc, flags, payload in RECORD.iter_unpack(memoryview(data)[HEADER.size :]):
        if (
            dlc > 8
            or flags & ~_KNOWN_FLAGS
            or ident > (0x1FFFFFFF if flags & FLAG_EXTENDED else 0x7FF)
        ):
            return None
        out.append((stamp, ident, dlc, flags, payload[:dlc]))
    return out


def record_message(record: Record, channel: str | None = None) -> can.Message:
    """The :class:`can.Message` of one record (``channel`` given to it)."""
    stamp, ident, dlc, flags, payload = record
    return can.Message(
        timestamp=stamp,
        arbitration_id=ident,
        is_extended_id=bool(flags & FLAG_EXTENDED),
        is_remote_frame=bool(flags & FLAG_REMOTE),
        is_error_frame=bool(flags & FLAG_ERROR),
        dlc=dlc,
        data=payload,
        channel=channel,
    )


def decode_batch(data: bytes, channel: str | None = None) -> list[can.Message] | None:
    """The frames of one datagram, in order; None when it is not a bench datagram.

    Parameters
    ----------
    data
        The datagram.
    channel
        Given to each frame's ``channel``.

    Returns
    -------
    list of can.Message or None
        None for a wrong magic or version, a count that does not match the length, or a
        record out of range (dlc over 8, unknown flags, id too large): nothing of such a
        datagram is used.
    """
    records = decode_records(data)
    if records is None:
        return None
    return [record_message(r, channel) for r in records]


class BenchBus(can.BusABC):
    """A python-can bus for the desk: batches of frames per UDP multicast datagram.

    Parameters
    ----------
    channel
        The IPv4 multicast group, e.g. ``"239.74.163.2"`` (the default).
    port
        UDP port of the group (:data:`DEFAULT_PORT`).
    ttl
        IPv4 multicast time to live; 0 (the default) keeps every datagram on this host.
    receive_buffer
        ``SO_RCVBUF`` to ask for [bytes]; None keeps the kernel's default.
    fd
        Must be False: the bench bus is classic CAN.
    stats
        Counters updated in place: ``own_dropped`` (own frames, dropped by the header alone)
        and ``undecodable`` (datagrams that were no bench datagram). A
        :class:`~drivers.can.bus.CanEndpoint` hands its own in.
    **kwargs
        For :class:`can.BusABC` (``can_filters``, ...).

    Notes
    -----
    Frames arrive with the timestamp the sender gave them (``time.time()`` at the send when
    the frame had none): on one machine that is the moment the frame was put on the bus.
    :meth:`recv` returns the frames of one datagram one by one; after :meth:`fileno` reports
    readable, read until ``recv(0)`` returns None, as :meth:`CanEndpoint.poll
    <drivers.can.bus.CanEndpoint.poll>` does (the rest of a batch waits in the bus, not in the
    socket). :meth:`recv_records` and :meth:`send_data` move frames as records and (id,
    payload) pairs, with no ``can.Message`` each (`CanEndpoint.poll_frames
    <drivers.can.bus.CanEndpoint.poll_frames>`, `CanEndpoint.send_data
    <drivers.can.bus.CanEndpoint.send_data>`).
    """

    def __init__(
        self,
        channel: str = DEFAULT_GROUP,
        port: int = DEFAULT_PORT,
        ttl: int = 0,
        receive_buffer: int | None = None,
        fd: bool = False,
        stats: LinkStats | None = None,
        **kwargs: Any,
    ) -> None:
        if fd:
            raise can.CanInterfaceNotImplementedError(
                "the bench bus carries classic CAN only (fd must be false)"
            )
        kwargs.pop("receive_own_messages", None)
        group = str(channel)
        try:
            packed_group = socket.inet_aton(group)
        except OSError:
            raise ValueError(f"channel {group!r} is no IPv4 address") from None
        if not 224 <= packed_group[0] <= 239:
            raise ValueError(f"channel {group!r} is no IPv4 multicast group (224.0.0.0/4)")
        super().__init__(group, **kwargs)
        self.channel_info = f"bench {group}:{port}"
        self._can_protocol = can.CanProtocol.CAN_20
        self.stats = stats if stats is not None else LinkStats()
        #: This bus's id in the header of its datagrams.
        self.sender = int.from_bytes(os.urandom(4), "little")
        self._sender_bytes = self.sender.to_bytes(4, "little")
        self._channel = group
        self._dest = (group, port)
        self._pending: deque[Record] = deque()
        self.datagrams_sent = 0
        self.datagrams_received = 0
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            if receive_buffer is not None:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
            sock.bind((group, port))  # this group's datagrams only
            request = packed_group + struct.pack("=I", socket.INADDR_ANY)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, request)
        except OSError as exc:
            sock.close()
            raise can.CanInitializationError(
                f"could not join multicast group {group}:{port}: {exc.strerror or exc}",
                error_code=exc.errno,
            ) from exc
        self._sock = sock

    # ---- sending ----------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send one frame in one datagram (see :meth:`send_batch`)."""
        self.send_batch((msg,), timeout)

    def send_batch(self, msgs: Sequence[can.Message], timeout: float | None = None) -> None:
        """Send up to :data:`MAX_BATCH` frames, in order, in ONE datagram.

        Parameters
        ----------
        msgs
            The frames.
        timeout
            Unused: the datagram is handed to the kernel without waiting; a full socket
            buffer raises at once (errno EAGAIN or ENOBUFS), and the caller retries.

        Raises
        ------
        can.CanOperationError
            A frame the bench bus cannot carry (see :func:`encode_batch`), or the socket's
            error, its errno in ``error_code`` and as the cause.
        """
        self._sendto(encode_batch(msgs, self.sender))

    def send_data(self, frames: Sequence[tuple[int, bytes]]) -> None:
        """Send up to :data:`MAX_BATCH` standard data frames, given as (id, payload) pairs,
        in ONE datagram (see :func:`encode_data_batch`; errors as :meth:`send_batch`)."""
        self._sendto(encode_data_batch(frames, self.sender))

    def _sendto(self, datagram: bytes) -> None:
        try:
            self._sock.sendto(datagram, socket.MSG_DONTWAIT, self._dest)
        except OSError as exc:
            code = exc.errno if exc.errno is not None else errno.EIO
            raise can.CanOperationError(
                f"bench bus send failed: {exc.strerror or exc}", error_code=code
            ) from exc
        self.datagrams_sent += 1

    # ---- receiving --------------------------------------------------------------------
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        pending = self._pending
        if not pending:
            self._receive(timeout)
            if not pending:
                return None, False
        return record_message(pending.popleft(), self._channel), False

    def recv_records(
        self, timeout: float | None = 0.0, max_records: int = MAX_BATCH
    ) -> list[Record]:
        """The next frames from other senders as records, without a :class:`can.Message` each.

        Frames already waiting in the bus (the rest of a datagram) come first; else the call
        waits up to ``timeout`` for a datagram of another sender and returns its frames. Own
        echoes are dropped by the header and undecodable datagrams skipped, both counted as
        in :meth:`recv`. The bus's ``can_filters`` are not applied here: with filters set, use
        :meth:`recv`.

        Parameters
        ----------
        timeout
            Longest wait [s]; 0 polls, None blocks.
        max_records
            Most records returned; the rest of a datagram stays for the next call.

        Returns
        -------
        list of Record
            Oldest first; empty when nothing came within ``timeout``.

        Raises
        ------
        can.CanOperationError
            When the socket fails.
        """
        pending = self._pending
        if not pending:
            self._receive(timeout)
        if len(pending) <= max_records:
            out = list(pending)
            pending.clear()
            return out
        return [pending.popleft() for _ in range(max_records)]

    def _receive(self, timeout: float | None) -> None:
        """Wait up to ``timeout`` [s] for one datagram of another sender; queue its records."""
        sock = self._sock
        deadline: float | None = None
        while True:
            try:
                data = sock.recv(_RECV_BUFFER, socket.MSG_DONTWAIT)
            except BlockingIOError:
                wait: float | None = None
                if timeout is not None:
                    now = time.monotonic()
                    if deadline is None:
                        deadline = now + timeout
                    wait = deadline - now
                    if wait <= 0.0:
                        return
                select.select([sock], [], [], wait)  # retried on EINTR by Python itself
                continue
            except OSError as exc:
                raise can.CanOperationError(
                    f"bench bus receive failed: {exc.strerror or exc}", error_code=exc.errno
                ) from exc
            self.datagrams_received += 1
            if data[4:8] == self._sender_bytes and data[:2] == MAGIC:
                self.stats.own_dropped += data[3]  # own echo: the header alone says so
                continue
            records = decode_records(data)
            if records is None:
                self.stats.undecodable += 1
                continue
            self._pending.extend(records)
            return

    @property
    def group(self) -> str:
        """The IPv4 multicast group (the channel) this bus sends to and receives from."""
        return self._channel

    @property
    def pending(self) -> int:
        """Frames received in a datagram and not yet returned by :meth:`recv`."""
        return len(self._pending)

    def fileno(self) -> int:
        """The socket's descriptor: readable when a datagram (maybe an own one) waits."""
        return self._sock.fileno()

    def shutdown(self) -> None:
        """Leave the group and close the socket; idempotent."""
        super().shutdown()
        self._sock.close()
