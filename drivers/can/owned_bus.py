"""A python-can bus with one owner: its own ids, its counters, its name and its closing."""

from __future__ import annotations

from collections.abc import Iterable

import can

from drivers.can.errors import BusError
from drivers.can.stats import LinkStats
from drivers.closing import Closing


class OwnedBus(Closing):
    """One node's hold on an open bus; what sending and receiving on it share.

    Parameters
    ----------
    bus
        An open python-can bus; this object takes ownership.
    own_ids
        Standard (11-bit) ids this node transmits (see
        :class:`~drivers.can.bus.CanEndpoint`).
    stats
        Counters to update.
    label
        ``interface:channel`` for messages.
    """

    def __init__(
        self, bus: can.BusABC, own_ids: Iterable[int], stats: LinkStats, label: str
    ) -> None:
        self._bus: can.BusABC | None = bus
        self.own_ids = frozenset(own_ids)
        self.stats = stats
        self.label = label

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._bus is None

    @property
    def bus(self) -> can.BusABC:
        """The underlying python-can bus (for filters, notifiers, ...)."""
        return self._open_bus()

    @property
    def selectable(self) -> bool:
        """True when the bus has a file descriptor (:meth:`fileno`): socketcan, udp_multicast.

        python-can's in-process ``virtual`` bus has none: poll it with ``poll(0.0)``.
        """
        return self._fileno() >= 0

    def fileno(self) -> int:
        """The bus's file descriptor, readable when a frame (maybe an own one) is waiting.

        For ``select``, ``poll`` or ``selectors`` in a single-threaded loop; after it reports
        readable, ``poll`` with timeout 0 returns what came (possibly nothing, if only own
        frames or undecodable datagrams arrived). The descriptor stays the same while the
        endpoint is open.

        Raises
        ------
        BusError
            When the endpoint is closed, or the interface has no file descriptor (python-can's
            ``virtual`` bus; see :attr:`selectable`).
        """
        fd = self._fileno()
        if fd < 0:
            raise self._error("this interface has no file descriptor; call poll(0.0) instead")
        return fd

    def _fileno(self) -> int:
        try:
            return int(self._open_bus().fileno())
        except NotImplementedError:  # BusABC's default: the backend has no descriptor
            return -1

    def close(self) -> None:
        """Shut the bus down; idempotent."""
        bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()

    def _is_own(self, msg: can.Message) -> bool:
        return (
            not msg.is_extended_id and not msg.is_error_frame and msg.arbitration_id in self.own_ids
        )

    def _open_bus(self) -> can.BusABC:
        if self._bus is None:
            raise self._error("endpoint is closed")
        return self._bus

    def _error(self, reason: str) -> BusError:
        interface, _, channel = self.label.partition(":")
        return BusError(interface, channel, reason, retryable=False)
