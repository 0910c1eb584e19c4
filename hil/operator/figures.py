"""The paper-style figure of a run: rows x_c, q_m, q_p, q_r over time (PNG).

matplotlib is imported when a figure is drawn, not with this module (it is most of the start-up
of ``hil simulate``), and only its object-oriented part with the Agg canvas: no pyplot, no
global backend switch, one figure drawn once (fixed margins instead of a tight-layout pass).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from description.state_log import RunTargets, StateLog

#: Figure size [in] and resolution [dots per inch] of the PNG.
FIGSIZE = (8.0, 9.0)
DPI = 110

#: How each kind of mark is drawn: colour, line style.
MARK_STYLE = {
    "command": ("C0", ":"),
    "fault": ("C3", "-"),
    "stop": ("k", "-."),
    "mode": ("C2", "--"),
}


class TargetsAt(Protocol):
    """What the figure reads of a recorded state (`hil.telemetry.messages.State`)."""

    @property
    def t(self) -> float: ...
    @property
    def gamma_des(self) -> float: ...
    @property
    def qr_des(self) -> Sequence[float]: ...
    @property
    def qm_star(self) -> Sequence[float]: ...


class Event(Protocol):
    """What the figure reads of a recorded event (`hil.telemetry.messages.Lifecycle`)."""

    @property
    def t(self) -> float: ...
    @property
    def state(self) -> str: ...
    @property
    def previous(self) -> str: ...
    @property
    def faults(self) -> Sequence[str]: ...
    @property
    def kind(self) -> str: ...
    @property
    def op(self) -> str: ...
    @property
    def accepted(self) -> bool: ...


@dataclass(frozen=True)
class TargetHistory:
    """The targets as they were at each recorded state.

    Attributes
    ----------
    t : (n,)
        Controller time of each state [s].
    gamma_des : (n,)
        Yaw target [rad].
    qr_des : (n, 7)
        Arm joint targets [rad].
    qm_star : (n, 2)
        The model's balancing mass position [m].
    """

    t: NDArray[np.float64]
    gamma_des: NDArray[np.float64]
    qr_des: NDArray[np.float64]
    qm_star: NDArray[np.float64]

    @classmethod
    def of(cls, states: Sequence[TargetsAt]) -> TargetHistory:
        """From recorded ``hil.state`` messages (in time order)."""
        n = len(states)
        return cls(
            t=np.array([s.t for s in states], dtype=float),
            gamma_des=np.array([s.gamma_des for s in states], dtype=float),
            qr_des=np.array([s.qr_des for s in states], dtype=float).reshape(n, 7),
            qm_star=np.array([s.qm_star for s in states], dtype=float).reshape(n, 2),
        )


@dataclass(frozen=True)
class EventMark:
    """A vertical mark on every row: an operator command, a fault, a stop, or a law's mode.

    Attributes
    ----------
    t
        Controller time [s].
    kind
        ``command``, ``fault``, ``stop`` or ``mode`` (`MARK_STYLE`).
    label
        What it was (the command's op, the fault names, the mode that began or ended).
    """

    t: float
    kind: str
    label: str


class ModeAt(Protocol):
    """What `mode_marks` reads of a recorded state (`hil.telemetry.messages.State`)."""

    @property
    def t(self) -> float: ...
    @property
    def law_arm_swing(self) -> object: ...


def mode_marks(states: Sequence[ModeAt]) -> list[EventMark]:
    """A mark where the robust law's arm-assisted swing damping began and where it ended, from
    recorded ``hil.state`` messages in time order (none under a law without it)."""
    out: list[EventMark] = []
    on = False
    for st in states:
        now = st.law_arm_swing is True
        if now != on:
            out.append(EventMark(st.t, "mode", "arm swing on" if now else "arm swing off"))
            on = now
    return out


def event_marks(events: Sequence[Event]) -> list[EventMark]:
    """The marks of recorded ``hil.lifecycle`` events: every operator command (and target
    change), every entry into a fault or a hold (labelled with its faults; an operator stop
    and the daemon stopping are stops)."""
    out: list[EventMark] = []
    for ev in events:
        if ev.kind in ("command", "targets"):
            label = ev.op + ("" if ev.accepted else " (refused)")
            out.append(EventMark(ev.t, "command", label))
        elif ev.state == "stopping" and ev.previous != "stopping":
            out.append(EventMark(ev.t, "stop", "daemon stopping"))
        elif ev.state in ("fault", "holding") and ev.previous not in ("fault", "holding"):
            faults = ", ".join(ev.faults) or ev.state
            kind = "stop" if "operator_stop" in ev.faults else "fault"
            out.append(EventMark(ev.t, kind, faults))
    return out


def plot_run(
    log: StateLog,
    path: str | Path,
    title: str,
    targets: RunTargets | None = None,
    history: TargetHistory | None = None,
    marks: Sequence[EventMark] = (),
) -> Path:
    """Write the four-row figure of `log` to `path` and return the path (`draw_run`)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGSIZE)
    FigureCanvasAgg(fig)
    draw_run(fig, log, title, targets, history, marks)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    return out


def draw_run(
    fig: Any,
    log: StateLog,
    title: str,
    targets: RunTargets | None = None,
    history: TargetHistory | None = None,
    marks: Sequence[EventMark] = (),
) -> list[Any]:
    """Draw the four rows into matplotlib figure `fig`; returns the axes.

    The dashed targets are `history` as it changed over time (steps) when given, else the
    constant `targets`; `marks` are vertical lines on every row, labelled on the top one.
    """
    t = log.t
    axes = fig.subplots(4, 1, sharex=True)
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.06, top=0.96, hspace=0.12)
    ax = axes[0]
    ax.plot(t, log["xc"], label="$x_c$")
    ax.plot(t, log["yc"], label="$y_c$")
    ax.axhline(0.0, color="k", lw=0.6, ls="--")
    ax.set_ylabel("$x_c$ [m]")
    ax = axes[1]
    for name, label, color in (("qm_x", "$m_x$", "C0"), ("qm_y", "$m_y$", "C1")):
        ax.plot(t, log[name], label=label, color=color)
    h = history if history is not None and history.t.size else None
    if h is not None:
        for k, color in enumerate(("C0", "C1")):
            ax.step(h.t, h.qm_star[:, k], where="post", color=color, lw=0.8, ls="--")
    elif targets is not None:
        for value, color in zip(targets.qm_star, ("C0", "C1"), strict=True):
            ax.axhline(value, color=color, lw=0.8, ls="--")
    ax.set_ylabel("$q_m$ [m]")
    ax = axes[2]
    for name, label in (("alpha", r"$\alpha$"), ("beta", r"$\beta$"), ("gamma", r"$\gamma$")):
        ax.plot(t, log[name], label=label)
    if h is not None:
        ax.step(h.t, h.gamma_des, where="post", color="k", lw=0.6, ls="--")
    else:
        ax.axhline(0.0 if targets is None else targets.gamma_des, color="k", lw=0.6, ls="--")
    ax.set_ylabel("$q_p$ [rad]")
    ax = axes[3]
    for i in range(1, 8):
        ax.plot(t, log[f"q{i}"], label=f"$q_{i}$", color=f"C{i - 1}")
        if h is not None:
            ax.step(h.t, h.qr_des[:, i - 1], where="post", color=f"C{i - 1}", lw=0.6, ls="--")
        elif targets is not None:
            ax.axhline(targets.qr_des[i - 1], color=f"C{i - 1}", lw=0.6, ls="--")
    ax.set_ylabel("$q_r$ [rad]")
    ax.set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, lw=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=7 if ax is axes[3] else 3)
    for m in marks:
        color, style = MARK_STYLE[m.kind]
        for ax in axes:
            ax.axvline(m.t, color=color, ls=style, lw=0.9, gid=f"mark:{m.kind}")
        axes[0].annotate(
            m.label,
            (m.t, 1.0),
            xycoords=("data", "axes fraction"),
            rotation=90,
            va="top",
            ha="right",
            fontsize=6,
            color=color,
        )
    axes[0].set_title(title)
    return list(axes)
