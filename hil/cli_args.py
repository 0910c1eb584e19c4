"""Command-line value parsers: angles (numbers or multiples of pi) and lists of them.

Light on purpose (no numpy at import, nothing of the physics): the operator tools
(`hil.telemetry.cli`) and the main command line (`hil.cli`) share them.
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING

from hil.errors import UsageError

if TYPE_CHECKING:  # numpy is imported where it is used: `hil --help` needs none of it
    import numpy as np

_PI_TERM = re.compile(r"^([+-]?)(\d+(?:\.\d*)?|\.\d+)?\s*\*?\s*pi\s*(?:/\s*(\d+(?:\.\d*)?))?$")


def parse_angle(text: str, what: str) -> float:
    """A number, or a multiple of pi such as ``pi/4``, ``-pi/2``, ``3*pi/4``."""
    s = text.strip().lower()
    try:
        value = float(s)
    except ValueError:
        m = _PI_TERM.match(s)
        if not m:
            raise UsageError(f"{what}: {text!r} is not a number (or a multiple of pi)") from None
        sign = -1.0 if m.group(1) == "-" else 1.0
        factor = float(m.group(2)) if m.group(2) else 1.0
        divisor = float(m.group(3)) if m.group(3) else 1.0
        if divisor == 0:
            raise UsageError(f"{what}: division by zero in {text!r}") from None
        value = sign * factor * math.pi / divisor
    if not math.isfinite(value):
        raise UsageError(f"{what}: {text!r} is not finite")
    return value


def parse_list(text: str, count: int, what: str) -> np.ndarray:
    """`count` comma-separated numbers (or multiples of pi)."""
    import numpy as np

    parts = [p for p in text.split(",")]
    if len(parts) != count or any(not p.strip() for p in parts):
        raise UsageError(f"{what} needs {count} comma-separated numbers, got {text!r}")
    return np.array([parse_angle(p, f"{what}[{i + 1}]") for i, p in enumerate(parts)])
