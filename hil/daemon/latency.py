"""The loop's latencies: IMU sample to command, sample set to command, and each cycle's work."""

from __future__ import annotations

import time

import numpy as np

from hil.daemon.sensors import SensorView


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


class LoopLatencies:
    """The loop's latencies: IMU sample to command, complete sample set to command, and each
    cycle's work (the rules, the law or hold, encoding and sending, the telemetry hand-off;
    receiving and decoding happen in the waits between cycles).

    Attributes
    ----------
    imu_to_command, set_to_command, cycle_work
        Their statistics [s].
    """

    def __init__(self) -> None:
        self.imu_to_command = LatencyStats()
        self.set_to_command = LatencyStats()
        self.cycle_work = LatencyStats()
        self._imu_count = 0  # imu_count of the newest IMU sample measured

    def measure(self, view: SensorView) -> None:
        """The latencies of the command just sent, if its IMU sample (in `view`) is new: from
        the IMU sample's arrival, and from the completion of its sample set (the later of the
        IMU sample and the feedback set): the latter is the loop's own share."""
        imu = view.imu
        if imu is not None and view.imu_count != self._imu_count:
            self._imu_count = view.imu_count
            sent = time.monotonic()
            self.imu_to_command.add(sent - imu.received_monotonic)
            done = imu.received_monotonic
            if view.feedback_completed is not None:
                done = max(done, view.feedback_completed)
            self.set_to_command.add(sent - done)

    def counters(self) -> dict[str, int]:
        """The percentiles [us] as counters (``imu_to_command_p50_us``, ...)."""
        out: dict[str, int] = {}
        for name, stats in (
            ("imu_to_command", self.imu_to_command),
            ("set_to_command", self.set_to_command),
            ("cycle_work", self.cycle_work),
        ):
            out.update({f"{name}_{k}_us": v for k, v in stats.percentiles_us().items()})
        return out
