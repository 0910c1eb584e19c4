"""The 3D scene of the platform, built from the system description and one telemetry state.

Pure numpy: the forward kinematics of the MJCF that `description.mjcf.build_mjcf` writes,
evaluated here without MuJoCo or pinocchio, so the operator's tools can draw the platform.
The geometry comes from `SystemParams` (the controller's model, as the daemon's ``hil.config``
answer gives it): wire length, platform box, rail heights and travel, mass size, the arm's
link lengths. Frames follow docs/model.md: world z is up, the suspension point is the world
origin, the platform's rotation is ``Rx(alpha) Ry(beta) Rz(gamma)``, its centre
``wire_length`` below the pivot along its own -z axis, and the arm's base z axis points down.

A `Scene` is a list of primitives (boxes, spheres, lines, texts) and frame transforms in the
world frame, with colours; `hil.operator.foxglove_bridge` turns it into Foxglove's
``SceneUpdate`` and ``FrameTransforms``, and `hil.operator.scene_figure` draws the same
primitives with matplotlib.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from description.mjcf import arm_joint_offsets, arm_link_lengths
from description.params import N_ARM, SystemParams
from hil.telemetry.messages import State

Vec = np.ndarray
#: World frame id; every primitive is expressed in it.
WORLD = "world"

#: RGBA colour [0..1] of the platform per lifecycle state; a state not listed is "inactive".
STATE_COLOURS: dict[str, tuple[float, float, float, float]] = {
    "running": (0.20, 0.70, 0.30, 1.0),  # actuating
    "holding": (0.95, 0.65, 0.10, 1.0),  # holding the last good positions
    "fault": (0.85, 0.15, 0.15, 1.0),  # disabled zero commands: the drives brake
    "stopping": (0.85, 0.15, 0.15, 1.0),  # the drives brake, then the daemon exits
}
INACTIVE_COLOUR = (0.55, 0.55, 0.60, 1.0)  # starting, waiting for sensors, unknown
#: What each colour means, for legends and docs (lifecycle states grouped).
COLOUR_MEANING: dict[str, str] = {
    "running": "running (green)",
    "holding": "holding (amber)",
    "fault": "braked: fault or stopping (red)",
    "inactive": "starting or waiting for sensors (grey)",
}

WIRE_COLOUR = (0.30, 0.30, 0.30, 1.0)
RAIL_COLOUR = (0.35, 0.35, 0.40, 1.0)
MASS_COLOUR = (0.80, 0.30, 0.20, 1.0)
BALANCE_COLOUR = (0.20, 0.45, 0.95, 0.45)
ARM_COLOUR = (1.00, 0.55, 0.00, 1.0)
COM_COLOUR = (0.60, 0.10, 0.75, 1.0)
PLUMB_COLOUR = (0.20, 0.45, 0.95, 0.6)

#: CoM trace: a point every this much controller time [s] ...
TRACE_STEP_S = 0.25
#: ... for this long [s].
TRACE_SPAN_S = 20.0


def state_colour(state: str) -> tuple[float, float, float, float]:
    """The platform's colour for a lifecycle state (RGBA in [0, 1])."""
    return STATE_COLOURS.get(state, INACTIVE_COLOUR)


def params_from_config(config: Mapping[str, Any] | None) -> SystemParams:
    """The controller's model from a ``hil.config`` answer's ``config`` (its ``model`` table).

    The ``model.plant`` sub-table (the virtual plant's truth) is left out: the scene shows the
    platform as the controller models it. Without a configuration, the description's defaults.

    Raises
    ------
    DescriptionError
        The ``model`` table is not a valid `SystemParams`.
    """
    model = dict((config or {}).get("model") or {})
    model.pop("plant", None)
    return SystemParams.from_mapping(model, "model") if model else SystemParams()


def _rx(a: float) -> Vec:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> Vec:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> Vec:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quaternion(r: Vec) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix."""
    m = np.asarray(r, dtype=float)
    tr = float(m[0, 0] + m[1, 1] + m[2, 2])
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (float(x / n), float(y / n), float(z / n), float(w / n))


@dataclass(frozen=True)
class Pose:
    """A rigid transform: position [m] and rotation matrix, in the parent (world) frame."""

    position: Vec
    rotation: Vec

    def apply(self, p: Vec | list[float] | tuple[float, ...]) -> Vec:
        """A point of this frame [m] in the parent frame [m]."""
        return np.asarray(self.position + self.rotation @ np.asarray(p, dtype=float))

    def then(self, other: Pose) -> Pose:
        """`other` expressed in this frame, composed: parent <- self <- other."""
        return Pose(self.apply(other.position), self.rotation @ other.rotation)


def _identity() -> Vec:
    return np.eye(3)


@dataclass(frozen=True)
class Kinematics:
    """Frames and points of one configuration q, in the world frame.

    Attributes
    ----------
    platform : Pose
        Platform frame (origin at the suspension point).
    centre : (3,)
        Platform centre [m].
    mass_x, mass_y : (3,)
        Centres of the two moving masses [m].
    arm : list of Pose
        The frames of arm links 1..7 (at their joints).
    joints : (8, 3)
        Joint positions 1..7 and the flange [m].
    com : (3,)
        Centre of mass of everything that hangs on the wires [m].
    """

    platform: Pose
    centre: Vec
    mass_x: Vec
    mass_y: Vec
    arm: list[Pose]
    joints: Vec
    com: Vec


class Geometry:
    """The forward kinematics and shapes of the platform from its description.

    Parameters
    ----------
    params
        The system description (the controller's model).
    """

    def __init__(self, params: SystemParams) -> None:
        self.params = params
        self.offsets = arm_joint_offsets(params)
        self.lengths = arm_link_lengths(params)

    def kinematics(self, q: Vec) -> Kinematics:
        """Frames, points and CoM of the configuration `q` (12,) [rad, m]."""
        p = self.params
        q = np.asarray(q, dtype=float)
        if q.shape != (12,):
            raise ValueError(f"q must have 12 entries, got shape {q.shape}")
        rot = _rx(q[0]) @ _ry(q[1]) @ _rz(q[2])
        plat = Pose(np.zeros(3), rot)
        length = p.wire_length
        centre = plat.apply([0.0, 0.0, -length])
        mass_x = plat.apply([q[3], 0.0, -length + p.rail_height_x])
        mass_y = plat.apply([0.0, q[4], -length + p.rail_height_y])
        frame = plat.then(Pose(np.array([0.0, 0.0, -length - p.arm_mount_depth]), _rx(math.pi)))
        arm: list[Pose] = []
        joints = np.zeros((N_ARM + 1, 3))
        weighted: Vec = p.platform_mass * centre + p.mass_x * mass_x + p.mass_y * mass_y
        for i in range(N_ARM):
            joint_rot = _rz(q[5 + i]) if i % 2 == 0 else _ry(q[5 + i])
            frame = frame.then(Pose(np.array([0.0, 0.0, self.offsets[i]]), joint_rot))
            arm.append(frame)
            joints[i] = frame.position
            weighted = weighted + p.arm_link_masses[i] * frame.apply(
                [0.0, 0.0, self.lengths[i] / 2.0]
            )
        joints[N_ARM] = arm[-1].apply([0.0, 0.0, self.lengths[-1]])
        # the gimbals sit at the pivot (the origin): they add mass, no moment
        com = weighted / p.total_mass
        return Kinematics(plat, centre, mass_x, mass_y, arm, joints, com)


@dataclass(frozen=True)
class Box:
    """A box: centre [m], rotation, full extents [m], RGBA colour."""

    id: str
    centre: Vec
    rotation: Vec
    size: tuple[float, float, float]
    colour: tuple[float, float, float, float]


@dataclass(frozen=True)
class Sphere:
    """A sphere: centre [m], diameter [m], RGBA colour."""

    id: str
    centre: Vec
    diameter: float
    colour: tuple[float, float, float, float]


@dataclass(frozen=True)
class Line:
    """A polyline through `points` (n, 3) [m], `thickness` [m], RGBA colour."""

    id: str
    points: Vec
    thickness: float
    colour: tuple[float, float, float, float]


@dataclass(frozen=True)
class Text:
    """A label at `position` [m]."""

    id: str
    position: Vec
    text: str
    colour: tuple[float, float, float, float]


@dataclass(frozen=True)
class Transform:
    """A frame transform: parent -> child (translation [m], rotation matrix)."""

    parent: str
    child: str
    translation: Vec
    rotation: Vec


@dataclass
class Scene:
    """One frame of the 3D scene: the primitives of each entity and the frame transforms.

    Attributes
    ----------
    t
        Controller time of the state [s].
    wall_time
        The daemon's UNIX time of the state [s].
    state
        Lifecycle state the colours show.
    entities
        Entity id -> its primitives (all in the world frame).
    transforms
        The frames of the platform, the masses and the arm links.
    com
        The CoM drawn [m] (x_c, y_c from the state, z from the kinematics).
    """

    t: float
    wall_time: float
    state: str
    entities: dict[str, list[Box | Sphere | Line | Text]] = field(default_factory=dict)
    transforms: list[Transform] = field(default_factory=list)
    com: Vec = field(default_factory=lambda: np.zeros(3))


class SceneBuilder:
    """Builds a `Scene` per state and keeps the CoM trace between them.

    Parameters
    ----------
    params
        The system description (the controller's model).
    trace_step_s, trace_span_s
        One trace point per `trace_step_s` of controller time, over the last `trace_span_s` [s].
    """

    def __init__(
        self,
        params: SystemParams,
        trace_step_s: float = TRACE_STEP_S,
        trace_span_s: float = TRACE_SPAN_S,
    ) -> None:
        self.geometry = Geometry(params)
        self.trace_step_s = trace_step_s
        self.trace: deque[tuple[float, Vec]] = deque(
            maxlen=max(2, int(trace_span_s / trace_step_s))
        )

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | None) -> SceneBuilder:
        """A builder for the model of a ``hil.config`` answer's ``config`` (see
        `params_from_config`)."""
        return cls(params_from_config(config))

    def reset(self) -> None:
        """Forget the CoM trace (a new run, or controller time went back)."""
        self.trace.clear()

    def build(self, msg: State, lifecycle_state: str | None = None) -> Scene:
        """The scene of one state.

        Parameters
        ----------
        msg
            The ``hil.state`` message.
        lifecycle_state
            The state to colour by (default: the state message's own).
        """
        p = self.geometry.params
        kin = self.geometry.kinematics(np.asarray(msg.q, dtype=float))
        state = lifecycle_state or msg.state
        colour = state_colour(state)
        com = np.array([float(msg.xc[0]), float(msg.xc[1]), float(kin.com[2])])
        if self.trace and msg.t < self.trace[-1][0]:
            self.reset()
        if not self.trace or msg.t - self.trace[-1][0] >= self.trace_step_s - 1e-9:
            self.trace.append((float(msg.t), com))
        label = f"{state} t={msg.t:.2f} s" + (
            f" faults: {', '.join(msg.faults)}" if msg.faults else ""
        )
        entities: dict[str, list[Box | Sphere | Line | Text]] = {
            **self._structure(kin, colour),
            "balance": self._balance(kin, msg),
            "arm": [
                Line("arm", kin.joints, 2 * p.arm_link_radius, ARM_COLOUR),
                *(
                    Sphere(f"joint{i + 1}", kin.joints[i], 2.4 * p.arm_link_radius, ARM_COLOUR)
                    for i in range(N_ARM)
                ),
            ],
            "com": [Sphere("com", com, 0.08, COM_COLOUR)],
            "com_trace": [
                Line("com_trace", np.array([c for _, c in self.trace]), 0.01, COM_COLOUR)
            ],
            "label": [Text("label", np.array([0.0, 0.0, 0.6]), label, colour)],
        }
        transforms = self._transforms(kin, msg)
        return Scene(float(msg.t), float(msg.wall_time), state, entities, transforms, com)

    def _structure(
        self, kin: Kinematics, colour: tuple[float, float, float, float]
    ) -> dict[str, list[Box | Sphere | Line | Text]]:
        """The wire, the platform (in `colour`), its rails and the masses."""
        p = self.geometry.params
        rot, plat = kin.platform.rotation, kin.platform
        length = p.wire_length
        px, py, pz = p.platform_size
        travel = p.rail_travel
        rail = 0.02
        s = p.mass_size
        return {
            "wire": [
                Line(
                    "wire",
                    np.array([[0.0, 0.0, 0.0], plat.apply([0, 0, -length + pz / 2])]),
                    0.01,
                    WIRE_COLOUR,
                )
            ],
            "platform": [Box("platform", kin.centre, rot, (px, py, pz), colour)],
            "rails": [
                Box(
                    "rail_x",
                    plat.apply([0, 0, -length + p.rail_height_x - s / 2 - rail / 2]),
                    rot,
                    (2 * travel, rail, rail),
                    RAIL_COLOUR,
                ),
                Box(
                    "rail_y",
                    plat.apply([0, 0, -length + p.rail_height_y - s / 2 - rail / 2]),
                    rot,
                    (rail, 2 * travel, rail),
                    RAIL_COLOUR,
                ),
            ],
            "masses": [
                Box("mass_x", kin.mass_x, rot, (s, s, s), MASS_COLOUR),
                Box("mass_y", kin.mass_y, rot, (s, s, s), MASS_COLOUR),
            ],
        }

    def _balance(self, kin: Kinematics, msg: State) -> list[Box | Sphere | Line | Text]:
        """The balancing point the masses are driven to, and the plumb line."""
        p = self.geometry.params
        rot, plat = kin.platform.rotation, kin.platform
        length = p.wire_length
        s = p.mass_size
        # the law's estimate when it has one (the true point), else the model's
        point = msg.law_balancing_point
        qm_star = [float(v) for v in (point if isinstance(point, list) else msg.qm_star)]
        return [
            Box(
                "balance_x",
                plat.apply([qm_star[0], 0, -length + p.rail_height_x]),
                rot,
                (s * 1.1, s * 1.1, s * 1.1),
                BALANCE_COLOUR,
            ),
            Box(
                "balance_y",
                plat.apply([0, qm_star[1], -length + p.rail_height_y]),
                rot,
                (s * 1.1, s * 1.1, s * 1.1),
                BALANCE_COLOUR,
            ),
            # the plumb line: where the CoM lies when the platform is balanced
            Line(
                "plumb",
                np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -length - 1.5]]),
                0.005,
                PLUMB_COLOUR,
            ),
        ]

    def _transforms(self, kin: Kinematics, msg: State) -> list[Transform]:
        """The frames of the platform, the masses and the arm links, each in its parent's."""
        p = self.geometry.params
        length = p.wire_length
        transforms = [
            Transform(WORLD, "platform", np.zeros(3), kin.platform.rotation),
            Transform(
                "platform",
                "mass_x",
                np.array([msg.q[3], 0.0, -length + p.rail_height_x]),
                _identity(),
            ),
            Transform(
                "platform",
                "mass_y",
                np.array([0.0, msg.q[4], -length + p.rail_height_y]),
                _identity(),
            ),
        ]
        parent = Pose(np.zeros(3), np.eye(3))
        parent_id = WORLD
        for i, frame in enumerate(kin.arm):
            local_rot = parent.rotation.T @ frame.rotation
            local_pos = parent.rotation.T @ (frame.position - parent.position)
            transforms.append(Transform(parent_id, f"arm_link{i + 1}", local_pos, local_rot))
            parent, parent_id = frame, f"arm_link{i + 1}"
        return transforms
