"""A bus listener for the end-to-end tests: writes every frame it sees as one text line.

    python tests/e2e/bus_probe.py INTERFACE CHANNEL OUT_FILE

Line format: ``<monotonic time> <id hex> <data hex>``. Runs until SIGTERM.
"""

from __future__ import annotations

import signal
import sys
import time

from drivers.can.bus import open_bus


def main() -> int:
    interface, channel, out = sys.argv[1], sys.argv[2], sys.argv[3]
    running = True

    def stop(signum: int, frame: object) -> None:
        nonlocal running
        running = False

    signal.signal(signal.SIGTERM, stop)
    bus = open_bus(interface, channel)
    with open(out, "w", encoding="utf-8") as fh:
        fh.write("ready\n")
        fh.flush()
        while running:
            msg = bus.recv(timeout=0.05)
            if msg is None:
                continue
            fh.write(f"{time.monotonic():.6f} {msg.arbitration_id:03x} {msg.data.hex()}\n")
            fh.flush()
    bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
