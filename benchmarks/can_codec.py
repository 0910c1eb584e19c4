"""Cost of the CAN codec per control period: encode, decode and assemble, both directions.

Run: ``.venv/bin/python benchmarks/can_codec.py [--periods 2000]``.

Controller side: encode the six command frames, decode the nine feedback frames and assemble
them; plant side: decode and assemble the six command frames, encode the nine feedback frames.
Prints figures only (per period, and as a share of the 5 ms period at 200 Hz); asserts nothing.
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np

from drivers.can.assembly import CommandAssembler, FeedbackAssembler
from drivers.can.frames import CommandFrame, FeedbackFrame
from drivers.can.protocol import CanProtocol


def percentiles(us: np.ndarray) -> str:
    p50, p90, p99 = np.percentile(us, [50, 90, 99])
    return f"p50 {p50:7.1f} us   p90 {p90:7.1f} us   p99 {p99:7.1f} us"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=2000)
    args = parser.parse_args()
    proto = CanProtocol()
    commands, feedback = CommandAssembler(proto), FeedbackAssembler(proto)
    rng = np.random.default_rng(0)
    ctrl = np.zeros(args.periods)
    plant = np.zeros(args.periods)
    gc.collect()
    gc.freeze()
    for k in range(args.periods):
        seq = k % 256
        u = rng.uniform(-100.0, 100.0, 10)
        qm, qr = rng.uniform(-0.7, 0.7, 2), rng.uniform(-3.0, 3.0, 7)

        t0 = time.perf_counter_ns()
        cmd_msgs = proto.encode_commands(u, seq)
        t1 = time.perf_counter_ns()
        done = None
        for m in cmd_msgs:
            frame = proto.decode(m)
            assert isinstance(frame, CommandFrame)
            done = commands.feed(frame)
        assert done is not None
        fb_msgs = proto.encode_feedback(qm, qm, qm, qr, qr, qr, seq)
        t2 = time.perf_counter_ns()
        for m in fb_msgs:
            frame = proto.decode(m)
            assert isinstance(frame, FeedbackFrame)
            feedback.feed(frame, 0.0)
        assert feedback.has(seq)
        t3 = time.perf_counter_ns()
        ctrl[k] = ((t1 - t0) + (t3 - t2)) / 1e3
        plant[k] = (t2 - t1) / 1e3

    print(f"CAN codec, {args.periods} control periods (6 command + 9 feedback frames each)")
    print(f"  controller (encode 6, decode+assemble 9): {percentiles(ctrl)}")
    print(f"  plant      (decode+assemble 6, encode 9): {percentiles(plant)}")
    share = 100 * (np.median(ctrl) + np.median(plant)) / 5000.0
    print(f"  both sides together: {share:.1f} % of a 5 ms period (200 Hz), medians")
    print(f"  link stats: {proto.stats.as_dict()}")


if __name__ == "__main__":
    main()
