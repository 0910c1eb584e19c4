"""Cost of one IMU sample on each end of the MAVLink link: pymavlink's path against the fast path.

Run: ``.venv/bin/python benchmarks/mavlink_codec.py [--samples 3000] [--repeats 5] [--json F]``.

Receive side: a datagram holding one ATTITUDE_QUATERNION waits on the receiver's UDP socket
(127.0.0.1); timed is `ImuReceiver.poll` handing it over: the read, the parse (CRC and, with
signing, the signature and its timestamp), the filters and the conversion to the model's angles
and rates. Send side: timed is `ImuSender.send_attitude_quaternion` with the platform's rotation
as a (3, 3) array, as the plant calls it: the frame change, the quaternion, the frame (with
signing, its signature) and the ``sendto``. Each figure with ``fast_path=False`` (every byte
through pymavlink) and with the fast path (`drivers.mavlink.fastcodec`), unsigned and signed,
interleaved repeat by repeat so that both see the same machine; the p50 of each repeat, and the
median of those. Prints figures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import gc
import os
import select
import socket
import time
from pathlib import Path

import numpy as np
from bench_report import row, spread, write_rows

from drivers.mavlink import dialect
from drivers.mavlink.attitude import QuaternionAttitude, as_rot9, as_vec3, ned_attitude
from drivers.mavlink.fastcodec import FastEncoder
from drivers.mavlink.link import ImuReceiver, ImuSender, ReceiverConfig

#: Per-sample target on each end [us] (the IMU path's share of the lockstep period).
TARGET_US = 15.0
KEY = bytes(range(32))


def rotation(i: int) -> tuple[np.ndarray, np.ndarray]:
    """A swinging, turning platform at sample i: R_enu_flu (3, 3) and omega_flu (3,) [rad/s]."""
    a, b, g = 0.3 * np.sin(0.004 * i), -0.2 * np.cos(0.003 * i), 3.0 * np.sin(0.0005 * i)
    ca, sa, cb, sb, cg, sg = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    ry = np.array([[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]])
    rz = np.array([[cg, -sg, 0.0], [sg, cg, 0.0], [0.0, 0.0, 1.0]])
    return rx @ ry @ rz, np.array([0.1, -0.05, 0.02])


def frames(n: int, key: bytes | None) -> list[bytes]:
    """n ATTITUDE_QUATERNION frames as the IMU sends them (time_boot_ms 1..n)."""
    codec = dialect.new_codec(None, 1, dialect.MAV_COMP_ID_IMU)
    if key is not None:
        dialect.enable_signing(codec, key)
    encoder = FastEncoder(codec)
    out = []
    for i in range(n):
        R, omega = rotation(i)
        att = ned_attitude(as_rot9(R), as_vec3(omega))
        w, x, y, z = att.quaternion
        out.append(
            encoder.attitude_quaternion(i + 1, QuaternionAttitude(w, x, y, z, att.p, att.q, att.r))
        )
        encoder.sent(out[-1])
    return out


def receive_p50(n: int, key: bytes | None, fast: bool) -> tuple[float, int]:
    """p50 [us] of `ImuReceiver.poll` handing over one waiting sample; samples accepted."""
    cfg = ReceiverConfig("udpin:127.0.0.1:0", heartbeat_interval_s=None, signing_key=key)
    data = frames(n, key)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    us = np.empty(n)
    accepted = 0
    with ImuReceiver(cfg, fast_path=fast) as rx:
        address = rx.local_address
        assert address is not None
        clock = time.perf_counter_ns
        for i, frame in enumerate(data):
            tx.sendto(frame, address)
            select.select([rx.fileno()], [], [], 1.0)  # it has arrived
            t0 = clock()
            got = rx.poll()
            us[i] = (clock() - t0) / 1e3
            accepted += len(got)
    tx.close()
    return float(np.median(us[n // 10 :])), accepted


def send_p50(n: int, key: bytes | None, fast: bool) -> float:
    """p50 [us] of `ImuSender.send_attitude_quaternion` (frame change, pack, sendto)."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    port = sink.getsockname()[1]
    inputs = [rotation(i) for i in range(n)]
    us = np.empty(n)
    with ImuSender(f"udpout:127.0.0.1:{port}", signing_key=key, fast_path=fast) as tx:
        clock = time.perf_counter_ns
        for i, (R, omega) in enumerate(inputs):
            t0 = clock()
            tx.send_attitude_quaternion(i + 1, R, omega)
            us[i] = (clock() - t0) / 1e3
            if i % 32 == 31:
                _drain(sink)
    sink.close()
    return float(np.median(us[n // 10 :]))


def _drain(sock: socket.socket) -> None:
    try:
        while True:
            sock.recv(4096)
    except BlockingIOError:
        pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=3000, help="per figure and repeat")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", type=Path, help="write the table rows for make bench here")
    args = parser.parse_args()
    gc.collect()
    gc.freeze()
    cases = [("unsigned", None), ("signed", KEY)]
    rx: dict[tuple[str, bool], list[float]] = {}
    tx: dict[tuple[str, bool], list[float]] = {}
    loads: list[float] = []
    for _ in range(args.repeats):
        for name, key in cases:
            for fast in (False, True):
                p50, accepted = receive_p50(args.samples, key, fast)
                if accepted != args.samples:
                    print(f"  note: {name} fast={fast}: {accepted} of {args.samples} accepted")
                rx.setdefault((name, fast), []).append(p50)
                tx.setdefault((name, fast), []).append(send_p50(args.samples, key, fast))
        loads.append(os.getloadavg()[0])
    print(
        f"MAVLink IMU sample, p50 per repeat [us] ({args.repeats} repeats x {args.samples} "
        f"samples; load {spread(loads, '{:.2f}')})"
    )
    rows = []
    for side, table, what in (
        ("receive", rx, "poll: read, parse, CRC/signature, filters, conversion"),
        ("send", tx, "send_attitude_quaternion: frame change, pack, signature, sendto"),
    ):
        for name, _ in cases:
            slow, quick = table[(name, False)], table[(name, True)]
            s50, f50 = float(np.median(slow)), float(np.median(quick))
            print(
                f"  {side:7s} {name:8s} pymavlink {spread(slow)}  fast {spread(quick)}  "
                f"(medians {s50:.1f} vs {f50:.1f}, {s50 / f50:.1f}x)"
            )
            rows.append(
                row(
                    f"MAVLink {side} per IMU sample, {name} ({what}), p50: pymavlink vs fast",
                    f"{spread(slow, '{:.0f}')} vs {spread(quick, '{:.0f}')} us",
                    f"<= {TARGET_US:.0f} us",
                    f50 <= TARGET_US,
                    spread(loads, "{:.2f}"),
                )
            )
    write_rows(args.json, rows)


if __name__ == "__main__":
    main()
