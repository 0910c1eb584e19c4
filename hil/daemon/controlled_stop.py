"""The controlled stop: asked for once, it holds for its time, then the daemon brakes and ends."""

from __future__ import annotations

import logging
import threading
import time

log = logging.getLogger("hil.daemon")


class ControlledStop:
    """A stop request (`event`, any thread) and the hold that follows it (`done`).

    Parameters
    ----------
    hold_s
        How long the stop holds (``safety.stop_hold_s``) [s of controller time].

    Attributes
    ----------
    event
        Set when the stop is asked for.
    """

    def __init__(self, hold_s: float) -> None:
        self.event = threading.Event()
        self._hold_s = hold_s
        self._at: tuple[float, float] | None = None  # (controller t, monotonic) of the stop

    @property
    def under_way(self) -> bool:
        """The stop has begun (the first `done` after the request)."""
        return self._at is not None

    def done(self, t: float, actuating: bool) -> bool:
        """Whether the stop is over at controller time `t` [s] (call once per cycle; False
        while no stop is asked for).

        The stop holds for `hold_s` of controller time (at most that plus 0.2 s of wall
        time, for a lockstep plant that went away), and ends at once when the daemon is not
        `actuating` (running or holding: nothing to hold).
        """
        if not self.event.is_set():
            return False
        wall = time.monotonic()
        if self._at is None:
            self._at = (t, wall)
            if actuating and self._hold_s > 0:
                log.info("controlled stop: holding for %.3f s, then brakes", self._hold_s)
                return False
            return True
        if not actuating:
            return True
        t0, wall0 = self._at
        return t - t0 >= self._hold_s - 1e-9 or wall - wall0 >= self._hold_s + 0.2
