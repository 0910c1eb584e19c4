"""Arithmetic of the protocol's 8-bit rolling counters (``seq``, ``counter``): 0..255, wrapping."""

from __future__ import annotations

#: Number of distinct counter values.
SEQ_MODULO = 256


def wrap_seq(count: int) -> int:
    """The counter value of the ``count``-th period or sample (counting from 0): count mod 256."""
    return count % SEQ_MODULO


def next_seq(seq: int) -> int:
    """Return the counter value that follows ``seq`` (255 is followed by 0)."""
    return (seq + 1) % SEQ_MODULO


def seq_delta(newer: int, older: int) -> int:
    """Signed distance from ``older`` to ``newer`` on the 8-bit circle, in -128..127.

    Positive means ``newer`` comes after ``older``: ``seq_delta(0, 255) == 1``,
    ``seq_delta(255, 0) == -1``.
    """
    return (newer - older + SEQ_MODULO // 2) % SEQ_MODULO - SEQ_MODULO // 2
