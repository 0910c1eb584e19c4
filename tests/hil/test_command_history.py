"""The daemon's command history: the sliding bounds equal a scan of every command kept.

`CommandHistory.bounds` keeps a sliding minimum and maximum per caller; the foreign-command
check (`SensorHub._foreign_command`) relies on it giving exactly what the plain rule gives:
min(0, smallest) and max(0, largest) of each entry over the commands with ``now - t <=
window``, or when there are none, over the newest ``last`` ones.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.daemon.sensors import EFFORT_INDEX, CommandHistory

KEYS = tuple(EFFORT_INDEX.values())


def _scan(
    history: list[tuple[float, list[float]]],
    size: int,
    key: tuple[int, ...],
    now: float,
    window: float,
    last: int,
) -> tuple[list[float], list[float], int]:
    kept = history[-size:]
    inside = [u for t, u in kept if now - t <= window]
    cmds = inside if inside else [u for _, u in kept[::-1][:last]]
    lo = [min([0.0, *(u[j] for u in cmds)]) for j in key]
    hi = [max([0.0, *(u[j] for u in cmds)]) for j in key]
    return lo, hi, len(cmds)


values = st.floats(-300.0, 300.0, allow_nan=False, width=32)
steps = st.lists(
    st.tuples(
        st.integers(0, 4),  # commands appended before the query
        st.floats(0.0, 0.02),  # time between commands [s]
        st.floats(-0.1, 0.6),  # query time after the newest command [s]
        st.floats(0.0, 0.6),  # how far the window reaches back [s]
        st.sampled_from(KEYS),
        st.lists(values, min_size=10, max_size=10),
    ),
    min_size=1,
    max_size=120,
)


@settings(max_examples=150, deadline=None)
@given(steps=steps, size=st.sampled_from([4, 16, 256]))
def test_sliding_bounds_equal_a_scan_of_the_kept_commands(
    steps: list[tuple[int, float, float, float, tuple[int, ...], list[float]]], size: int
) -> None:
    h = CommandHistory(size=size)
    kept: list[tuple[float, list[float]]] = []
    t = 100.0
    for added, dt, ahead, window, key, u in steps:
        for k in range(added):
            t += dt
            row = [x * (k + 1) for x in u]
            h.append(t, np.array(row))
            kept.append((t, row))
        now = t + ahead
        assert h.bounds(key, now, window, 8) == _scan(kept, size, key, now, window, 8)


def test_commands_out_of_time_order_are_still_bounded_by_the_rule() -> None:
    h = CommandHistory()
    u = np.zeros(10)
    u[1] = 5.0
    h.append(10.0, u)
    assert h.bounds((1,), 10.1, 0.25, 8) == ([0.0], [5.0], 1)
    u[1] = -7.0
    h.append(9.0, u)  # a clock that stepped back: the whole history is scanned from now on
    assert h.bounds((1,), 10.1, 0.25, 8) == ([0.0], [5.0], 1)
    assert h.bounds((1,), 10.1, 1.2, 8) == ([-7.0], [5.0], 2)
    assert h.bounds((1,), 20.0, 0.25, 8) == ([-7.0], [5.0], 2)  # none inside: the last 8
