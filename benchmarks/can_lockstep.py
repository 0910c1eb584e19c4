"""Lockstep round trip over a real CAN link: 6 command frames out, 9 feedback frames back.

Run: ``.venv/bin/python benchmarks/can_lockstep.py [--periods 2000] [--rate 200]``
(``--interface bench`` for the desk's batching bus; ``--interface socketcan --channel vcan0``
where a vcan0 exists; ``--receive recv`` to read one frame per `CanEndpoint.recv` call (a
reader thread's way; the daemon reads batches); ``--path messages`` to send and read
``can.Message`` objects instead of the (id, payload) pairs of `CanEndpoint.send_data` and
`poll_frames`).

The controller (this process) sends one period's commands with seq k and waits until the
feedback sample with seq k is complete; a plant process decodes and assembles the commands
and answers with nine feedback frames carrying the same seq, as the virtual plant does in
lockstep. The controller reads without threads by default: ``select`` on `CanEndpoint.fileno`,
then `FrameReader.poll(0)` for every frame pending. With ``udp_multicast`` (the default) or
``bench`` the
script first re-runs itself inside a private network namespace made with ``unshare -n`` (only
``lo``, multicast routed to it), so no packet leaves it. Prints figures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import gc
import os
import select
import shlex
import subprocess
import sys
import time

import numpy as np

from drivers.can.assembly import CommandAssembler, FeedbackAssembler
from drivers.can.bus import CanEndpoint
from drivers.can.errors import FrameError
from drivers.can.frames import CommandFrame, FeedbackFrame, Frame, Node
from drivers.can.message import decode_message, to_messages
from drivers.can.protocol import CanProtocol
from drivers.can.reader import FrameReader
from drivers.can.sequence import wrap_seq

_INSIDE = "PENDULUM_HIL_CAN_BENCH_NETNS"
PLANT_NODES = (Node.MASS_DRIVE_X, Node.MASS_DRIVE_Y, Node.ARM)


def plant(interface: str, channel: str | None, pairs: bool) -> None:
    """Answer every complete command with one feedback sample of the same seq."""
    proto = CanProtocol()
    own = frozenset().union(*(proto.transmit_ids(n) for n in PLANT_NODES))
    asm = CommandAssembler(proto)
    qm, qr = np.array([0.1, -0.1]), np.linspace(-1.0, 1.0, 7)
    gc.collect()
    gc.freeze()
    with CanEndpoint.open(interface, channel, own) as ep:
        print("ready", flush=True)
        while True:
            if pairs:
                frames = ep.poll_frames(proto, 1.0).frames
            else:
                frames = []
                for msg in ep.poll(1.0):
                    try:
                        frames.append(decode_message(proto, msg))
                    except FrameError:
                        continue
            for frame in frames:
                if isinstance(frame, CommandFrame) and (cmd := asm.feed(frame)) is not None:
                    args = (qm, qm, cmd.u[1:3], qr, qr, cmd.u[3:], cmd.seq)
                    if pairs:
                        ep.send_data(proto.encode_feedback(*args))
                    else:
                        ep.send(to_messages(proto.encode_feedback(*args)))


def controller(args: argparse.Namespace) -> None:
    """Run the lockstep loop against a plant child process and print the round trips."""
    child = subprocess.Popen(
        [sys.executable, __file__, "--role", "plant", "--interface", args.interface]
        + ["--path", args.path]
        + (["--channel", args.channel] if args.channel else []),
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None
        if child.stdout.readline().strip() != "ready":
            raise SystemExit("plant did not start")
        proto = CanProtocol()
        fb = FeedbackAssembler(proto)
        rtt = np.full(args.periods, np.nan)
        period = 1.0 / args.rate
        u = np.linspace(-50.0, 50.0, 10)
        gc.collect()
        gc.freeze()
        with CanEndpoint.open(
            args.interface, args.channel, proto.transmit_ids(Node.CONTROLLER)
        ) as ep:
            reader = FrameReader(ep, proto)
            fd = ep.fileno() if args.receive == "select" else None
            start = time.monotonic() + 0.2
            for k in range(args.periods):
                while (left := start + k * period - time.monotonic()) > 0:
                    time.sleep(left)
                seq = wrap_seq(k)
                t0 = time.monotonic_ns()
                if args.path == "pairs":
                    ep.send_data(proto.encode_commands(u, seq))
                else:
                    ep.send(to_messages(proto.encode_commands(u, seq)))
                deadline = time.monotonic() + min(period, 0.05)
                while not fb.has(seq) and (left := deadline - time.monotonic()) > 0:
                    if fd is None:  # --receive recv: one frame per call
                        msg = ep.recv(left)
                        if msg is None:
                            break
                        try:
                            frames: list[Frame] = [decode_message(proto, msg)]
                        except FrameError:
                            continue
                    else:  # --receive select: wait on the descriptor, take all pending
                        if not select.select([fd], [], [], left)[0]:
                            break
                        if args.path == "pairs":
                            frames = reader.poll(0.0)
                        else:
                            frames = []
                            for msg in ep.poll(0.0):
                                try:
                                    frames.append(decode_message(proto, msg))
                                except FrameError:
                                    continue
                    now = time.monotonic()
                    for frame in frames:
                        if isinstance(frame, FeedbackFrame):
                            fb.feed(frame, now)
                if fb.has(seq):
                    rtt[k] = (time.monotonic_ns() - t0) / 1e3
        ok = rtt[~np.isnan(rtt)]
        print(
            f"CAN lockstep on {args.interface} ({args.receive}, {args.path}), {args.periods} "
            f"periods at "
            f"{args.rate:g} Hz: "
            f"{ok.size} answered in time, {args.periods - ok.size} missed"
        )
        if ok.size:
            p50, p90, p99 = np.percentile(ok, [50, 90, 99])
            print(
                f"  command -> complete feedback: p50 {p50:.0f} us   p90 {p90:.0f} us   "
                f"p99 {p99:.0f} us   max {ok.max():.0f} us"
            )
        print(f"  controller link stats: {proto.stats.as_dict()}")
        print(f"  own frames dropped: {ep.stats.own_dropped}")
    finally:
        child.terminate()
        child.wait(timeout=10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--interface", default="udp_multicast")
    parser.add_argument("--channel", default=None)
    parser.add_argument("--periods", type=int, default=2000)
    parser.add_argument("--rate", type=float, default=200.0)
    parser.add_argument("--role", choices=("controller", "plant"), default="controller")
    parser.add_argument(
        "--receive",
        choices=("select", "recv"),
        default="select",
        help="controller: select on fileno() + FrameReader.poll(0), or recv() frame by frame",
    )
    parser.add_argument(
        "--path",
        choices=("pairs", "messages"),
        default="pairs",
        help="(id, payload) pairs (send_data, poll_frames) or can.Message objects",
    )
    args = parser.parse_args()
    if args.role == "plant":
        plant(args.interface, args.channel, args.path == "pairs")
        return
    if args.interface in ("udp_multicast", "bench") and os.environ.get(_INSIDE) != "1":
        inner = " ".join(shlex.quote(a) for a in [sys.executable, __file__, *sys.argv[1:]])
        setup = "ip link set lo up && ip route add 224.0.0.0/4 dev lo"
        env = {**os.environ, _INSIDE: "1"}
        cmd = ["unshare", "-n", "sh", "-c", f"{setup} && exec {inner}"]
        raise SystemExit(subprocess.run(cmd, env=env).returncode)
    controller(args)


if __name__ == "__main__":
    main()
