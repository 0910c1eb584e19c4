"""The daemon's IMU link: its receiver's lifecycle (open, retry, lost, close) and its samples."""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

from drivers.mavlink.errors import MavlinkError
from drivers.mavlink.receiver import AttitudeSample, ImuReceiver, ReceiverConfig
from hil.daemon.link_wait import LinkWait

log = logging.getLogger("hil.sensors")

#: The IMU link is read at least this often, readable or not [s] (its poll sends our
#: heartbeat to the IMU when due).
IMU_POLL_INTERVAL = 0.1


class ImuLink:
    """Owns the daemon's `ImuReceiver` and its newest accepted attitude sample.

    Parameters
    ----------
    config
        The receiver's settings.
    lock
        Held while the sample, its count and the receiver change (the sensor hub's lock:
        its snapshots read them together with the other inputs).
    clock
        Monotonic clock [s].

    Attributes
    ----------
    sample
        Newest accepted attitude sample (None before the first).
    count
        Number of accepted attitude samples so far.
    clock_jump
        Monotonic time [s] the receiver last counted a clock jump (None: never).
    """

    def __init__(
        self,
        config: ReceiverConfig,
        lock: threading.Lock,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.wait = LinkWait(f"IMU link {config.endpoint}", clock)
        self.receiver: ImuReceiver | None = None
        self.sample: AttitudeSample | None = None
        self.count = 0
        self.clock_jump: float | None = None
        self.reopens = 0
        self._lock = lock
        self._clock = clock
        self._polled = -math.inf  # when the link was last read [s]
        self._jumps = 0  # the receiver's clock-jump count when last read

    def open_if_due(self, now: float) -> ImuReceiver | None:
        """The receiver: the open one, else one attempt to open it if one is due (once per
        `RETRY_INTERVAL`, saying so while it fails); None while it is down."""
        receiver = self.receiver
        if receiver is not None or not self.wait.due(now):
            return receiver
        receiver = ImuReceiver(self.config)
        if not receiver.try_open():
            self.wait.failed(receiver.last_error or "cannot open")
            receiver.close()
            return None
        self.wait.opened()
        log.info("IMU link %s open", self.config.endpoint)
        self._jumps = receiver.stats.clock_jumps
        with self._lock:
            self.receiver = receiver
        return receiver

    def due(self, now: float) -> bool:
        """Whether the link must be read at `now` [s] even if it is not readable."""
        return now - self._polled >= IMU_POLL_INTERVAL

    def read(self, receiver: ImuReceiver, now: float) -> bool:
        """Take what `receiver` has at `now` [s] (it is the open one); whether a sample came.

        An error closes the link (counted and said); it is opened again when due.
        """
        self._polled = now
        try:
            samples = receiver.poll(0.0)
        except MavlinkError as exc:
            self.reopens += 1
            log.error("IMU link %s lost: %s; reopening", self.config.endpoint, exc)
            self.close()
            return False
        if receiver.stats.clock_jumps != self._jumps:
            self._jumps = receiver.stats.clock_jumps
            with self._lock:
                self.clock_jump = self._clock()
        if not samples:
            return False
        with self._lock:
            self.sample = samples[-1]
            self.count += len(samples)
        return True

    def close(self) -> None:
        """Close the receiver (any thread)."""
        with self._lock:
            receiver, self.receiver = self.receiver, None
        if receiver is not None:
            receiver.close()

    def counters(self) -> dict[str, int]:
        """The link's counters: the receiver's statistics (while open) and its reopens."""
        receiver = self.receiver
        out = (
            {} if receiver is None else {f"imu_{k}": v for k, v in receiver.stats.as_dict().items()}
        )
        out["imu_reopen"] = self.reopens
        return out
