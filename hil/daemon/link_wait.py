"""A link's wait while it is down: when to try again, and its "waiting for" line."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

log = logging.getLogger("hil.sensors")

#: How often "waiting for ..." is repeated while a link stays down [s].
WAIT_LOG_INTERVAL = 10.0

#: How often a link that is down is tried again [s].
RETRY_INTERVAL = 1.0


class LinkWait:
    """A link that is down: tried again once per `RETRY_INTERVAL` (`due`), and the line
    "waiting for `what`: reason" said at most once per `WAIT_LOG_INTERVAL` [s] (`failed`)."""

    def __init__(self, what: str, clock: Callable[[], float]) -> None:
        self.what = what
        self.reason: str | None = None  # why the link is down, None while it is up
        self.retry_at = -math.inf  # monotonic time of the next attempt [s]
        self._clock = clock
        self._last = -1e18

    def due(self, now: float) -> bool:
        """Whether an attempt to open is due at monotonic `now` [s] (the next one is then
        `RETRY_INTERVAL` later)."""
        if now < self.retry_at:
            return False
        self.retry_at = now + RETRY_INTERVAL
        return True

    def failed(self, reason: str) -> None:
        """One attempt failed for `reason`."""
        self.reason = reason
        now = self._clock()
        if now - self._last >= WAIT_LOG_INTERVAL:
            log.warning("waiting for %s: %s", self.what, reason)
            self._last = now

    def opened(self) -> None:
        """The link is up."""
        self.reason = None
