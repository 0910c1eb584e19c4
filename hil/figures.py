"""The paper-style figure of a run: rows x_c, q_m, q_p, q_r over time (PNG).

matplotlib is imported when a figure is drawn, not with this module (it is most of the start-up
of ``hil simulate``), and only its object-oriented part with the Agg canvas: no pyplot, no
global backend switch, one figure drawn once (fixed margins instead of a tight-layout pass).
"""

from __future__ import annotations

from pathlib import Path

from hil.analysis import RunTargets
from sim_bridge.truth_log import StateLog

#: Figure size [in] and resolution [dots per inch] of the PNG.
FIGSIZE = (8.0, 9.0)
DPI = 110


def plot_run(
    log: StateLog, path: str | Path, title: str, targets: RunTargets | None = None
) -> Path:
    """Write the four-row figure of `log` to `path` and return the path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    t = log.t
    fig = Figure(figsize=FIGSIZE)
    FigureCanvasAgg(fig)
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
    if targets is not None:
        for value, color in zip(targets.qm_star, ("C0", "C1"), strict=True):
            ax.axhline(value, color=color, lw=0.8, ls="--")
    ax.set_ylabel("$q_m$ [m]")
    ax = axes[2]
    for name, label in (("alpha", r"$\alpha$"), ("beta", r"$\beta$"), ("gamma", r"$\gamma$")):
        ax.plot(t, log[name], label=label)
    ax.axhline(0.0 if targets is None else targets.gamma_des, color="k", lw=0.6, ls="--")
    ax.set_ylabel("$q_p$ [rad]")
    ax = axes[3]
    for i in range(1, 8):
        ax.plot(t, log[f"q{i}"], label=f"$q_{i}$", color=f"C{i - 1}")
        if targets is not None:
            ax.axhline(targets.qr_des[i - 1], color=f"C{i - 1}", lw=0.6, ls="--")
    ax.set_ylabel("$q_r$ [rad]")
    ax.set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, lw=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=7 if ax is axes[3] else 3)
    axes[0].set_title(title)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    return out
