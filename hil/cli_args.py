"""Command-line value parsers: angles (numbers or multiples of pi), lists of them, and numbers
within a documented range (`bounded`, an argparse ``type``).

Light on purpose (no numpy at import, nothing of the physics): the operator tools
(`hil.operator.cli`), the desk's commands and the main command line (`hil.cli`) share them,
so they sit below all three, beside `hil.errors`, and not in the `hil.cli` package (which
imports the other two).
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

from hil.errors import UsageError

if TYPE_CHECKING:  # numpy is imported where it is used: `hil --help` needs none of it
    import numpy as np

N = TypeVar("N", int, float)

#: Longest simulated run of the offline commands (simulate, reproduce, campaign, demo) [s]:
#: a run's log is kept in memory, so an absurd duration would only exhaust it.
MAX_DURATION_S = 3600.0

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


def bounded(kind: type[N], lo: N, hi: N, lo_open: bool = False) -> Callable[[str], N]:
    """An argparse ``type``: a whole number (`kind` int) or a finite number (float) in
    [`lo`, `hi`] (`lo_open`: (`lo`, `hi`]); anything else is argparse's one-line error
    naming the option, e.g. ``argument --runs: must be 1..100000, got 1000000000``.

    The range also reads in ``--help`` through `range_text`.
    """
    what = "a whole number" if kind is int else "a number"
    span = range_text(lo, hi, lo_open)

    def parse(text: str) -> N:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text[:40]!r} is not {what} ({span})") from None
        low_ok = value > lo if lo_open else value >= lo
        if not (low_ok and value <= hi):  # NaN fails both
            raise argparse.ArgumentTypeError(f"must be {span}, got {text[:40]}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its own messages
    return parse


def range_text(lo: float, hi: float, lo_open: bool = False) -> str:
    """``1..100000``, or ``> 0 and <= 3600`` for a range open at `lo`."""

    def num(v: float) -> str:
        return str(v) if isinstance(v, int) else f"{v:g}"

    return f"> {num(lo)} and <= {num(hi)}" if lo_open else f"{num(lo)}..{num(hi)}"
