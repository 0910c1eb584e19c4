"""Progress lines for long commands: a live line on a terminal, a line per 10 % otherwise."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Reports ``label: done/total unit`` to `stream` (stderr by default)."""

    def __init__(self, label: str, unit: str = "s", stream: TextIO | None = None) -> None:
        self.label = label
        self.unit = unit
        self.stream = stream or sys.stderr
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_decile = -1
        self._last_draw = 0.0
        self._started = time.monotonic()

    def __call__(self, done: float, total: float) -> None:
        frac = 0.0 if total <= 0 else min(1.0, done / total)
        elapsed = time.monotonic() - self._started
        text = f"{self.label}: {done:7.1f}/{total:.1f} {self.unit} ({frac:4.0%}, {elapsed:.0f} s)"
        if self._tty:
            now = time.monotonic()
            if now - self._last_draw > 0.1 or frac >= 1.0:
                self.stream.write("\r" + text + ("\n" if frac >= 1.0 else ""))
                self.stream.flush()
                self._last_draw = now
        else:
            decile = int(frac * 10)
            if decile != self._last_decile:
                self._last_decile = decile
                self.stream.write(text + "\n")
                self.stream.flush()
