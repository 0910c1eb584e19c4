"""An echo peer for checking a CAN link: every frame it receives comes back on id + offset.

Run it on one end of a bus and talk to it from the other, e.g.::

    python -m drivers.can.echo --interface socketcan --channel vcan0 --offset 0x400

It prints ``ready`` once the bus is open, echoes every standard frame with id < 0x800 - offset
(same data, same DLC) on ``id + offset``, never echoes ids >= offset (so two echo peers cannot
loop), and exits on SIGTERM/SIGINT or after ``--max-seconds``. It imports python-can only, so
that it starts quickly even in the slow vcan guest.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Sequence
from types import FrameType

import can

from drivers.can.bus import CanEndpoint, open_bus
from drivers.can.errors import BusError

#: Largest standard (11-bit) id + 1.
ID_SPACE = 0x800


def echo_ids(offset: int) -> range:
    """The ids an echo peer with ``offset`` transmits (and so drops as its own)."""
    return range(offset, ID_SPACE)


def run_echo(endpoint: CanEndpoint, offset: int, stop: threading.Event, poll: float = 0.05) -> int:
    """Echo frames on ``endpoint`` until ``stop`` is set; return how many were echoed.

    Parameters
    ----------
    endpoint
        Open endpoint whose ``own_ids`` include :func:`echo_ids` (its own echoes come back on
        udp_multicast).
    offset
        Added to the id of each echoed frame.
    stop
        Set it to end the loop.
    poll
        Longest wait for a frame before checking ``stop`` again [s].
    """
    echoed = 0
    while not stop.is_set():
        msg = endpoint.recv(poll)
        if msg is None or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            continue
        if msg.arbitration_id >= offset:
            continue
        reply = can.Message(
            arbitration_id=msg.arbitration_id + offset,
            is_extended_id=False,
            dlc=msg.dlc,
            data=bytes(msg.data),
        )
        echoed += endpoint.send([reply])
    return echoed


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point; see the module docstring."""
    parser = argparse.ArgumentParser(prog="python -m drivers.can.echo", description=__doc__)
    parser.add_argument("--interface", default="socketcan", help="python-can interface")
    parser.add_argument("--channel", default=None, help="channel (default per interface)")
    parser.add_argument("--offset", type=lambda s: int(s, 0), default=0x400, help="id offset")
    parser.add_argument("--max-seconds", type=float, default=300.0, help="exit after this long")
    args = parser.parse_args(argv)
    if not 0 < args.offset < ID_SPACE:
        parser.error("--offset must be in 1..0x7FF")

    stop = threading.Event()

    def _stop(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        bus = open_bus(args.interface, args.channel)
    except BusError as err:
        print(f"echo: {err}", file=sys.stderr, flush=True)
        return 2
    with CanEndpoint(bus, echo_ids(args.offset)) as endpoint:
        print("ready", flush=True)
        timer = threading.Timer(args.max_seconds, stop.set)
        timer.daemon = True
        timer.start()
        started = time.monotonic()
        echoed = run_echo(endpoint, args.offset, stop)
        timer.cancel()
        print(
            f"echoed {echoed} frames in {time.monotonic() - started:.1f} s; "
            f"own frames dropped {endpoint.stats.own_dropped}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
