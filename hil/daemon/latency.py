"""IMU-to-command latency: the time from an IMU sample's arrival to the command computed on it."""

from __future__ import annotations

import numpy as np


class LatencyStats:
    """The latencies of the newest `window` commands, and how many were measured in all.

    Parameters
    ----------
    window
        How many of the newest latencies the percentiles are taken over.

    Attributes
    ----------
    count
        Latencies measured so far.
    """

    def __init__(self, window: int = 4096) -> None:
        self._values = np.zeros(window)
        self._next = 0
        self.count = 0

    def add(self, seconds: float) -> None:
        """One latency [s] (the command's send time minus the IMU sample's arrival time)."""
        self._values[self._next] = seconds
        self._next = (self._next + 1) % self._values.size
        self.count += 1

    def percentiles_us(self) -> dict[str, int]:
        """``p50``, ``p99`` and ``max`` over the window [us, rounded]; empty before any."""
        n = min(self.count, self._values.size)
        if n == 0:
            return {}
        v = self._values[:n]
        p50, p99 = np.percentile(v, [50.0, 99.0])
        return {"p50": round(p50 * 1e6), "p99": round(p99 * 1e6), "max": round(v.max() * 1e6)}
