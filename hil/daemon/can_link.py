"""The daemon's CAN link: its endpoint's lifecycle (open, retry, lost, close) and its sends."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from drivers.can.bus import CanEndpoint
from drivers.can.errors import BusError
from drivers.can.stats import LinkStats
from hil.daemon.link_wait import LinkWait

log = logging.getLogger("hil.sensors")

#: A CAN frame as the loop sends it: standard (11-bit) id and payload.
FrameData = tuple[int, bytes]


@dataclass(frozen=True)
class CanSettings:
    """The python-can bus of the daemon."""

    interface: str
    channel: str | None
    bitrate: int | None
    fd: bool
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"{self.interface}:{self.channel}"


class CanLink:
    """Owns the daemon's `CanEndpoint`: opens it (retrying), loses it, closes it, sends on it.

    Parameters
    ----------
    settings
        The bus.
    stats
        The link's counters (the protocol's, shared with its decoder).
    own_ids
        The ids the daemon sends, which the endpoint drops when they come back.
    lock
        Held while the endpoint changes (the sensor hub's lock: `close` may come from
        another thread).
    clock
        Monotonic clock [s].
    """

    def __init__(
        self,
        settings: CanSettings,
        stats: LinkStats,
        own_ids: frozenset[int],
        lock: threading.Lock,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.settings = settings
        self.stats = stats
        self.own_ids = own_ids
        self.wait = LinkWait(f"CAN bus {settings.label}", clock)
        self.reopens = 0
        self.endpoint: CanEndpoint | None = None
        self._lock = lock
        self._clock = clock

    def open_if_due(self, now: float) -> CanEndpoint | None:
        """The endpoint: the open one, else one attempt to open it if one is due (once per
        `RETRY_INTERVAL`, saying so while it fails); None while it is down."""
        endpoint = self.endpoint
        if endpoint is not None or not self.wait.due(now):
            return endpoint
        st = self.settings
        try:
            endpoint = CanEndpoint.open(
                st.interface,
                st.channel,
                own_ids=self.own_ids,
                stats=self.stats,
                bitrate=st.bitrate,
                fd=st.fd,
                **st.options,
            )
        except BusError as exc:
            self.wait.failed(str(exc))
            return None
        self.wait.opened()
        log.info("CAN bus %s open", endpoint.label)
        with self._lock:
            self.endpoint = endpoint
        return endpoint

    def lost(self, endpoint: CanEndpoint, exc: BaseException) -> None:
        """The bus went away (device removed, interface down): count, close, say so."""
        self.reopens += 1
        log.error("CAN bus %s lost: %s; reopening", self.settings.label, str(exc).splitlines()[0])
        with self._lock:
            self.endpoint = None
        endpoint.close()

    def close(self) -> None:
        """Close the endpoint (any thread)."""
        with self._lock:
            endpoint, self.endpoint = self.endpoint, None
        if endpoint is not None:
            endpoint.close()

    def send(self, frames: Sequence[FrameData]) -> bool:
        """Send `frames` if the bus is up; False when it is not or the send failed."""
        endpoint = self.endpoint
        if endpoint is None:
            return False
        try:
            endpoint.send_data(frames)
        except BusError as exc:
            log.warning("CAN send failed on %s: %s", self.settings.label, exc)
            return False
        return True

    def counters(self) -> dict[str, int]:
        """The link's counters: its statistics and its reopens."""
        out = {f"can_{k}": v for k, v in self.stats.as_dict().items()}
        out["can_reopen"] = self.reopens
        return out
