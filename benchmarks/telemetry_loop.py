"""Speed of the telemetry path: loop-side call cost, encoding, and publish -> receive latency.

Run: ``.venv/bin/python benchmarks/telemetry_loop.py [--seconds 3] [--port 7611]``.

1. ``on_cycle`` + ``take_commands`` in a tight loop while the service publishes every cycle
   (the loop's side alone: a deque append, no zenoh).
2. Building one ``hil.state`` message from a snapshot and encoding it (the publisher thread),
   and decoding + validating it (every subscriber), per message.
3. Latency from ``on_cycle`` to a subscriber callback in another process, at 200 Hz full rate:
   the payload's ``wall_time`` is stamped in ``on_cycle``, the child stamps ``time.time()`` on
   receipt (one clock for both processes on one machine).
4. The fake 200 Hz loop of the tests with and without telemetry: how late its cycles start.

Prints figures only; asserts nothing. Everything stays on 127.0.0.1.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.daemon.telemetry.publisher import TelemetryService
from hil.daemon.telemetry.snapshot import CycleSnapshot, state_message
from hil.telemetry.messages import State
from hil.telemetry.schema import decode, encode
from hil.telemetry.settings import ZenohConfig

ROOT = Path(__file__).resolve().parents[1]
FAKE_LOOP = ROOT / "tests" / "telemetry" / "telemetry_fake_loop.py"
CHILD = """
import json, sys, time, threading
from hil.telemetry.keys import Keys
from hil.telemetry.messages import State
from hil.telemetry.schema import decode_any
from hil.telemetry.session import open_session, tool_settings
port, seconds, out = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
lat = []
def cb(s):
    now = time.time()
    m = decode_any(s.payload.to_bytes())
    if isinstance(m, State):
        lat.append(now - m.wall_time)
ses = open_session(tool_settings([f"tcp/127.0.0.1:{port}"]))
sub = ses.declare_subscriber(Keys("bench").state, cb)
print("READY", flush=True)
time.sleep(seconds)
sub.undeclare()
ses.close()
json.dump(lat, open(out, "w"))
"""


def snapshot(k: int) -> CycleSnapshot:
    z = np.zeros
    rng = np.random.default_rng(k)
    return CycleSnapshot(
        t=k * 0.005,
        cycle=k,
        state="running",
        law="proposed",
        q=rng.normal(size=12),
        qdot=rng.normal(size=12),
        xc=z(2),
        xc_dot=z(2),
        y_ddot_ref=z(10),
        u=z(10),
        gamma_des=0.0,
        qr_des=z(7),
        qm_star=z(2),
        period=0.005,
        compute_time=4e-4,
        overruns=0,
        deadline_misses=0,
    )


_Z2, _Z7, _Z10, _Q = np.zeros(2), np.zeros(7), np.zeros(10), np.arange(12.0)


def snapshot_fixed(k: int) -> CycleSnapshot:
    """A snapshot as the loop builds it (copies of its arrays), without random numbers."""
    return CycleSnapshot(
        t=k * 0.005,
        cycle=k,
        state="running",
        law="proposed",
        q=_Q.copy(),
        qdot=_Q.copy(),
        xc=_Z2.copy(),
        xc_dot=_Z2.copy(),
        y_ddot_ref=_Z10.copy(),
        u=_Z10.copy(),
        gamma_des=0.0,
        qr_des=_Z7.copy(),
        qm_star=_Z2.copy(),
        period=0.005,
        compute_time=4e-4,
        overruns=0,
        deadline_misses=0,
    )


def pct(values: np.ndarray, unit: str, scale: float) -> str:
    p50, p90, p99 = np.percentile(values * scale, [50, 90, 99])
    return (
        f"p50 {p50:8.2f} {unit}  p90 {p90:8.2f} {unit}  p99 {p99:8.2f} {unit}  "
        f"max {values.max() * scale:8.2f} {unit}"
    )


def bench_calls(port: int) -> None:
    cfg = ZenohConfig(
        platform_id="bench",
        listen=(f"tcp/127.0.0.1:{port}",),
        state_rate_hz=1000.0,
        queue_size=4096,
    )
    snaps = [snapshot(k) for k in range(20000)]
    with TelemetryService(cfg, dict, {}) as svc:
        costs = np.zeros(len(snaps))
        for i, s in enumerate(snaps):
            t0 = time.perf_counter_ns()
            svc.on_cycle(s)
            svc.take_commands()
            costs[i] = time.perf_counter_ns() - t0
            if i % 1000 == 999:
                while not svc.drained:  # let the publisher thread empty the 4096-entry queue
                    time.sleep(0.001)
        while not svc.drained:
            time.sleep(0.001)
        print(
            f"1. on_cycle + take_commands, tight loop ({len(snaps)} calls, drops "
            f"{svc.drops}):\n   {pct(costs, 'us', 1e-3)}"
        )


def bench_codec() -> None:
    snap = snapshot(1)
    n = 5000
    t0 = time.perf_counter()
    for i in range(n):
        data = encode(state_message(snap, "bench", i, 1.0))
    enc = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(n):
        decode(data, State)
    dec = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for k in range(n):
        snapshot_fixed(k)
    build = (time.perf_counter() - t0) / n
    print(
        f"2. hil.state payload: {len(data)} bytes; build + encode {enc * 1e6:.1f} us, "
        f"decode + validate {dec * 1e6:.1f} us; the loop's CycleSnapshot {build * 1e6:.2f} us"
    )


def bench_latency(port: int, seconds: float) -> None:
    cfg = ZenohConfig(platform_id="bench", listen=(f"tcp/127.0.0.1:{port}",), state_rate_hz=200.0)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "lat.json"
        with TelemetryService(cfg, dict, {}) as svc:
            child = subprocess.Popen(
                [sys.executable, "-c", CHILD, str(port), str(seconds + 2), str(out)],
                stdout=subprocess.PIPE,
                text=True,
            )
            assert child.stdout is not None
            child.stdout.readline()
            time.sleep(0.5)
            start = time.perf_counter()
            n = int(seconds * 200)
            for k in range(n):
                due = start + k * 0.005
                left = due - time.perf_counter()
                if left > 0:
                    time.sleep(left)
                svc.on_cycle(snapshot(k))
            child.wait(seconds + 10)
        lat = np.array(json.loads(out.read_text()))
    print(
        f"3. on_cycle -> subscriber in another process, 200 Hz ({lat.size}/{n} received):"
        f"\n   {pct(lat, 'ms', 1e3)}"
    )


def bench_loop(port: int, seconds: float) -> None:
    print(f"4. fake 200 Hz loop, {seconds:g} s, how late cycles start:")
    with tempfile.TemporaryDirectory() as tmp:
        for name, extra in (
            ("no telemetry", ["--no-telemetry"]),
            ("telemetry 20 Hz", []),
            ("telemetry 200 Hz", ["--state-rate", "200"]),
        ):
            stats = Path(tmp) / "s.json"
            subprocess.run(
                [
                    sys.executable,
                    str(FAKE_LOOP),
                    "--port",
                    str(port),
                    "--duration",
                    str(seconds),
                    "--stats",
                    str(stats),
                    *extra,
                ],
                check=True,
                stdout=subprocess.DEVNULL,
            )
            s = json.loads(stats.read_text())
            print(
                f"   {name:17s} late p50 {s['late_p50'] * 1e3:6.3f} ms  p90 "
                f"{s['late_p90'] * 1e3:6.3f} ms  p99 {s['late_p99'] * 1e3:7.3f} ms  "
                f">1 ms {s['late_over_1ms']:6.1%}  call p50 {s['call_ns_p50'] / 1e3:5.1f} us"
                f"  p99 {s['call_ns_p99'] / 1e3:6.1f} us"
            )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--port", type=int, default=7611)
    args = ap.parse_args()
    bench_calls(args.port)
    bench_codec()
    bench_latency(args.port + 1, args.seconds)
    bench_loop(args.port + 2, args.seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
