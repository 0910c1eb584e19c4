"""Waiting on a condition in tests: poll until it holds, or fail naming what never happened.

The tests synchronise with the processes they start on what those processes say or write (a
``ready:`` line in a log, a row of the plant's ground truth), never on a fixed sleep: a fixed
sleep is too short on a loaded machine and wasted time on an idle one.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")

#: Time between two looks at the condition [s].
POLL_S = 0.05


def wait_until(predicate: Callable[[], T], timeout: float, what: str, poll: float = POLL_S) -> T:
    """Call `predicate` until it returns a truthy value, and return that value.

    Parameters
    ----------
    predicate
        Looks once at the condition; a falsy result (False, None, 0, empty) means "not yet".
    timeout
        Longest wait [s] (monotonic clock).
    what
        The awaited event in words, for the failure message.
    poll
        Time between two calls [s].

    Raises
    ------
    AssertionError
        When `timeout` passed without the condition holding.
    """
    deadline = time.monotonic() + timeout
    while True:
        result = predicate()
        if result:
            return result
        if time.monotonic() >= deadline:
            raise AssertionError(f"{what}: not within {timeout:g} s")
        time.sleep(poll)


def wait_for_text(path: Path, text: str, timeout: float, after: int = 0) -> int:
    """Wait until `text` appears in the file `path` past character offset `after`.

    Returns the offset just past the match, for the next wait on the same file.
    """

    def found() -> int | None:
        content = path.read_text(errors="replace") if path.exists() else ""
        i = content.find(text, after)
        return i + len(text) if i >= 0 else None

    end = wait_until(found, timeout, f"{text!r} in {path.name}")
    assert end is not None
    return end


class CsvTail:
    """Follows a CSV file that another process appends to: its newest complete row.

    Reads only what was appended since the last look, so following a long run stays cheap;
    a row is taken once its line is complete (the writer's buffer may end mid-line).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._partial = ""
        self.columns: tuple[str, ...] = ()
        self.last: dict[str, float] = {}
        self.rows = 0

    def update(self) -> dict[str, float]:
        """Read what was appended; returns the newest complete row (empty before the first)."""
        if not self.path.exists():
            return self.last
        with self.path.open(encoding="utf-8", newline="") as fh:
            fh.seek(self._offset)
            chunk = fh.read()
            self._offset = fh.tell()
        lines = (self._partial + chunk).split("\n")
        self._partial = lines.pop()
        for row in csv.reader(line for line in lines if line):
            if not self.columns:
                self.columns = tuple(row)
                continue
            self.last = dict(zip(self.columns, map(float, row), strict=True))
            self.rows += 1
        return self.last
