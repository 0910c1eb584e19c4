"""The 3D scene of a recording drawn with matplotlib: the primitives Foxglove's 3D panel shows.

Not a screenshot of Foxglove: the same `hil.operator.scene` geometry (built from the
recording's configuration and states) drawn as wireframe boxes, lines and points, labelled as
such on the figure.
"""

from __future__ import annotations

from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from hil.operator.recording import read_recording
from hil.operator.scene import COLOUR_MEANING, STATE_COLOURS, Box, Line, SceneBuilder, Sphere
from hil.telemetry.errors import TelemetryError

_EDGES = [
    (a, b)
    for a, b in product(range(8), range(8))
    if a < b and bin(a ^ b).count("1") == 1  # corners differing in one coordinate
]


def _box_edges(box: Box) -> list[np.ndarray]:
    half = np.asarray(box.size) / 2.0
    corners = [
        box.centre + box.rotation @ (half * np.array([sx, sy, sz]))
        for sx, sy, sz in product((-1, 1), repeat=3)
    ]
    return [np.array([corners[a], corners[b]]) for a, b in _EDGES]


def _draw(ax: Any, scene: Any, alpha: float = 1.0) -> None:
    for prims in scene.entities.values():
        for prim in prims:
            if isinstance(prim, Box):
                for edge in _box_edges(prim):
                    ax.plot(*edge.T, color=prim.colour[:3], alpha=alpha * prim.colour[3], lw=1.2)
            elif isinstance(prim, Line) and len(prim.points) > 1:
                lw = 3.0 if prim.thickness > 0.05 else 1.0
                ax.plot(*prim.points.T, color=prim.colour[:3], alpha=alpha * prim.colour[3], lw=lw)
            elif isinstance(prim, Sphere):
                ax.scatter(
                    *prim.centre,
                    color=[prim.colour[:3]],
                    s=30 if prim.diameter > 0.07 else 12,
                    alpha=alpha,
                )


def _legend() -> list[Any]:
    """The figure's legend: the platform's colours, then the other parts'."""
    from matplotlib.lines import Line2D

    legend = [
        Line2D([], [], color=STATE_COLOURS.get(key, (0.55, 0.55, 0.6, 1.0))[:3], label=text)
        for key, text in COLOUR_MEANING.items()
    ]
    legend += [
        Line2D([], [], color=(0.8, 0.3, 0.2), label="masses on their rails"),
        Line2D([], [], color=(0.2, 0.45, 0.95), label="balancing point q_m*, plumb line"),
        Line2D([], [], color=(1.0, 0.55, 0.0), label="arm (links, joints)"),
        Line2D([], [], color=(0.6, 0.1, 0.75), label="CoM and its trace"),
    ]
    return legend


def render(path: str | Path, out: str | Path, at: float | None = None) -> float:
    """Draw the scene of a recording's state to a PNG.

    Parameters
    ----------
    path
        An MCAP recording (`hil record`).
    out
        The PNG to write.
    at
        Controller time of the state drawn [s] (default: the last); the CoM trace is the
        one the scene carries then.

    Returns
    -------
    float
        The controller time of the state drawn [s].

    Raises
    ------
    TelemetryError
        No state in the recording.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = read_recording(path)
    states = rec.states
    if not states:
        raise TelemetryError(f"{path}: no state to draw")
    builder = SceneBuilder.from_config(rec.config)
    target = states[-1].t if at is None else at
    scene = None
    for msg in states:
        if msg.t > target + 1e-9:
            break
        scene = builder.build(msg)
    assert scene is not None
    p = builder.geometry.params
    fig = plt.figure(figsize=(11, 6.2))
    views = ((22, -60, "perspective"), (0, -90, "from -y (x-z plane)"))
    for k, (elev, azim, label) in enumerate(views):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        _draw(ax, scene)
        ax.view_init(elev=elev, azim=azim)
        span = 0.9
        z0 = -p.wire_length - 0.6
        ax.set_xlim(-span, span)
        ax.set_ylim(-span, span)
        ax.set_zlim(z0 - span, z0 + span)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        if k == 1:  # seen along y: its ticks would pile up
            ax.set_yticks([])
            ax.set_ylabel("")
        ax.set_title(f"{label}; the wire runs up {p.wire_length:g} m to the pivot", fontsize=9)
    fig.legend(handles=_legend(), loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(
        f"{rec.platform}: the 3D scene of the recording at t = {scene.t:.2f} s "
        f"(state {scene.state})\ndrawn with matplotlib from the scene's own geometry "
        "(hil/operator/scene.py), not a Foxglove screenshot",
        fontsize=10,
    )
    fig.subplots_adjust(left=0.02, right=0.98, top=0.86, bottom=0.12, wspace=0.05)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return float(scene.t)
