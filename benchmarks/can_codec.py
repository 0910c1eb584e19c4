"""Cost of the CAN codec per control period: encode, decode and assemble, both directions.

Run: ``.venv/bin/python benchmarks/can_codec.py [--periods 2000]``.

Controller side: encode the six command frames, decode the nine feedback frames and assemble
them, and decode the four drives' heartbeats (an upper bound: they come at their own, slower
rate); plant side: decode and assemble the six command frames, encode the nine feedback frames.
Both sides twice: through ``can.Message`` (`to_messages` of `encode_commands`,
`decode_message`: what socketcan and udp_multicast need), and through the bench bus's (id,
payload) path (`encode_commands`, `decode`: what `CanEndpoint.send_data` and `poll_frames` use,
with no ``can.Message`` per frame). `CanProtocol` packs and unpacks through the codec generated
from the DBC (`drivers.can.codec`). Then the codec layer alone, side by side in one loop: the
controller's payload work (encode 6 command payloads, decode 9 feedback payloads) through
cantools and through the generated codec. Prints figures only (per period, and as a share of
the 5 ms period at 200 Hz); asserts nothing.
"""

from __future__ import annotations

import argparse
import gc
import time
from pathlib import Path
from typing import Any

import numpy as np
from bench_report import row, spread, write_rows

from drivers.can import codec
from drivers.can.assembly import CommandAssembler, FeedbackAssembler
from drivers.can.codec_types import FrameCodec
from drivers.can.frames import CommandFrame, FeedbackFrame, HeartbeatFrame, Node, NodeState
from drivers.can.message import decode_message, to_messages
from drivers.can.plausibility import AxisLimits, FeedbackPlausibility
from drivers.can.protocol import CanProtocol
from drivers.can.sequence import wrap_seq


def percentiles(us: np.ndarray) -> str:
    p50, p90, p99 = np.percentile(us, [50, 90, 99])
    return f"p50 {p50:7.1f} us   p90 {p90:7.1f} us   p99 {p99:7.1f} us"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3, help="of the codec-layer comparison")
    parser.add_argument("--json", type=Path, help="write the table rows for make bench here")
    args = parser.parse_args()
    ctrl, plant = period_costs(args.periods, raw=False)
    ctrl_raw, plant_raw = period_costs(args.periods, raw=True)
    ctrl_checked, _ = period_costs(args.periods, raw=True, plausible=True)
    proto = CanProtocol()

    print(f"CAN codec, {args.periods} control periods (6 command + 9 feedback frames each)")
    print(f"  controller (encode 6, decode+assemble 9, 4 HB): {percentiles(ctrl)}")
    print(f"  plant      (decode+assemble 6, encode 9): {percentiles(plant)}")
    print("  the same through (id, payload) pairs (the bench bus's path, no can.Message):")
    print(f"  controller (encode 6, decode+assemble 9, 4 HB): {percentiles(ctrl_raw)}")
    print(f"  plant      (decode+assemble 6, encode 9): {percentiles(plant_raw)}")
    print(f"  controller, feedback plausibility checked (daemon): {percentiles(ctrl_checked)}")
    share = 100 * (np.median(ctrl) + np.median(plant)) / 5000.0
    print(f"  controller alone: {100 * np.median(ctrl) / 5000.0:.1f} % of a 5 ms period (200 Hz)")
    print(f"  both sides together: {share:.1f} % of a 5 ms period (200 Hz), medians")
    layer = [codec_layer(proto, args.periods) for _ in range(args.repeats)]
    print("codec layer, controller's period (encode 6 + decode 9), p50 per period:")
    for k, (slow, fast) in enumerate(layer):
        print(
            f"  run {k + 1}: cantools {slow:6.1f} us, precompiled {fast:6.1f} us, "
            f"{slow / fast:.1f}x"
        )
    c50 = float(np.median(ctrl))
    write_rows(
        args.json,
        [
            row(
                "CAN codec per period, controller side (CanProtocol, precompiled)",
                f"{c50:.0f} us",
            ),
            row(
                "CAN codec per period, plant side (CanProtocol, precompiled)",
                f"{float(np.median(plant)):.0f} us",
            ),
            row(
                "CAN codec per period, controller / plant, bench bus (id, payload) path",
                f"{float(np.median(ctrl_raw)):.0f} / {float(np.median(plant_raw)):.0f} us",
            ),
            row(
                "codec layer per period: cantools vs precompiled (p50)",
                f"{spread([s for s, _ in layer], '{:.0f}')} vs "
                f"{spread([f for _, f in layer], '{:.0f}')} us",
            ),
        ],
    )


def period_costs(periods: int, raw: bool, plausible: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Per-period cost [us] of the controller's and the plant's side, ``periods`` each.

    ``raw`` encodes (id, payload) pairs and decodes them with `CanProtocol.decode`
    instead of building and reading ``can.Message`` objects; ``plausible`` checks every
    feedback set as the daemon does (`FeedbackPlausibility`, limits wide enough for the
    random values here to pass, so that every rule is evaluated).
    """
    proto = CanProtocol()
    checks = None
    if plausible:
        wide = AxisLimits(-10.0, 10.0, 100.0, 1e9, 1.0, 1.0)
        checks = FeedbackPlausibility({name: wide for name in proto.feedback_frames}, 0.005)
    commands = CommandAssembler(proto)
    feedback = FeedbackAssembler(proto, plausibility=checks)
    rng = np.random.default_rng(0)
    ctrl = np.zeros(periods)
    plant = np.zeros(periods)
    drives = (Node.MASS_DRIVE_X, Node.MASS_DRIVE_Y, Node.YAW_ESC, Node.ARM)
    gc.collect()
    gc.freeze()
    clock = time.perf_counter_ns
    for k in range(periods):
        seq = wrap_seq(k)
        u = rng.uniform(-100.0, 100.0, 10)
        qm, qr = rng.uniform(-0.7, 0.7, 2), rng.uniform(-3.0, 3.0, 7)
        hb_pairs = [proto.encode_heartbeat(n, NodeState.OPERATIONAL, seq) for n in drives]
        hb_msgs = to_messages(hb_pairs)
        if raw:
            decode_data = proto.decode
            t0 = clock()
            cmd = proto.encode_commands(u, seq)
            t1 = clock()
            done = None
            for ident, data in cmd:
                frame = decode_data(ident, data)
                assert isinstance(frame, CommandFrame)
                done = commands.feed(frame)
            assert done is not None
            fb = proto.encode_feedback(qm, qm, qm, qr, qr, qr, seq)
            t2 = clock()
            for ident, data in fb:
                frame = decode_data(ident, data)
                assert isinstance(frame, FeedbackFrame)
                feedback.feed(frame, 0.0)
            assert feedback.has(seq)
            for ident, data in hb_pairs:
                assert isinstance(decode_data(ident, data), HeartbeatFrame)
            t3 = clock()
        else:
            t0 = clock()
            cmd_msgs = to_messages(proto.encode_commands(u, seq))
            t1 = clock()
            done = None
            for m in cmd_msgs:
                frame = decode_message(proto, m)
                assert isinstance(frame, CommandFrame)
                done = commands.feed(frame)
            assert done is not None
            fb_msgs = to_messages(proto.encode_feedback(qm, qm, qm, qr, qr, qr, seq))
            t2 = clock()
            for m in fb_msgs:
                frame = decode_message(proto, m)
                assert isinstance(frame, FeedbackFrame)
                feedback.feed(frame, 0.0)
            assert feedback.has(seq)
            for m in hb_msgs:
                assert isinstance(decode_message(proto, m), HeartbeatFrame)
            t3 = clock()
        ctrl[k] = ((t1 - t0) + (t3 - t2)) / 1e3
        plant[k] = (t2 - t1) / 1e3
    gc.unfreeze()
    return ctrl, plant


def codec_layer(proto: CanProtocol, periods: int) -> tuple[float, float]:
    """p50 [us] of one controller period's payload work: cantools, then precompiled."""
    spec = proto.spec
    u = np.linspace(-50.0, 50.0, 10)
    qm, qr = np.array([0.1, -0.2]), np.linspace(-1.0, 1.0, 7)
    cmd_values: list[tuple[Any, FrameCodec, dict[str, float]]] = []
    for frame_id, data in proto.encode_commands(u, 7):
        fs = spec.by_id[frame_id]
        values = fs.message.decode(data, decode_choices=False)
        cmd_values.append((fs, codec.CODECS[fs.frame_id], values))
    fb = [
        (spec.by_id[frame_id], codec.CODECS[frame_id], data)
        for frame_id, data in proto.encode_feedback(qm, qm, qm, qr, qr, qr, 7)
    ]
    slow, fast = np.empty(periods), np.empty(periods)
    clock = time.perf_counter_ns
    for k in range(periods):
        t0 = clock()
        for fs, _, values in cmd_values:
            fs.message.encode(values, scaling=True, strict=False)
        for fs, _, data in fb:
            fs.message.decode(data, decode_choices=False, scaling=False)
        t1 = clock()
        for _, frame, values in cmd_values:
            frame.encode(values)
        for _, frame, data in fb:
            frame.decode_raw(data)
        t2 = clock()
        slow[k], fast[k] = (t1 - t0) / 1e3, (t2 - t1) / 1e3
    return float(np.median(slow)), float(np.median(fast))


if __name__ == "__main__":
    main()
