"""The foreign-command check: whether a drive applies an effort none of our commands asked for."""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.can.assembly import FeedbackSample
from drivers.can.frames import Node

log = logging.getLogger("hil.sensors")

#: Entries of u = [yaw, mass x, mass y, tau1..7] whose applied effort each node reports.
EFFORT_INDEX: dict[Node, tuple[int, ...]] = {
    Node.MASS_DRIVE_X: (1,),
    Node.MASS_DRIVE_Y: (2,),
    Node.ARM: tuple(range(3, 10)),
}  # (each a run of consecutive entries: qm_force holds u[1:3], qr_tau u[3:10])
#: Commands this recent count when the applied effort is compared with them [s]; when none
#: is (a lockstep plant that held its step, a stalled loop), the last few commands count.
EFFORT_WINDOW_S = 0.25
EFFORT_LAST_COMMANDS = 8
#: Slack of that comparison: absolute [N, N m] and relative to the largest recent command.
EFFORT_TOLERANCE = 1.0
EFFORT_TOLERANCE_REL = 0.05


class CommandHistory:
    """The daemon's newest commands with their send times, and their bounds over a window.

    A ring of the newest `size` commands, in two arrays; `bounds` scans it (numpy, over the
    whole ring), `newest` gives the newest command alone (the foreign-command check's fast
    path: an effort within the bounds of the newest command is within those of any set of
    commands that holds it).

    Parameters
    ----------
    size
        Commands kept (the oldest is overwritten).
    width
        Entries of a command u (10: yaw, mass x, mass y, tau1..7).
    """

    def __init__(self, size: int = 256, width: int = 10) -> None:
        self._size = size
        self._width = width
        self._t: NDArray[np.float64] = np.full(size, -math.inf)  # (size,) send times [s]
        self._u: NDArray[np.float64] = np.zeros((size, width))  # (size, width) commands
        self._n = 0
        self._newest: list[float] | None = None  # the newest command, None if not finite
        self._newest_t = math.nan  # its send time [s]

    def __len__(self) -> int:
        return min(self._n, self._size)

    def append(self, t: float, u: Any) -> None:
        """Command `u` (width,) sent at monotonic time `t` [s]."""
        arr = np.asarray(u, dtype=np.float64)
        if arr.shape != (self._width,):
            arr = np.broadcast_to(arr, (self._width,))
        i = self._n % self._size
        self._t[i] = t
        self._u[i] = arr
        self._n += 1
        row: list[float] = arr.tolist()
        self._newest_t = float(t)
        self._newest = row if all(math.isfinite(x) for x in row) else None

    def newest(self, now: float, window: float) -> list[float] | None:
        """The newest command (width,) if it is finite and sent in the last `window` [s]
        before `now` (then `recent` holds it); else None."""
        if self._newest is not None and now - self._newest_t <= window:
            return self._newest
        return None

    def recent(self, now: float, window: float, last: int) -> NDArray[np.float64]:
        """(n, width): the commands of the last `window` [s] before `now`, or when there are
        none, the newest `last` ones (a loop that stalled, a lockstep plant that held)."""
        inside = now - self._t <= window
        if inside.any():
            return self._u[inside]
        k = min(last, len(self))
        return self._u[(self._n - 1 - np.arange(k)) % self._size]

    def bounds(
        self, key: tuple[int, ...], now: float, window: float, last: int
    ) -> tuple[list[float], list[float], int]:
        """The range of entries `key` of the commands `recent` gives, each widened to 0.

        Returns
        -------
        lo, hi : list of float
            (len(key),) min(0, smallest command) and max(0, largest command) of each entry
            (NaN where a command holds a NaN).
        count
            Number of commands they cover.
        """
        recent = self.recent(now, window, last)
        cmds = recent[:, list(key)]
        lo = np.minimum(0.0, cmds.min(axis=0, initial=0.0))
        hi = np.maximum(0.0, cmds.max(axis=0, initial=0.0))
        return lo.tolist(), hi.tolist(), len(recent)


def effort_fits(effort: list[float], lo: list[float], hi: list[float]) -> bool:
    """Whether each effort lies within the range of its bounds widened to 0, [min(0, lo) -
    tol, max(0, hi) + tol], tol = `EFFORT_TOLERANCE` + `EFFORT_TOLERANCE_REL` times the
    larger magnitude of the two (a NaN bound compares nothing).

    With lo = hi = one command it is the range of that command alone (the fast path of
    `ForeignCommandCheck.check`).
    """
    # (comparisons only, no calls: this runs for every node's feedback set)
    for e, low, high in zip(effort, lo, hi, strict=True):
        if low != low or high != high:
            continue  # a NaN command: nothing compares outside it
        low = low if low < 0.0 else 0.0
        high = high if high > 0.0 else 0.0
        tol = EFFORT_TOLERANCE + EFFORT_TOLERANCE_REL * (high if high > -low else -low)
        if e < low - tol or e > high + tol:
            return False
    return True


class ForeignCommandCheck:
    """Compares the efforts the drives apply with the commands the daemon sent (`check`).

    Attributes
    ----------
    commands
        The commands sent (`record` appends to it).
    times
        Monotonic time [s] of each node's newest foreign effort (`mark` sets it).
    foreign_commands
        Feedback sets found foreign (counter).
    """

    def __init__(self) -> None:
        self.commands = CommandHistory()
        self.times: dict[Node, float] = {}
        self.foreign_commands = 0
        self._recorded: Any = None  # the newest command recorded (by identity)
        self._checked: dict[Node, float] = {}  # when each node's effort was checked [s]

    def record(self, t: float, command: Any) -> None:
        """`command` (10,) is in the frames sent at `t` [s] (once: a command seen before is not
        appended again; None records nothing)."""
        if command is not None and command is not self._recorded:
            self._recorded = command
            self.commands.append(t, command)

    def mark(self, node: Node, now: float) -> None:
        """`node`'s effort was found foreign at `now` [s] (`times`)."""
        self.times[node] = now

    def counters(self) -> dict[str, int]:
        """The check's counter."""
        return {"foreign_commands": self.foreign_commands}

    def check(self, node: Node, sample: FeedbackSample, now: float) -> bool:
        """Whether `node`'s applied effort in `sample` fits none of our recent commands.

        Each effort must lie between 0 (a drive that stopped or brakes) and a command sent in
        the last `EFFORT_WINDOW_S` before this node's previous feedback set or since (or, when
        none was, one of the last `EFFORT_LAST_COMMANDS`), within `EFFORT_TOLERANCE` +
        `EFFORT_TOLERANCE_REL` times the largest of them; anything else was commanded by
        someone else. The window reaching back past the previous set matters after a gap: a
        plant or bus that stalled reports, in its first set after the stall, the effort of the
        command it held through it, which may be older than the window while the daemon braked.
        """
        index = EFFORT_INDEX.get(node)
        if index is None:
            return False
        previous = self._checked.get(node, now)
        self._checked[node] = now
        window = EFFORT_WINDOW_S + max(0.0, now - previous)
        first, applied = (1, sample.qm_force) if index[0] < 3 else (3, sample.qr_tau)
        effort = applied[index[0] - first : index[-1] - first + 1].tolist()
        newest = self.commands.newest(now, window)
        if newest is not None:
            # The newest command is among those the window covers, so their bounds are at
            # least as wide as its own: an effort that fits it fits them (no scan needed).
            own = newest[index[0] : index[-1] + 1]
            if effort_fits(effort, own, own):
                return False
        lo, hi, count = self.commands.bounds(index, now, window, EFFORT_LAST_COMMANDS)
        if effort_fits(effort, lo, hi):
            return False
        self.foreign_commands += 1
        if now - self.times.get(node, -math.inf) > 1.0:  # once per episode
            log.warning(
                "%s applies %s, not within [%s, %s] of our %d recent commands",
                node.name.lower(),
                np.array2string(np.array(effort), precision=2),
                np.array2string(np.array(lo), precision=2),
                np.array2string(np.array(hi), precision=2),
                count,
            )
        return True
