"""The offline runs' shared checks of their command-line options: the law's name and the
initial tilt (``hil simulate``, ``hil campaign``, ``hil demo``).

Here, not in `hil.cli`, because the desk's commands use them and the main command line imports
the desk's commands: `hil.cli` above `hil.desk`, no cycle. Light at import (``--help``): the
controller is loaded when a name is checked.
"""

from __future__ import annotations

import argparse

from hil.cli_args import parse_angle
from hil.errors import UsageError


def checked_law(name: str) -> str:
    """`name` if a law has it; otherwise a `UsageError` that lists the laws."""
    from controller.errors import UnknownLawError
    from controller.registry import check_law_name

    try:
        check_law_name(name)
    except UnknownLawError as exc:
        raise UsageError(str(exc)) from None
    return name


def initial_tilt(args: argparse.Namespace) -> tuple[float, float]:
    """``--initial-roll`` and ``--initial-pitch`` [rad], each within the model's 0.5 rad."""
    roll = parse_angle(args.initial_roll, "--initial-roll")
    pitch = parse_angle(args.initial_pitch, "--initial-pitch")
    for name, value in (("--initial-roll", roll), ("--initial-pitch", pitch)):
        if abs(value) > 0.5:
            raise UsageError(
                f"{name} = {value:g} rad: more than 0.5 rad is outside the model's range"
            )
    return roll, pitch
