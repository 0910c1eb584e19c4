"""`hil run --config FILE`: the controller daemon's entry point."""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger("hil.daemon")


def _cmd_run(args: argparse.Namespace) -> int:
    # imported here: `hil run --help` (and `hil --help`) need none of the daemon
    from hil.config import load_config
    from hil.daemon.logs import setup_logging
    from hil.daemon.service import ControllerService

    cfg = load_config(args.config)
    setup_logging(args.log_level or cfg.logging.level)
    service = ControllerService(cfg, timing=cfg.controller.timing)
    if cfg.telemetry.enabled and not args.no_telemetry:
        from hil.daemon.telemetry.publisher import TelemetryService

        service.telemetry = TelemetryService(cfg.telemetry, service.status, service.config_dict())
    service.install_signal_handlers()
    return service.run()


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``hil run``."""
    p = sub.add_parser("run", help="the controller daemon (systemd Type=notify service)")
    p.add_argument("--config", metavar="FILE", required=True, help="TOML configuration")
    p.add_argument(
        "--log-level", choices=("debug", "info", "warning", "error"), help="overrides logging.level"
    )
    p.add_argument("--no-telemetry", action="store_true", help="do not start zenoh telemetry")
    p.set_defaults(func=_cmd_run)
