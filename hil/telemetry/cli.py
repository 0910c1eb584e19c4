"""Telemetry subcommands of ``hil`` (telemetry, record, plot); filled in by the telemetry work."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the telemetry subcommands to the ``hil`` parser."""
