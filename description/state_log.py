"""The state log format (``log.csv``, ``plant_log.csv``): columns, writers and reader, and the
targets a run drives to (`RunTargets`).

Both sides share it: the plant and the desk's runs write these logs and the desk judges them,
the operator tools export recordings to them and plot them.

One header row, then one row per logged control step, SI units (rad, m, s, N, N m). The first
15 columns are the fixed interface of the log (readers rely on them); rates and the applied
commands follow:

    t, alpha, beta, gamma, qm_x, qm_y, q1..q7, xc, yc,
    alpha_dot, beta_dot, gamma_dot, qm_x_dot, qm_y_dot, q1_dot..q7_dot,
    u_yaw, u_mx, u_my, u1..u7

x_c, y_c are the world x-y centre of mass relative to the suspension point.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import NDArray

from description.names import NQ, NU

Vector = NDArray[np.float64]

Q_COLUMNS: tuple[str, ...] = (
    "alpha",
    "beta",
    "gamma",
    "qm_x",
    "qm_y",
    *(f"q{i}" for i in range(1, 8)),
)
QDOT_COLUMNS: tuple[str, ...] = tuple(f"{c}_dot" for c in Q_COLUMNS)
U_COLUMNS: tuple[str, ...] = ("u_yaw", "u_mx", "u_my", *(f"u{i}" for i in range(1, 8)))
#: The fixed head of every state log.
REQUIRED_COLUMNS: tuple[str, ...] = ("t", *Q_COLUMNS, "xc", "yc")
LOG_COLUMNS: tuple[str, ...] = (*REQUIRED_COLUMNS, *QDOT_COLUMNS, *U_COLUMNS)

#: Where a row's parts sit (a row of `StateLogWriter.next_row`): t at 0, then these.
LOG_Q = slice(1, 1 + NQ)
LOG_XC = slice(LOG_Q.stop, LOG_Q.stop + 2)
LOG_QDOT = slice(LOG_XC.stop, LOG_XC.stop + NQ)
LOG_U = slice(LOG_QDOT.stop, LOG_QDOT.stop + NU)
#: The extra columns, after the fixed ones.
LOG_EXTRA = slice(LOG_U.stop, None)


class StateLogWriter:
    """Writes state rows to a CSV file; `close` writes what is left (``contextlib.closing``
    makes it a ``with`` block).

    Parameters
    ----------
    path
        The CSV file (its folder is made).
    decimation
        Every `decimation`-th row given is written, starting with the first.
    extra_columns
        Names of the columns after `LOG_COLUMNS` (each row fills them).
    block_rows
        Rows kept in a preallocated block and formatted together once it is full (and on
        `flush` and `close`); 1 formats each row when the next one is asked for. The file's
        text is the same for every block size.
    """

    def __init__(
        self,
        path: str | Path,
        decimation: int = 1,
        extra_columns: Sequence[str] = (),
        block_rows: int = 1,
    ) -> None:
        if block_rows < 1:
            raise ValueError(f"a log block holds at least one row, got {block_rows}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] = self.path.open("w", newline="", encoding="utf-8")
        self._fh.write(",".join((*LOG_COLUMNS, *extra_columns)) + "\r\n")
        self._extra = len(extra_columns)
        self._decimation = max(1, int(decimation))
        self._count = 0
        self._block = np.zeros((block_rows, len(LOG_COLUMNS) + self._extra))
        self._filled = 0  # rows of the block handed out and not yet written
        self._row_format = row_format(self._extra)
        self.rows = 0

    def next_row(self) -> Vector | None:
        """The row to fill for one step, or None when the decimation leaves this step out.

        The row (len(LOG_COLUMNS) + extra,) is a view into the block, in column order (t at
        0, then `LOG_Q`, `LOG_XC`, `LOG_QDOT`, `LOG_U`, `LOG_EXTRA`); the caller fills every
        entry before the next call, `flush` or `close`. Each call counts as one step, as
        `write` does.
        """
        self._count += 1
        if (self._count - 1) % self._decimation:
            return None
        if self._filled == self._block.shape[0]:
            self._write_block()
        row: Vector = self._block[self._filled]
        self._filled += 1
        self.rows += 1
        return row

    def write(
        self, t: float, q: Vector, qdot: Vector, xc: Vector, u: Vector, extra: Sequence[float] = ()
    ) -> None:
        """Log one step (every `decimation`-th call is written); `extra` fills the extra columns.

        Raises ValueError when `extra` does not have one value per extra column.
        """
        if len(extra) != self._extra:
            raise ValueError(f"{self._extra} extra log values expected, got {len(extra)}")
        row = self.next_row()
        if row is None:
            return
        row[0] = t
        row[LOG_Q] = q[:NQ]
        row[LOG_XC] = xc[:2]
        row[LOG_QDOT] = qdot[:NQ]
        row[LOG_U] = u[:NU]
        row[LOG_EXTRA] = extra

    def _write_block(self) -> None:
        n = self._filled
        if n:
            self._fh.write((self._row_format * n) % tuple(self._block[:n].ravel().tolist()))
            self._filled = 0

    def flush(self) -> None:
        """Write the rows given so far and flush the file."""
        self._write_block()
        self._fh.flush()

    def close(self) -> None:
        """Write the rows given so far and close the file (idempotent)."""
        if not self._fh.closed:
            self._write_block()
            self._fh.close()


def row_format(n_extra: int = 0) -> str:
    """The printf format of one log row (`LOG_COLUMNS` then `n_extra` columns), CRLF-ended.

    The same text `StateLogWriter.write` produces: t with 6 decimals, the rest 9 significant
    digits, comma-separated, the line ending of `csv.writer`.
    """
    return ",".join(["%.6f", *["%.9g"] * (len(LOG_COLUMNS) - 1 + n_extra)]) + "\r\n"


def write_state_rows(
    path: str | Path,
    rows: NDArray[np.float64],
    every: int = 1,
    extra_columns: Sequence[str] = (),
) -> int:
    """Write a whole log at once: `rows` (N, len(LOG_COLUMNS) + len(extra_columns)) in column order.

    Every `every`-th row is written, starting with the first (``every = 1``: all of them); the
    file is byte for byte what `StateLogWriter` writes for the same rows and decimation. Returns
    the number of rows written. Raises ValueError on a bad shape or `every` < 1.
    """
    width = len(LOG_COLUMNS) + len(extra_columns)
    if rows.ndim != 2 or rows.shape[1] != width:
        raise ValueError(f"log rows must be (N, {width}), got {rows.shape}")
    if every < 1:
        raise ValueError(f"log decimation must be a positive number of rows, got {every}")
    kept = rows[::every]
    fmt = row_format(len(extra_columns))
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    header = ",".join((*LOG_COLUMNS, *extra_columns)) + "\r\n"
    body = "".join([fmt % tuple(r) for r in kept.tolist()])
    with out.open("w", newline="", encoding="utf-8") as fh:
        fh.write(header)
        fh.write(body)
    return int(kept.shape[0])


@dataclass(frozen=True)
class StateLog:
    """A state log read back: named columns as arrays."""

    columns: dict[str, Vector]

    def __getitem__(self, name: str) -> Vector:
        return self.columns[name]

    @property
    def t(self) -> Vector:
        return self.columns["t"]

    def stack(self, names: Sequence[str]) -> NDArray[np.float64]:
        """Columns `names` as an (N, len(names)) array."""
        return np.column_stack([self.columns[n] for n in names])

    def __len__(self) -> int:
        return int(self.t.size)


@dataclass(frozen=True)
class RunTargets:
    """What the run was driving to."""

    gamma_des: float
    qr_des: Vector
    qm_star: Vector


def read_state_log(path: str | Path) -> StateLog:
    """Read a state log; raises ValueError naming a missing column or a bad row."""
    p = Path(path)
    with p.open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise ValueError(f"{p}: empty file, no header row") from None
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if missing:
            raise ValueError(f"{p}: missing column {missing[0]!r}")
        rows = []
        for lineno, row in enumerate(reader, start=2):
            if len(row) != len(header):
                raise ValueError(f"{p}:{lineno}: {len(row)} fields, header has {len(header)}")
            try:
                rows.append([float(v) for v in row])
            except ValueError:
                raise ValueError(f"{p}:{lineno}: a field is not a number") from None
    data = np.array(rows, dtype=float).reshape(-1, len(header))
    return StateLog({name: data[:, i].copy() for i, name in enumerate(header)})
