"""``hil plot`` of a recording: the targets as they changed, and marks for commands, faults and
stops (from the recorded ``hil.state`` and ``hil.lifecycle`` messages)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from description.state_log import LOG_COLUMNS, StateLog
from hil.operator.figures import EventMark, TargetHistory, draw_run, event_marks, plot_run
from hil.telemetry.messages import SCHEMA_VERSION, Lifecycle, State

QR0 = [np.pi / 4, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0]
QR1 = [0.3, 1.2, 0.0, 0.5, 0.0, 0.0, 0.0]


def _state(t: float, qr: list[float], gamma: float, qm: list[float]) -> State:
    return State(
        version=SCHEMA_VERSION,
        platform="p1",
        seq=int(t),
        wall_time=t,
        t=t,
        cycle=int(t * 200),
        state="running",
        law="robust",
        q=[0.0] * 12,
        qdot=[0.0] * 12,
        xc=[0.0, 0.0],
        xc_dot=[0.0, 0.0],
        phi=[0.0, 0.0],
        phi_dot=[0.0, 0.0],
        gamma_des=gamma,
        qr_des=qr,
        qm_star=qm,
        y_ddot_ref=[0.0] * 10,
        u=[0.0] * 10,
        faults=[],
    )


def _event(t: float, state: str, previous: str, faults: list[str], **kw: object) -> Lifecycle:
    return Lifecycle(
        version=SCHEMA_VERSION,
        platform="p1",
        seq=0,
        wall_time=t,
        t=t,
        state=state,
        previous=previous,
        faults=faults,
        reason="",
        **kw,  # type: ignore[arg-type]
    )


def _states() -> list[State]:
    # arm target from QR0 to QR1 at 60 s, yaw to 0.5 rad at 180 s, then held to 240 s
    out = []
    for t in np.arange(0.0, 240.0, 1.0):
        qr = QR0 if t < 60 else QR1
        gamma = 0.0 if t < 180 else 0.5
        qm = [-0.427, 0.427] if t < 60 else [-0.40, 0.45]
        out.append(_state(float(t), qr, gamma, qm))
    return out


def _log(states: list[State]) -> StateLog:
    cols = {name: np.zeros(len(states)) for name in LOG_COLUMNS}
    cols["t"] = np.array([s.t for s in states])
    return StateLog(cols)


def test_the_target_history_is_what_each_state_said() -> None:
    h = TargetHistory.of(_states())
    assert h.t.shape == (240,) and h.qr_des.shape == (240, 7) and h.qm_star.shape == (240, 2)
    assert h.qr_des[59, 0] == np.pi / 4 and h.qr_des[60, 0] == 0.3
    assert h.gamma_des[179] == 0.0 and h.gamma_des[180] == 0.5
    assert h.qm_star[120].tolist() == [-0.40, 0.45]


def test_events_become_command_fault_and_stop_marks() -> None:
    events = [
        _event(60.0, "running", "running", [], kind="targets", op="set_targets"),
        _event(90.0, "fault", "running", ["imu_stale"]),
        _event(90.2, "fault", "fault", ["feedback_stale", "imu_stale"]),  # the same episode
        _event(91.0, "running", "fault", []),
        _event(120.0, "running", "running", [], kind="command", op="stop"),
        _event(120.01, "fault", "running", ["operator_stop"]),
        _event(150.0, "running", "running", [], kind="command", op="resume"),
        _event(151.0, "running", "running", [], kind="command", op="resume", accepted=False),
        _event(239.0, "stopping", "running", []),
    ]
    marks = event_marks(events)
    assert marks == [
        EventMark(60.0, "command", "set_targets"),
        EventMark(90.0, "fault", "imu_stale"),
        EventMark(120.0, "command", "stop"),
        EventMark(120.01, "stop", "operator_stop"),
        EventMark(150.0, "command", "resume"),
        EventMark(151.0, "command", "resume (refused)"),
        EventMark(239.0, "stop", "daemon stopping"),
    ]
    # a recording older than the event kinds: every event is a transition
    assert event_marks([_event(5.0, "fault", "running", ["estop"])]) == [
        EventMark(5.0, "fault", "estop")
    ]


def test_the_figure_draws_the_targets_as_they_changed_and_the_marks(tmp_path: Path) -> None:
    states = _states()
    marks = [EventMark(60.0, "command", "set_targets"), EventMark(120.0, "stop", "operator_stop")]
    fig = Figure()
    FigureCanvasAgg(fig)
    axes = draw_run(fig, _log(states), "t", None, TargetHistory.of(states), marks)
    dashed = [ln for ln in axes[3].get_lines() if ln.get_linestyle() == "--"]
    assert len(dashed) == 7
    x, y = dashed[0].get_data()
    y = np.asarray(y)
    # joint 1's target: pi/4 until 60 s, then 0.3 to the end (a pose held from 60 s is on it)
    assert y[np.asarray(x) < 60].max() == np.pi / 4 and y[-1] == 0.3
    yaw = next(ln for ln in axes[2].get_lines() if ln.get_linestyle() == "--")
    assert np.asarray(yaw.get_ydata())[-1] == 0.5 and np.asarray(yaw.get_ydata())[0] == 0.0
    for ax in axes:
        gids = [ln.get_gid() for ln in ax.get_lines() if (ln.get_gid() or "").startswith("mark")]
        assert gids == ["mark:command", "mark:stop"]
    assert [a.get_text() for a in axes[0].texts] == ["set_targets", "operator_stop"]
    out = plot_run(_log(states), tmp_path / "p.png", "t", None, TargetHistory.of(states), marks)
    assert out.stat().st_size > 10_000
