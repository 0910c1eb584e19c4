"""The daemon's command history and the foreign-command check built on it.

`CommandHistory.bounds` gives what the plain rule gives: min(0, smallest) and max(0, largest)
of each entry over the commands with ``now - t <= window``, or when there are none, over the
newest ``last`` ones. The foreign-command check (`ForeignCommandCheck.check`) first compares
an effort with the newest command alone (no scan); its verdict must still be the rule's.
"""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.can.assembly import FeedbackSample
from drivers.can.frames import Node
from drivers.can.protocol import CanProtocol
from hil.config import CanConfig, Config
from hil.daemon.foreign import (
    EFFORT_INDEX,
    EFFORT_LAST_COMMANDS,
    EFFORT_TOLERANCE,
    EFFORT_TOLERANCE_REL,
    EFFORT_WINDOW_S,
    CommandHistory,
)
from hil.daemon.sensors import sensor_hub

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


def _sample(qm_force: list[float], qr_tau: list[float]) -> FeedbackSample:
    z2, z7 = np.zeros(2), np.zeros(7)
    return FeedbackSample(
        qm=z2,
        qm_dot=z2,
        qm_force=np.array(qm_force),
        qr=z7,
        qr_dot=z7,
        qr_tau=np.array(qr_tau),
        seq=0,
        node_seq={},
        t_oldest=0.0,
        t_newest=0.0,
    )


@pytest.fixture(scope="module")
def hub_cfg() -> Config:
    return msgspec.structs.replace(Config(), can=CanConfig(interface="virtual", channel="hist"))


@settings(max_examples=150, deadline=None)
@given(
    steps=st.lists(
        st.tuples(
            st.integers(0, 3),  # commands sent before the feedback set
            st.floats(0.0, 0.05),  # time between commands [s]
            st.floats(0.0, 0.4),  # the set's arrival after the newest command [s]
            st.sampled_from([Node.MASS_DRIVE_X, Node.MASS_DRIVE_Y, Node.ARM]),
            st.lists(st.floats(-80.0, 80.0, width=32), min_size=10, max_size=10),
            st.integers(0, 9),  # which command's effort the node reports: 0 the newest
            st.floats(-8.0, 8.0),  # the report's offset from it [N, N m]
        ),
        min_size=1,
        max_size=60,
    )
)
def test_the_foreign_command_verdict_is_the_rules(
    hub_cfg: Config, steps: list[tuple[int, float, float, Node, list[float], int, float]]
) -> None:
    """Efforts near our commands (the newest, an older one, off by up to 8 N): the check
    says foreign exactly when the plain rule over the window's commands does."""
    hub = sensor_hub(hub_cfg, CanProtocol())
    sent: list[tuple[float, list[float]]] = []
    checked: dict[Node, float] = {}
    t = 100.0
    for added, dt, ahead, node, u, back, offset in steps:
        for k in range(added):
            t += dt
            row = [x * (1.0 + 0.3 * k) for x in u]
            hub.drive.foreign.commands.append(t, np.array(row))
            sent.append((t, row))
        now = t + ahead
        key = EFFORT_INDEX[node]
        base = sent[-1 - min(back, len(sent) - 1)][1] if sent else [0.0] * 10
        effort = [base[i] + offset for i in key]
        applied = [0.0] * 9
        for i, e in zip(key, effort, strict=True):
            applied[i - 1] = e
        window = EFFORT_WINDOW_S + max(0.0, now - checked.get(node, now))
        checked[node] = now
        lo, hi, _ = _scan(sent, 256, key, now, window, EFFORT_LAST_COMMANDS)
        foreign = any(
            e < low - tol or e > high + tol
            for e, low, high in zip(effort, lo, hi, strict=True)
            for tol in [EFFORT_TOLERANCE + EFFORT_TOLERANCE_REL * max(abs(low), abs(high))]
        )
        sample = _sample(applied[:2], applied[2:])
        assert hub.drive.foreign.check(node, sample, now) == foreign
