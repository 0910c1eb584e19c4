"""Receiving on an owned bus: frames that are not the owner's own, one by one or decoded."""

from __future__ import annotations

import time
from typing import Generic, NamedTuple, TypeVar

import can

from drivers.can import benchbus
from drivers.can.benchbus import BenchBus
from drivers.can.causes import UNDECODABLE_MARK, describe
from drivers.can.errors import FrameError
from drivers.can.message import FrameDecoder, decode_message
from drivers.can.owned_bus import OwnedBus

F = TypeVar("F")


class PolledFrames(NamedTuple, Generic[F]):
    """What one :meth:`BusReceiver.poll_frames` call received.

    Attributes
    ----------
    frames
        The decoded frames, oldest first.
    rejected
        The error of each received frame that did not decode, oldest first.
    """

    frames: list[F]
    rejected: list[FrameError]


class BusReceiver(OwnedBus):
    """The receiving half of :class:`~drivers.can.bus.CanEndpoint`: own frames dropped and
    counted (``udp_multicast`` loops every frame back to its sender)."""

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Return the next frame that is not this node's own, or None after ``timeout`` [s].

        ``timeout=0`` polls; None blocks. The timeout bounds the whole call, however many own
        frames are dropped meanwhile.

        Raises
        ------
        BusError
            When the bus is closed or fails.
        """
        bus = self._open_bus()
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                msg = bus.recv(remaining)
            except can.CanOperationError as exc:
                if UNDECODABLE_MARK not in str(exc):
                    raise self._error(f"receive failed: {describe(exc)}") from exc
                self.stats.undecodable += 1  # one bad datagram on udp_multicast: skip it
                continue
            except can.CanError as exc:
                raise self._error(f"receive failed: {describe(exc)}") from exc
            if msg is None:
                return None
            if self._is_own(msg):
                self.stats.own_dropped += 1
                continue
            return msg

    def drain(self, max_frames: int = 10_000) -> list[can.Message]:
        """Return the frames already waiting (not this node's own), without blocking.

        Parameters
        ----------
        max_frames
            Stop after this many, even if more wait (bounds the call under a flood).

        Returns
        -------
        list of can.Message
            Oldest first; empty when nothing waits.
        """
        out: list[can.Message] = []
        while len(out) < max_frames:
            msg = self.recv(0.0)
            if msg is None:
                break
            out.append(msg)
        return out

    def poll(self, timeout: float = 0.0, max_frames: int = 10_000) -> list[can.Message]:
        """Wait up to ``timeout`` [s] for a frame, then return it and every frame already waiting.

        The receive path of a loop that reads its sockets itself (no reader thread): wait on
        :meth:`fileno` with ``select``/``selectors`` together with the loop's other sockets, or
        call ``poll(0.0)`` once a cycle. Own frames are dropped and counted as in :meth:`recv`.

        Parameters
        ----------
        timeout
            Longest wait for the first frame [s]; 0 never blocks.
        max_frames
            Largest number of frames returned (see :meth:`drain`).

        Returns
        -------
        list of can.Message
            Oldest first; empty when none came within ``timeout``.

        Raises
        ------
        BusError
            When the bus is closed or fails.
        """
        first = self.recv(timeout)
        if first is None:
            return []
        return [first, *self.drain(max_frames - 1)] if max_frames > 1 else [first]

    def poll_frames(
        self, decoder: FrameDecoder[F], timeout: float = 0.0, max_frames: int = 10_000
    ) -> PolledFrames[F]:
        """:meth:`poll`, decoded: wait up to ``timeout`` [s], then decode every frame waiting.

        The batch receive path. On the bench bus (:mod:`drivers.can.benchbus`, no
        ``can_filters`` set) each datagram's records go straight to
        ``decoder.decode(arbitration_id, data)``, with no :class:`can.Message` per frame;
        own echoes are dropped by the datagram's header first, then frames with one of
        :attr:`own_ids` (another sender using our ids) as in :meth:`recv`. A record that is
        not a standard data frame (extended, remote, error) is refused from its message by
        :func:`~drivers.can.message.decode_message`. Any other interface takes the
        per-message path: :meth:`poll`, then ``decode_message`` of each. Both paths give the
        same frames, the same counters and the same errors.

        Parameters
        ----------
        decoder
            Decodes frames, e.g. a :class:`~drivers.can.protocol.CanProtocol` (which counts
            each outcome in its ``stats``).
        timeout
            Longest wait for the first frame [s]; 0 never blocks.
        max_frames
            Largest number of frames read in one call (bounds it under a flood); own frames
            dropped do not count.

        Returns
        -------
        PolledFrames
            ``frames``: the decoded frames, oldest first; ``rejected``: the `FrameError` of
            each frame that did not decode, oldest first (usually empty).

        Raises
        ------
        BusError
            When the bus is closed or fails.
        """
        bus = self._open_bus()
        if isinstance(bus, BenchBus) and not bus.filters:
            return self._poll_records(bus, decoder, timeout, max_frames)
        frames: list[F] = []
        rejected: list[FrameError] = []
        for msg in self.poll(timeout, max_frames):
            try:
                frames.append(decode_message(decoder, msg))
            except FrameError as exc:
                rejected.append(exc)
        return PolledFrames(frames, rejected)

    def _poll_records(
        self, bus: BenchBus, decoder: FrameDecoder[F], timeout: float, max_frames: int
    ) -> PolledFrames[F]:
        """:meth:`poll_frames` on the bench bus: its records decoded by id and payload."""
        frames: list[F] = []
        rejected: list[FrameError] = []
        decode = decoder.decode
        own = self.own_ids
        stats = self.stats
        deadline = time.monotonic() + timeout
        wait = timeout
        left = max_frames
        while left > 0:
            try:
                records = bus.recv_records(wait, left)
            except can.CanError as exc:
                raise self._error(f"receive failed: {describe(exc)}") from exc
            if not records:
                break
            for record in records:
                ident, flags = record[1], record[3]
                if flags == 0:
                    if ident in own:
                        stats.own_dropped += 1
                        continue
                    left -= 1
                    try:
                        frames.append(decode(ident, record[4]))
                    except FrameError as exc:
                        rejected.append(exc)
                    continue
                msg = benchbus.record_message(record, bus.group)
                if self._is_own(msg):
                    stats.own_dropped += 1
                    continue
                left -= 1
                try:
                    frames.append(decode_message(decoder, msg))
                except FrameError as exc:
                    rejected.append(exc)
            # as poll: wait until the timeout for a first frame that is not our own, then
            # take only what is already there
            wait = 0.0 if left < max_frames else max(0.0, deadline - time.monotonic())
        return PolledFrames(frames, rejected)
