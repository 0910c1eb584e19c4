"""Latency of ATTITUDE over UDP loopback at 1 kHz: ImuSender in a child process -> ImuReceiver.

Run: ``.venv/bin/python benchmarks/mavlink_latency.py [--rate 1000] [--seconds 5]``.

The child stamps ``time.monotonic_ns()`` just before each ``send_attitude`` (frame conversion,
MAVLink 2 packing, ``sendto``) and keeps the stamps by ``time_boot_ms``; the parent stamps each
sample when `ImuReceiver.poll` hands it over (read, parse, filters, conversion to the model's
angles). CLOCK_MONOTONIC is one clock for every process on Linux, so the difference is the
end-to-end latency. Prints figures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import gc
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from drivers.mavlink.link import ImuReceiver, ImuSender, ReceiverConfig


def attitude(i: int) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """A swinging, turning platform: angles [rad] and FLU body rates [rad/s] at sample i."""
    return (
        (0.3 * np.sin(0.004 * i), -0.2 * np.cos(0.003 * i), 3.0 * np.sin(0.0005 * i)),
        (0.1, -0.05, 0.02),
    )


def child(port: int, n: int, rate: float, out: Path) -> None:
    """Send n ATTITUDE at `rate` [Hz]; save the send stamps [ns] to `out` (.npy)."""
    stamps = np.zeros(n, dtype=np.int64)
    period = 1.0 / rate
    gc.collect()
    gc.freeze()
    with ImuSender(f"udpout:127.0.0.1:{port}") as tx:
        tx.send_heartbeat()
        start = time.monotonic() + 0.2
        for i in range(n):
            due = start + i * period
            left = due - time.monotonic()
            if left > 0:  # sleep, not spin: a spinning core slows its hyperthread sibling
                time.sleep(left)
            angles, omega = attitude(i)
            stamps[i] = time.monotonic_ns()
            tx.send_attitude(i + 1, angles, omega)
    np.save(out, stamps)


def percentiles(values_us: np.ndarray) -> str:
    p50, p90, p99 = np.percentile(values_us, [50, 90, 99])
    return (
        f"p50 {p50:7.1f} us   p90 {p90:7.1f} us   p99 {p99:7.1f} us   max {values_us.max():8.1f} us"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=1000.0, help="send rate [Hz]")
    parser.add_argument("--seconds", type=float, default=5.0, help="duration [s]")
    parser.add_argument("--warmup", type=int, default=200, help="samples left out at the start")
    parser.add_argument("--child", nargs=3, metavar=("PORT", "N", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(int(args.child[0]), int(args.child[1]), args.rate, Path(args.child[2]))
        return

    n = int(args.seconds * args.rate)
    rx = ImuReceiver(ReceiverConfig("udpin:127.0.0.1:0", heartbeat_interval_s=None))
    rx.open()
    address = rx.local_address
    assert address is not None
    available = np.full(n, -1, dtype=np.int64)  # handed over by poll [ns]
    read = np.full(n, -1, dtype=np.int64)  # bytes read from the socket [ns]
    with tempfile.TemporaryDirectory() as tmp:
        stamps_file = Path(tmp) / "send_stamps.npy"
        cmd = [sys.executable, __file__, "--rate", str(args.rate), "--child"]
        cmd += [str(address[1]), str(n), str(stamps_file)]
        root = Path(__file__).resolve().parents[1]
        env = {**os.environ, "PYTHONPATH": str(root)}
        proc = subprocess.Popen(cmd, cwd=root, env=env)
        gc.collect()
        gc.freeze()
        try:
            received = 0
            while received < n:
                samples = rx.poll(0.05)
                now = time.monotonic_ns()
                for s in samples:
                    i = round(s.time_boot_s * 1000.0) - 1
                    if 0 <= i < n:
                        available[i] = now
                        read[i] = int(s.received_monotonic * 1e9)
                        received += 1
                if not samples and proc.poll() is not None:
                    break
            proc.wait(timeout=30.0)
        finally:
            if proc.poll() is None:
                proc.terminate()
                proc.wait(5.0)
            rx.close()
        if proc.returncode != 0:
            raise SystemExit(f"sender process failed with exit code {proc.returncode}")
        sent = np.load(stamps_file)

    got = available >= 0
    keep = got.copy()
    keep[: args.warmup] = False
    e2e_us = (available[keep] - sent[keep]) / 1e3
    wire_us = (read[keep] - sent[keep]) / 1e3
    print(f"MAVLink 2 ATTITUDE over UDP loopback at {args.rate:g} Hz, sender in a child process")
    print(
        f"sent {n}, received {int(got.sum())}, lost {n - int(got.sum())}, "
        f"statistics over {int(keep.sum())} (first {args.warmup} left out); "
        f"{os.cpu_count()} CPUs"
    )
    print(f"send call -> sample from poll():  {percentiles(e2e_us)}")
    print(f"send call -> bytes read:          {percentiles(wire_us)}")
    print(f"receiver counters: {rx.stats.as_dict()}")


if __name__ == "__main__":
    main()
