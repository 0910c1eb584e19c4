"""A subscriber process for tests: receives a platform's stream, validates every payload.

Prints ``READY`` once connected to the publisher, runs for ``--duration`` seconds (or until
SIGTERM), optionally sleeps in its callback (a deliberately slow subscriber), and writes what it
saw as JSON.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import zenoh

from hil.telemetry.errors import SchemaError
from hil.telemetry.keys import Keys
from hil.telemetry.schema import decode_any
from hil.telemetry.session import open_session, tool_settings


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--id", default="platform1")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--sleep", type=float, default=0.0, help="seconds to sleep per sample")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)

    seen: dict[str, Any] = {
        "counts": {},
        "invalid": [],
        "state": [],
        "timing": [],
        "lifecycle": [],
        "status": [],
        "encodings": {},
    }
    lock = threading.Lock()

    def callback(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        topic = key.rsplit("/", 1)[-1]
        try:
            msg = msgspec.to_builtins(decode_any(sample.payload.to_bytes()))
        except SchemaError as exc:
            with lock:
                seen["invalid"].append(f"{key}: {exc}")
            return
        with lock:
            seen["counts"][topic] = seen["counts"].get(topic, 0) + 1
            seen["encodings"][topic] = str(sample.encoding)
            if topic == "state":
                seen["state"].append(
                    {
                        k: msg[k]
                        for k in (
                            "seq",
                            "t",
                            "cycle",
                            "q",
                            "qdot",
                            "xc",
                            "u",
                            "phi",
                            "state",
                            "law",
                        )
                    }
                )
            elif topic in ("timing", "lifecycle", "status"):
                seen[topic].append(msg)
        if args.sleep:
            time.sleep(args.sleep)

    session = open_session(tool_settings([args.connect], platform_id=args.id))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda s, f: stop.set())
    sub = session.declare_subscriber(Keys(args.id).streams, callback)
    deadline = time.monotonic() + 10.0
    while not session.info.peers_zid() and time.monotonic() < deadline:
        time.sleep(0.01)
    print("READY" if session.info.peers_zid() else "NO-PEER", flush=True)
    stop.wait(args.duration)
    undeclare: Any = sub.undeclare
    undeclare()
    with lock:
        args.out.write_text(json.dumps(seen), encoding="utf-8")
    close: Any = session.close
    close()
    print("DONE", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
