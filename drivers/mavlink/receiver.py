"""The controller's end of the IMU link: parses MAVLink 2, filters, converts to the model's angles.

`ImuReceiver.poll` reads what has arrived, parses HEARTBEAT, ATTITUDE and ATTITUDE_QUATERNION,
drops (and counts) what must not reach the controller, and returns `AttitudeSample` objects in
the model's coordinates (alpha, beta, gamma and their rates). Bad input never raises out of
`poll` and never keeps it beyond its timeout; only a lost link (TCP peer gone, serial device
unplugged) raises `MavlinkLinkError`, after which `open` / `try_open` reconnects.

A UDP datagram that holds exactly one good frame of those three is decoded by
`drivers.mavlink.fastcodec` (CRC and signature as pymavlink's, the signing timestamp rule of
`drivers.mavlink.signing`); anything else goes through pymavlink's parser, so odd input is
rejected and counted as it always was. Frames refused by signing are counted and summed up in
one log line per ``signing_log_interval_s`` at most, never one line per frame.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Self

from drivers.closing import Closing
from drivers.mavlink import dialect
from drivers.mavlink.acceptance import SampleFilter
from drivers.mavlink.connection import CodecFile, Connection
from drivers.mavlink.errors import MavlinkLinkError
from drivers.mavlink.fastcodec import LAYOUTS, FastDecoder, message_values
from drivers.mavlink.receiver_config import ReceiverConfig as ReceiverConfig
from drivers.mavlink.receiver_stats import ReceiverStats as ReceiverStats
from drivers.mavlink.refusals import SigningRefusals
from drivers.mavlink.samples import AttitudeSample as AttitudeSample
from drivers.mavlink.samples import HeartbeatInfo as HeartbeatInfo


@dataclass
class _Link:
    """What exists while the receiver is open: the bytes, the codec's file, the codec.

    ``fast`` decodes the plain datagrams (UDP with the fast path on), None otherwise.
    """

    connection: Connection
    file: CodecFile
    codec: Any
    fast: FastDecoder | None


class ImuReceiver(Closing):
    """Receives the IMU's attitude over MAVLink and hands it over in the model's coordinates.

    Parameters
    ----------
    config
        A `ReceiverConfig`, or just an endpoint string (defaults for the rest).
    clock
        Monotonic clock [s]; `time.monotonic` unless a test injects one.
    wall_clock
        Wall clock [s since the Unix epoch] that signing timestamps are compared with and
        this end's own follow; `time.time` unless a test injects one.
    fast_path
        Decode a UDP datagram that holds one good frame of the link's messages with
        `drivers.mavlink.fastcodec.FastDecoder` (the default), everything else with pymavlink's
        parser; False parses everything with pymavlink (the reference the tests and
        `benchmarks/mavlink_codec.py` compare it with). Samples and counters are the same.

    Notes
    -----
    Construction opens nothing: call `open` (raises) or `try_open` (returns False and keeps
    the one-line reason in `last_error`), or use the receiver as a context manager.
    """

    def __init__(
        self,
        config: ReceiverConfig | str,
        clock: Callable[[], float] = time.monotonic,
        *,
        wall_clock: Callable[[], float] = time.time,
        fast_path: bool = True,
    ) -> None:
        self.config = config if isinstance(config, ReceiverConfig) else ReceiverConfig(config)
        self.fast_path = fast_path
        self._wall_clock = wall_clock
        self.stats = ReceiverStats()
        self.last_error: str | None = None
        self._clock = clock
        self._link: _Link | None = None
        self._filter = SampleFilter(self.config, self.stats)
        self._refusals = SigningRefusals(self.config, self.stats, clock)
        self._next_heartbeat = -math.inf
        self._peer_disconnects_before = 0  # from connections already closed
        self._bad_sigs_seen = 0

    # ---- lifecycle ---------------------------------------------------------------------------
    @property
    def last_heartbeat(self) -> HeartbeatInfo | None:
        """The newest accepted HEARTBEAT, or None."""
        return self._filter.last_heartbeat

    @property
    def is_open(self) -> bool:
        """True while the link is open."""
        return self._link is not None

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) of this end's socket while open (handy with ``udpin:...:0``)."""
        return None if self._link is None else self._link.connection.local_address

    def open(self) -> None:
        """Open the endpoint (a no-op when open).

        Raises
        ------
        MavlinkLinkError
            One line, e.g. ``cannot open MAVLink endpoint 'tcp:127.0.0.1:5760': [Errno 111]
            Connection refused``; the daemon logs it and calls `open` again later.
        """
        if self._link is not None:
            return
        cfg = self.config
        connection = Connection(
            cfg.parsed_endpoint,
            baud=cfg.baud,
            connect_timeout=cfg.connect_timeout,
            peer=cfg.peer,
        )
        file = CodecFile(connection)
        codec = dialect.new_codec(
            file,
            cfg.source_system,
            cfg.source_component,
            wall_clock=self._wall_clock,
            signing_window_s=cfg.signing_window_s,
        )
        if cfg.signing_key is not None:
            dialect.enable_signing(codec, cfg.signing_key)
        fast = FastDecoder(codec) if self.fast_path and connection.datagram else None
        self._link = _Link(connection, file, codec, fast)
        self._bad_sigs_seen = 0
        self._next_heartbeat = -math.inf
        self.last_error = None
        self.stats.opens += 1

    def try_open(self) -> bool:
        """`open`, but return False (reason in `last_error`) instead of raising a link error."""
        try:
            self.open()
        except MavlinkLinkError as exc:
            self.last_error = str(exc)
            return False
        return True

    def close(self) -> None:
        """Close the link (idempotent); counters and clock state are kept."""
        if self._link is not None:
            self._peer_disconnects_before += self._link.connection.peer_disconnects
            self._link.connection.close()
        self._link = None

    def __enter__(self) -> Self:
        self.open()
        return self

    # ---- sending -----------------------------------------------------------------------------
    def send_heartbeat(self) -> bool:
        """Send this end's HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) now.

        Returns
        -------
        bool
            False when it was dropped (a ``udpin:`` end that no peer has spoken to yet).
        """
        link = self._require_open()
        sent_before = link.file.stats.sent
        link.codec.heartbeat_send(
            dialect.MAV_TYPE_ONBOARD_CONTROLLER,
            dialect.MAV_AUTOPILOT_INVALID,
            0,
            0,
            dialect.MAV_STATE_ACTIVE,
        )
        sent = link.file.stats.sent > sent_before
        self.stats.heartbeats_sent += int(sent)
        return sent

    # ---- receiving ---------------------------------------------------------------------------
    def fileno(self) -> int:
        """The link's file descriptor, readable when bytes wait: for a loop that ``select``s.

        A loop that reads its sockets itself (no reader thread) waits on it together with its
        other sockets and then calls ``poll()`` (timeout 0: never blocks). A ``tcpin:``
        server's descriptor changes when its client connects or leaves, and every `open`
        makes a new one: ask again after each `poll`.

        Raises
        ------
        MavlinkLinkError
            When the receiver is not open, or the link has no descriptor.
        """
        return self._require_open().connection.fileno()

    def poll(self, timeout: float = 0.0) -> list[AttitudeSample]:
        """Read what has arrived and return the accepted attitude samples, oldest first.

        Waits up to `timeout` [s] for the first accepted sample; once one is in, it drains
        what is already waiting and returns without waiting further. ``poll()`` (timeout 0)
        never blocks: it reads every pending datagram (at most ``max_reads_per_poll``) and
        returns the samples they carried, the newest last; it is the receive path of a loop
        without threads (see `fileno`), and the one the daemon's reader thread runs with a
        timeout.

        Returns
        -------
        list of AttitudeSample
            Possibly empty. HEARTBEATs update `last_heartbeat`; everything is counted in
            `stats`.

        Raises
        ------
        MavlinkLinkError
            Only when the link is not open or was lost (the receiver is then closed; `open`
            again). Bad input never raises.
        """
        link = self._require_open()
        connection = link.connection
        deadline = self._clock() + max(0.0, timeout)
        self._maybe_send_heartbeat()
        samples: list[AttitudeSample] = []
        reads = 0
        while True:
            try:
                data = connection.read()
            except MavlinkLinkError:
                self.stats.link_losses += 1
                self.close()
                raise
            if data:
                reads += 1
                self._feed(link, data, self._clock(), samples)
                if reads < self.config.max_reads_per_poll:
                    continue
                if connection.wait(0.0):
                    self.stats.read_limit_hits += 1
                break
            if samples:
                break
            remaining = deadline - self._clock()
            if remaining <= 0.0:
                break
            connection.wait(remaining)
        if not connection.datagram:  # only a tcpin: server has clients that leave
            self.stats.peer_disconnects = (
                self._peer_disconnects_before + connection.peer_disconnects
            )
        if self._refusals.pending:
            self._refusals.log()
        return samples

    # ---- internals ---------------------------------------------------------------------------
    def _require_open(self) -> _Link:
        if self._link is None:
            raise MavlinkLinkError(
                f"MAVLink endpoint {self.config.endpoint!r} is not open (call open())"
            )
        return self._link

    def _maybe_send_heartbeat(self) -> None:
        interval = self.config.heartbeat_interval_s
        if interval is None:
            return
        now = self._clock()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + interval
            try:
                self.send_heartbeat()
            except MavlinkLinkError:
                self.stats.link_losses += 1
                self.close()
                raise

    def _feed(self, link: _Link, data: bytes, received: float, out: list[AttitudeSample]) -> None:
        stats = self.stats
        accept = self._filter.accept
        stats.bytes_received += len(data)
        if not link.connection.source_allowed:
            stats.wrong_peer += 1
            return
        fast = link.fast
        if fast is not None:
            frame = fast.decode(data)
            if frame is not None:  # one good frame: nothing left for the parser
                stats.messages += 1
                msg_id, system, component, values = frame
                sample = accept(msg_id, system, component, values, received)
                if sample is not None:
                    out.append(sample)
                return
        codec = link.codec
        signing = codec.signing
        msg = codec.parse_char(data)
        while msg is not None:
            bad_sigs = signing.badsig_count
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                if msg.reason == dialect.SIGNATURE_REJECTED:
                    self._refusals.count(signing, self._bad_sigs_seen)
                else:
                    stats.bad_data += 1
                    stats.bad_bytes += len(msg.data)
            else:
                stats.messages += 1
                msg_id = int(msg.get_msgId())
                if msg_id in LAYOUTS and mtype == LAYOUTS[msg_id].name:
                    sample = accept(
                        msg_id,
                        int(msg.get_srcSystem()),
                        int(msg.get_srcComponent()),
                        message_values(msg),
                        received,
                    )
                    if sample is not None:
                        out.append(sample)
                else:
                    stats.ignored += 1
            self._bad_sigs_seen = bad_sigs
            msg = codec.parse_char(b"")
        if link.connection.datagram:
            left = dialect.discard_partial(codec)
            if left:
                stats.bad_data += 1
                stats.bad_bytes += left
