"""Sending on an owned bus: bursts in order, transmit back-pressure absorbed, never raised."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from typing import TypeVar

import can

from drivers.can import benchbus
from drivers.can.benchbus import BenchBus
from drivers.can.causes import describe, is_backpressure
from drivers.can.message import to_messages
from drivers.can.owned_bus import OwnedBus

T = TypeVar("T")


class BusSender(OwnedBus):
    """The sending half of :class:`~drivers.can.bus.CanEndpoint`.

    Attributes
    ----------
    send_timeout
        How long one send may wait for room in the transmit queue [s].
    retry_budget
        Total time one :meth:`send` call may spend retrying a full transmit buffer [s].
    """

    send_timeout: float
    retry_budget: float

    def send(self, frames: Iterable[can.Message]) -> int:
        """Send ``frames`` in order; return how many went out.

        A full transmit buffer is retried for at most ``retry_budget`` seconds in all, then the
        frames that did not fit are dropped and counted in ``stats.send_dropped``; it never
        raises for that.

        Raises
        ------
        BusError
            When the bus is closed or fails otherwise (interface down, ...).
        """
        bus = self._open_bus()
        if isinstance(bus, BenchBus):
            return self._send_batches(bus.send_batch, list(frames))
        sent = 0
        deadline: float | None = None
        for msg in frames:
            while True:
                try:
                    bus.send(msg, timeout=self.send_timeout)
                    sent += 1
                    break
                except can.CanError as exc:
                    deadline = self._back_off(exc, deadline)
                    if deadline is None:
                        self.stats.send_dropped += 1
                        deadline = -1.0  # the budget is spent: no more retries in this call
                        break
        return sent

    def send_data(self, frames: Sequence[tuple[int, bytes]]) -> int:
        """Send standard (11-bit) data frames given as (id, payload) pairs; return how many
        went out.

        :meth:`send` of the same frames (same retries, drops and counters, same bytes on the
        wire), for the encoders' pairs (`CanProtocol.encode_commands
        <drivers.can.protocol.CanProtocol.encode_commands>`, ...). On the bench bus the
        pairs go into the datagram directly, with no ``can.Message`` each; other interfaces
        get a message per frame.

        Raises
        ------
        BusError
            When the bus is closed or fails otherwise (interface down, a frame no bus can
            carry, ...).
        """
        bus = self._open_bus()
        if isinstance(bus, BenchBus):
            return self._send_batches(bus.send_data, list(frames))
        return self.send(to_messages(frames))

    def _send_batches(self, send: Callable[[Sequence[T]], None], frames: list[T]) -> int:
        """The bench bus: ``frames`` in order, :data:`~drivers.can.benchbus.MAX_BATCH` frames
        per datagram (one datagram for a node's burst), with the same retry budget."""
        sent = 0
        deadline: float | None = None
        for start in range(0, len(frames), benchbus.MAX_BATCH):
            chunk = frames[start : start + benchbus.MAX_BATCH]
            while True:
                try:
                    send(chunk)
                    sent += len(chunk)
                    break
                except can.CanError as exc:
                    deadline = self._back_off(exc, deadline)
                    if deadline is None:
                        self.stats.send_dropped += len(chunk)
                        deadline = -1.0
                        break
        return sent

    def _back_off(self, exc: can.CanError, deadline: float | None) -> float | None:
        """After a failed send: wait a little and return the call's retry deadline, or None
        when its budget is spent (drop the frames); raise for a failure that is no back-pressure.
        """
        if not is_backpressure(exc):
            raise self._error(f"send failed: {describe(exc)}") from exc
        now = time.monotonic()
        if deadline is None:
            deadline = now + self.retry_budget
        if now >= deadline:
            return None
        self.stats.send_retries += 1
        time.sleep(min(2e-4, deadline - now))
        return deadline
