"""``hil foxglove``: serve a daemon's telemetry and 3D scene to Foxglove (WebSocket).

Exit status: 0 on a stop by SIGINT/SIGTERM or at ``--duration``; 2 for a bad argument or a
port that cannot be served (one line, `hil.errors.UsageError`).
"""

from __future__ import annotations

import argparse
import ipaddress
import sys
import time

from hil.errors import UsageError
from hil.operator.cli import _add_zenoh, _close, _open, _positive, _stop_on_signals

HELP = "serve a daemon's telemetry and 3D scene to Foxglove (WebSocket, ws://127.0.0.1:8765)"
#: The readiness line's start (stderr): the server listens and the subscription is declared.
READY = "foxglove: serving "


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``foxglove`` to the ``hil`` parser."""
    p = sub.add_parser("foxglove", help=HELP)
    _add_zenoh(p)
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address the WebSocket server listens on (127.0.0.1; another one only when "
        "asked: anyone who reaches it can watch)",
    )
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (8765; 0: any free)")
    p.add_argument(
        "--max-rate",
        type=float,
        default=50.0,
        help="states and scenes per second to the clients, at most (50)",
    )
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.set_defaults(func=_cmd_foxglove)


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _check_host(host: str) -> None:
    if host == "localhost":
        return
    try:
        ipaddress.ip_address(host)
    except ValueError:
        raise UsageError(f"--host {host!r} is not an IP address (e.g. 127.0.0.1)") from None


def _cmd_foxglove(args: argparse.Namespace) -> int:
    _check_host(args.host)
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port must be in 0..65535, got {args.port}")
    _positive(args.duration, "--duration")
    if not (args.max_rate > 0 and args.max_rate <= 1e4):
        raise UsageError(f"--max-rate must be in (0, 10000] per second, got {args.max_rate}")
    from hil.operator.foxglove_bridge import FoxgloveBridge

    session, source = _open(args)
    try:
        try:
            bridge = FoxgloveBridge(
                session, args.id, host=args.host, port=args.port, max_rate_hz=args.max_rate
            )
        except Exception as exc:  # the sdk's own error: the port is taken, the address absent
            raise UsageError(f"cannot serve on {args.host}:{args.port}: {exc}") from None
        try:
            with _stop_on_signals() as stop:
                bridge.start()
                if not _loopback(args.host):
                    print(
                        f"foxglove: listening on {args.host}, not loopback: anyone who reaches "
                        f"port {bridge.port} there can watch this platform's telemetry",
                        file=sys.stderr,
                    )
                print(
                    f"{READY}hil/{args.id}/* from {source} on ws://{args.host}:{bridge.port} "
                    "(Foxglove: Open connection > Foxglove WebSocket; layout "
                    "docs/foxglove/layout.json)",
                    file=sys.stderr,
                    flush=True,
                )
                start = time.monotonic()
                while not stop.wait(0.2):
                    if args.duration is not None and time.monotonic() - start >= args.duration:
                        break
        finally:
            bridge.close()
        counts = ", ".join(f"{n} {k.split('.')[-1]}" for k, n in bridge.counts.items())
        print(
            f"foxglove: forwarded {counts}, {bridge.scenes} scenes; {bridge.rate_skipped} "
            f"states over the rate bound, {bridge.inbox_drops} dropped, {bridge.invalid} "
            f"invalid; daemon restarts seen {bridge.restarts}",
            file=sys.stderr,
        )
    finally:
        _close(session)
    return 0
