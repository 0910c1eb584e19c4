"""The rows a benchmark hands to `make bench`: figure, value, target, met or not, load average."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

#: The robust law without the arm's modes (its swing damping and its disturbance observer), as
#: config overrides: the law as it was before them, so that what the code's layout costs is
#: told apart from what they cost.
WITHOUT_ARM_MODES: dict[str, Any] = {
    "arm_swing": {"enabled": False},
    "gains": {"robust": {"arm_dob_tau": 0.0}},
}


def row(
    figure: str, value: str, target: str = "", met: bool | None = None, load: str | None = None
) -> dict[str, Any]:
    """One table row; `met` None for a figure without a target.

    `load`: the 1-min load averages of the repeats (`spread`); the one now by default.
    """
    return {
        "figure": figure,
        "value": value,
        "target": target,
        "met": met,
        "load": load if load is not None else f"{os.getloadavg()[0]:.2f}",
    }


def write_rows(path: Path | None, rows: list[dict[str, Any]]) -> None:
    """Write `rows` as JSON to `path` (nothing when None)."""
    if path is not None:
        path.write_text(json.dumps(rows, indent=1))


def spread(values: list[float], fmt: str = "{:.1f}") -> str:
    """``lo-hi`` of repeated figures (one number when they agree at `fmt`)."""
    lo, hi = fmt.format(min(values)), fmt.format(max(values))
    return lo if lo == hi else f"{lo}-{hi}"
