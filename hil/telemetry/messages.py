"""The telemetry messages: one `msgspec.Struct` per payload kind, the single definition.

Every payload is a MessagePack map with string keys. Its first two entries name it: ``schema``
(the struct's tag, for instance ``"hil.state"``) and ``version`` (`SCHEMA_VERSION`). The zenoh
sample carries the same information in its encoding, ``application/msgpack;hil.state/1``.

Each field's ``Meta(description=...)`` ends with its unit in brackets (``[s]``, ``[rad, m]``);
a field without one is dimensionless. The codec (`hil.telemetry.schema`), the JSON Schemas of
the MCAP recordings and the tables of ``docs/telemetry.md`` (`hil.telemetry.schema_doc`) are all
generated from these classes: adding a field is one edit here, then
``python -m hil.telemetry.schema_doc --update docs/telemetry.md``.

Versioning rule
---------------
`SCHEMA_VERSION` is one integer for the whole set of messages. Adding an *optional* field keeps
the version; decoders ignore fields they do not know. Removing or renaming a field, changing its
type, length, unit or meaning, or making an optional field required, increments the version.
A decoder refuses a payload whose version differs from its own.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar

import msgspec
from msgspec import UNSET, Meta, UnsetType

SCHEMA_VERSION = 1
#: The zenoh encoding (MIME type) of every payload; the schema name/version is its suffix.
MEDIA_TYPE = "application/msgpack"

STATE = "hil.state"
TIMING = "hil.timing"
LIFECYCLE = "hil.lifecycle"
STATUS = "hil.status"
CONFIG = "hil.config"
SIGNED = "hil.signed"
COMMAND = "hil.command"
COMMAND_REPLY = "hil.command_reply"

_Q_ORDER = "[alpha, beta, gamma, qm_x, qm_y, q1..q7]"
_Y_ORDER = "[gamma, qm_x, qm_y, q1..q7]"
_PHASE = (
    "Motion phase of the {what} target: moving, arrived (within 5 mrad), settled (arrived "
    "and the platform settled); empty when unknown."
)
_PROGRESS = (
    "Share of the {what} move's shaped reference done, 0..1 (1 once arrived; NaN when the "
    "law shapes no move)."
)
_TIME_LEFT = (
    "Time until the {what} move's shaped reference reaches the target (0 once arrived; NaN "
    "when the law shapes no move). [s]"
)

_IDENT = "Identifier's estimate: {what}."
_SIGMA = "Identifier: the 1-sigma of `{what}`."
_MODEL = "The model's {what}, beside the identifier's estimate."


#: Arrays of a fixed length; a field adds its description with a second ``Meta``.
Vec2 = Annotated[list[float], Meta(min_length=2, max_length=2)]
Vec7 = Annotated[list[float], Meta(min_length=7, max_length=7)]
Vec10 = Annotated[list[float], Meta(min_length=10, max_length=10)]
Vec12 = Annotated[list[float], Meta(min_length=12, max_length=12)]
#: A non-negative integer (counters).
Count = Annotated[int, Meta(ge=0)]


# Annotated aliases reused by several messages (one wording per meaning)
Seq = Annotated[
    Count,
    Meta(
        description="Per-topic message counter of the publisher, from 0; a gap means messages "
        "were lost on the way (decimation does not make gaps)."
    ),
]
WallTime = Annotated[
    float,
    Meta(
        description="UNIX time when the daemon produced the data (the cycle was handed over, "
        "the event happened, the status was built). [s]"
    ),
]
Platform = Annotated[str, Meta(description="Platform id (`telemetry.platform_id`).")]
Faults = Annotated[list[str], Meta(description="Active fault names (empty when healthy).")]
LatestT = Annotated[
    float, Meta(description="Controller time of the latest cycle (NaN before the first). [s]")
]
LatestCycle = Annotated[int, Meta(ge=-1, description="Latest cycle counter (-1 before the first).")]
Drops = Annotated[
    Count,
    Meta(
        description="Cycles the telemetry queue dropped (oldest first) because the publisher "
        "thread fell behind (cumulative)."
    ),
]
EventDrops = Annotated[Count, Meta(description="Lifecycle events the queue dropped (cumulative).")]
Version = Annotated[int, Meta(description="Schema version (`SCHEMA_VERSION`).")]


class Message(msgspec.Struct, tag_field="schema", kw_only=True, frozen=True):
    """Base of every payload: the ``schema`` tag (the schema name) and ``version``.

    Class attributes
    ----------------
    KEY
        Key expression under ``hil/<platform_id>/`` where it is published or answered (None
        for the inner parts of the command channel).
    WHEN
        When it is sent.
    """

    KEY: ClassVar[str | None] = None
    WHEN: ClassVar[str] = ""

    version: Version

    @classmethod
    def schema_name(cls) -> str:
        """The schema name (the ``schema`` entry), e.g. ``hil.state``."""
        return str(cls.__struct_config__.tag)

    @property
    def schema(self) -> str:
        """The schema name of this payload."""
        return str(self.__struct_config__.tag)

    @classmethod
    def zenoh_encoding(cls) -> str:
        """The zenoh encoding string, e.g. ``application/msgpack;hil.state/1``."""
        return f"{MEDIA_TYPE};{cls.schema_name()}/{SCHEMA_VERSION}"


class Published(Message, kw_only=True, frozen=True):
    """Base of the messages a daemon publishes or answers: platform, seq, wall time."""

    platform: Platform
    seq: Seq
    wall_time: WallTime


class State(Published, tag=STATE, kw_only=True, frozen=True, omit_defaults=True):
    """The measured state, the targets, the reference accelerations and the commands of one
    control cycle, with the motion phases and the law's estimates. Optional fields holding
    their defaults are left out of the payload."""

    KEY = "state"
    WHEN = "every control cycle, decimated to `state_rate_hz` (controller time)"

    t: Annotated[
        float,
        Meta(
            description="Controller time: seconds since the loop started (real time), or the "
            "plant's simulated time in lockstep. [s]"
        ),
    ]
    cycle: Annotated[int, Meta(ge=0, description="Loop iteration counter.")]
    state: Annotated[
        str,
        Meta(
            description="Lifecycle state: starting, waiting_for_sensors, running, holding, "
            "fault, stopping."
        ),
    ]
    law: Annotated[
        str, Meta(description="Active mass law (pfl, com-only, pfl-pd, proposed, robust).")
    ]
    q: Annotated[
        Vec12,
        Meta(
            description=f"Measured generalized coordinates {_Q_ORDER}: platform roll/pitch/yaw "
            "[rad], mass positions [m], arm joints [rad]. [rad, m]"
        ),
    ]
    qdot: Annotated[Vec12, Meta(description=f"Their rates, same order {_Q_ORDER}. [rad/s, m/s]")]
    xc: Annotated[
        Vec2,
        Meta(
            description="World x-y centre of mass relative to the suspension point [x_c, y_c]. [m]"
        ),
    ]
    xc_dot: Annotated[Vec2, Meta(description="Its rate. [m/s]")]
    phi: Annotated[Vec2, Meta(description="Platform tilt [alpha, beta] (q[0:2]). [rad]")]
    phi_dot: Annotated[Vec2, Meta(description="Its rate (qdot[0:2]). [rad/s]")]
    gamma_des: Annotated[float, Meta(description="Yaw target. [rad]")]
    qr_des: Annotated[Vec7, Meta(description="Arm joint targets [q1..q7]. [rad]")]
    qm_star: Annotated[
        Vec2,
        Meta(
            description="The model's balancing mass position q_m* [qm_x, qm_y] for the "
            "targets (the law's own estimate is `law_balancing_point`). [m]"
        ),
    ]
    y_ddot_ref: Annotated[
        Vec10,
        Meta(
            description=f"Reference accelerations of the actuated coordinates {_Y_ORDER}. "
            "[rad/s^2, m/s^2]"
        ),
    ]
    u: Annotated[
        Vec10,
        Meta(
            description="Command sent [tau_yaw N m, f_mx N, f_my N, tau_1..7 N m]; zeros when "
            "not actuating. [N m, N]"
        ),
    ]
    faults: Faults
    # What an operator decides on (docs/telemetry.md, "Motion phases and safe to manipulate").
    # Optional: absent from recordings made before they existed and from a loop that does not
    # work them out; a daemon that does always sends them.
    yaw_phase: Annotated[str | UnsetType, Meta(description=_PHASE.format(what="yaw"))] = UNSET
    yaw_progress: Annotated[float | UnsetType, Meta(description=_PROGRESS.format(what="yaw"))] = (
        UNSET
    )
    yaw_time_left: Annotated[float | UnsetType, Meta(description=_TIME_LEFT.format(what="yaw"))] = (
        UNSET
    )
    arm_phase: Annotated[
        str | UnsetType, Meta(description=_PHASE.format(what="arm (every joint)"))
    ] = UNSET
    arm_progress: Annotated[float | UnsetType, Meta(description=_PROGRESS.format(what="arm"))] = (
        UNSET
    )
    arm_time_left: Annotated[float | UnsetType, Meta(description=_TIME_LEFT.format(what="arm"))] = (
        UNSET
    )
    safe_to_manipulate: Annotated[
        bool | UnsetType,
        Meta(
            description="Running, no fault, yaw and arm settled (docs/telemetry.md, "
            '"Motion phases and safe to manipulate").'
        ),
    ] = UNSET
    # The law's own estimates, beside the model's figures above (absent for a law that has
    # none: only the robust law estimates).
    law_balance_offset: Annotated[
        Vec2 | UnsetType,
        Meta(
            description="Law's estimate: the balance offset b, the model's CoM error in the "
            "yaw frame. [m]"
        ),
    ] = UNSET
    law_balancing_point: Annotated[
        Vec2 | UnsetType,
        Meta(
            description="Law's estimate: the true balancing point q_m* + G b [qm_x, qm_y] the "
            "masses are driven to (the model's is `qm_star`). [m]"
        ),
    ] = UNSET
    law_swing_amplitude: Annotated[
        float | UnsetType,
        Meta(description="Law's estimate: the CoM swing amplitude in the plane. [m]"),
    ] = UNSET
    law_swing_floor: Annotated[
        float | UnsetType,
        Meta(description="Law's estimate: that amplitude's own noise, 1 sigma. [m]"),
    ] = UNSET
    law_damping: Annotated[
        bool | UnsetType,
        Meta(description="Law's switch: the coupling term acts (the swing is above the deadband)."),
    ] = UNSET
    law_swing_mode: Annotated[
        bool | UnsetType,
        Meta(description="Law's switch: the masses run the swing mode (large swings)."),
    ] = UNSET
    law_arm_swing: Annotated[
        bool | UnsetType,
        Meta(description="Law's switch: the arm-assisted swing damping runs (large swings)."),
    ] = UNSET
    law_arm_swing_share: Annotated[
        float | UnsetType,
        Meta(
            description="Its blend with the arm's own references, 0..1: 0 the arm on its "
            "targets, 1 the mode alone."
        ),
    ] = UNSET
    law_arm_swing_allowed: Annotated[
        bool | UnsetType,
        Meta(description="The config and the operator allow the arm-assisted swing damping."),
    ] = UNSET
    law_carried_mass: Annotated[
        float | UnsetType,
        Meta(
            description="Law's estimate: the weight the arm carries beyond the model, as a "
            "mass at the flange (its disturbance observer; 0 while it is off). [kg]"
        ),
    ] = UNSET
    law_schedule_wire: Annotated[
        list[float] | UnsetType,
        Meta(
            description="Law's gain schedule: the wire interval (lower, upper, fractions of the "
            "model's wire) the flown gains are proven stable on; the box's own while no entry "
            "flies; absent without a schedule."
        ),
    ] = UNSET
    # The online identifier's estimates (docs/telemetry.md, "Identified parameters"), each
    # with its 1-sigma and the model's figure; absent while it has none or when it is off.
    ident_wire_length: Annotated[
        float | UnsetType, Meta(description=_IDENT.format(what="the wire length") + " [m]")
    ] = UNSET
    ident_wire_length_sigma: Annotated[
        float | UnsetType, Meta(description=_SIGMA.format(what="ident_wire_length") + " [m]")
    ] = UNSET
    model_wire_length: Annotated[
        float | UnsetType, Meta(description=_MODEL.format(what="wire length") + " [m]")
    ] = UNSET
    ident_com_depth: Annotated[
        Vec2 | UnsetType,
        Meta(
            description=_IDENT.format(
                what="the CoM depth below the pivot L_c seen by each world axis [x, y]"
            )
            + " [m]"
        ),
    ] = UNSET
    ident_com_depth_sigma: Annotated[
        Vec2 | UnsetType, Meta(description=_SIGMA.format(what="ident_com_depth") + " [m]")
    ] = UNSET
    model_com_depth: Annotated[
        Vec2 | UnsetType,
        Meta(description=_MODEL.format(what="CoM depth L_c at the targets' pose") + " [m]"),
    ] = UNSET
    ident_mass_share: Annotated[
        Vec2 | UnsetType,
        Meta(
            description=_IDENT.format(what="the masses' share of the CoM S = dx_c/dq_m [x, y]")
            + " [m/m]"
        ),
    ] = UNSET
    ident_mass_share_sigma: Annotated[
        Vec2 | UnsetType, Meta(description=_SIGMA.format(what="ident_mass_share") + " [m/m]")
    ] = UNSET
    model_mass_share: Annotated[
        Vec2 | UnsetType, Meta(description=_MODEL.format(what="mass share S") + " [m/m]")
    ] = UNSET
    ident_masses: Annotated[
        Vec2 | UnsetType,
        Meta(
            description=_IDENT.format(
                what="the masses [mass_x, mass_y] that give that share, "
                "the rest of the mass as modelled"
            )
            + " [kg]"
        ),
    ] = UNSET
    ident_masses_sigma: Annotated[
        Vec2 | UnsetType, Meta(description=_SIGMA.format(what="ident_masses") + " [kg]")
    ] = UNSET
    model_masses: Annotated[
        Vec2 | UnsetType, Meta(description=_MODEL.format(what="masses") + " [kg]")
    ] = UNSET
    ident_offset: Annotated[
        Vec2 | UnsetType,
        Meta(
            description=_IDENT.format(
                what="the CoM offset c to add to the model's CoM [x, y] (the model's figure is 0)"
            )
            + " [m]"
        ),
    ] = UNSET
    ident_offset_sigma: Annotated[
        Vec2 | UnsetType, Meta(description=_SIGMA.format(what="ident_offset") + " [m]")
    ] = UNSET
    ident_samples: Annotated[
        Count | UnsetType, Meta(description="Identifier: samples taken since the start.")
    ] = UNSET
    ident_excited: Annotated[
        Count | UnsetType,
        Meta(description="Identifier: samples during which the motion excited (L_c, S learnt)."),
    ] = UNSET
    ident_residual_ratio: Annotated[
        float | UnsetType,
        Meta(
            description="Identifier: normalized innovation variance (about 1 when the noise "
            "figures are right; the sigmas are scaled by its root when above)."
        ),
    ] = UNSET
    ident_compiled: Annotated[
        bool | UnsetType,
        Meta(description="Identifier: its filter step runs compiled (numba), else plain numpy."),
    ] = UNSET


class Timing(Published, tag=TIMING, kw_only=True, frozen=True):
    """Loop period statistics over the last interval, from every cycle telemetry saw (cycles
    the queue dropped are missing from the statistics and counted in `drops`)."""

    KEY = "timing"
    WHEN = "every 1/`timing_rate_hz` seconds (wall time)"

    t: LatestT
    cycle: LatestCycle
    interval: Annotated[float, Meta(description="Wall time covered by these statistics. [s]")]
    cycles: Annotated[Count, Meta(description="Cycles seen in the interval.")]
    period_nominal: Annotated[
        float, Meta(description="Configured period 1/controller.rate_hz (NaN when unknown). [s]")
    ]
    period_min: Annotated[
        float, Meta(description="Shortest measured period (NaN when no cycle). [s]")
    ]
    period_mean: Annotated[float, Meta(description="Mean measured period (NaN when no cycle). [s]")]
    period_max: Annotated[
        float, Meta(description="Longest measured period (NaN when no cycle). [s]")
    ]
    period_std: Annotated[
        float, Meta(description="Standard deviation of the period (NaN when no cycle). [s]")
    ]
    compute_mean: Annotated[
        float, Meta(description="Mean time of read + update + write (NaN when no cycle). [s]")
    ]
    compute_max: Annotated[
        float, Meta(description="Longest read + update + write (NaN when no cycle). [s]")
    ]
    overruns: Annotated[
        Count, Meta(description="Cycles whose work took longer than the period (cumulative).")
    ]
    overruns_new: Annotated[Count, Meta(description="Overruns during this interval.")]
    deadline_misses: Annotated[
        Count,
        Meta(
            description="Cycles that started later than one period after their deadline "
            "(cumulative)."
        ),
    ]
    deadline_misses_new: Annotated[Count, Meta(description="Deadline misses during this interval.")]
    drops: Drops
    drops_new: Annotated[Count, Meta(description="Drops during this interval.")]
    event_drops: EventDrops


class Lifecycle(Published, tag=LIFECYCLE, kw_only=True, frozen=True, omit_defaults=True):
    """An event: a change of lifecycle state or of the active faults, an operator command, or
    a change of the targets (`kind`). Optional fields holding their defaults are left out of
    the payload."""

    KEY = "lifecycle"
    WHEN = (
        "on every change of lifecycle state or faults, every operator command and every "
        "target change, never decimated"
    )

    t: Annotated[float, Meta(description="Controller time of the change. [s]")]
    state: Annotated[str, Meta(description="New lifecycle state.")]
    previous: Annotated[str, Meta(description="Previous lifecycle state.")]
    faults: Annotated[list[str], Meta(description="Active faults after the change.")]
    reason: Annotated[str, Meta(description="One line saying why.")]
    kind: Annotated[
        str,
        Meta(
            description="transition (state or faults changed), command (an operator command "
            "was answered) or targets (a command changed the targets; `reason` gives them)."
        ),
    ] = "transition"
    op: Annotated[
        str, Meta(description="command, targets: the command's op (empty for a transition).")
    ] = ""
    accepted: Annotated[
        bool, Meta(description="command: whether the loop applied it (true otherwise).")
    ] = True


class Status(Published, tag=STATUS, kw_only=True, frozen=True):
    """The daemon's current status and the publisher's own counters."""

    KEY = "status"
    WHEN = (
        "every 1/`status_rate_hz` seconds, and as the answer of the queryable "
        "`hil/<platform_id>/status`"
    )

    state: Annotated[str, Meta(description="Lifecycle state.")]
    law: Annotated[str, Meta(description="Active mass law (empty before the first cycle).")]
    faults: Faults
    counters: Annotated[
        dict[str, int],
        Meta(
            description="Cumulative counters of the daemon (bus statistics, saturations, rail "
            "guard steps, ...)."
        ),
    ]
    uptime: Annotated[
        float, Meta(description="Time since the daemon (or its telemetry) started. [s]")
    ]
    t: LatestT
    cycle: LatestCycle
    drops: Drops
    event_drops: EventDrops
    published: Annotated[
        dict[str, int],
        Meta(
            description="Messages published so far, per topic (state, timing, lifecycle, status)."
        ),
    ]
    commands_enabled: Annotated[
        bool, Meta(description="Whether the command queryable is declared.")
    ]
    detail: Annotated[
        dict[str, Any] | UnsetType,
        Meta(description="Every other entry of the daemon's status (free form)."),
    ] = UNSET


class Config(Published, tag=CONFIG, kw_only=True, frozen=True):
    """The active configuration of the daemon: exactly the daemon's `config_dict()`, the
    sections of config/example.toml (secrets replaced by `<redacted>`)."""

    KEY = "config"
    WHEN = "as the answer of the queryable `hil/<platform_id>/config`"

    config: Annotated[
        dict[str, Any], Meta(description="Section name -> table, as in config/example.toml.")
    ]


class Signed(Message, tag=SIGNED, kw_only=True, frozen=True):
    """An authenticated envelope: `body` is the MessagePack encoding of a `hil.command`
    (request) or `hil.command_reply` (answer); `hmac` is HMAC-SHA256(secret, body), the secret
    being the UTF-8 bytes of `telemetry.command_secret`."""

    WHEN = "the payload of a query on `hil/<platform_id>/command`, and of its reply"

    body: Annotated[bytes, Meta(description="The signed bytes, exactly as they were encoded.")]
    hmac: Annotated[
        bytes,
        Meta(
            description="HMAC-SHA256 of `body` with the shared secret (32 bytes); empty when "
            "the signer has no secret.",
        ),
    ]


class Command(Message, tag=COMMAND, kw_only=True, frozen=True):
    """A request to the control loop."""

    WHEN = "inside a `hil.signed` envelope, as the query payload"

    platform: Annotated[str, Meta(description="Platform id the request is meant for (must match).")]
    op: Annotated[
        str,
        Meta(
            description="`set_targets`, `stop`, `resume`, or `forbid_arm_swing` / "
            "`allow_arm_swing` (the robust law's arm-assisted swing damping)."
        ),
    ]
    timestamp: Annotated[
        float,
        Meta(
            description="UNIX time when the request was made; refused when it differs from the "
            "daemon's clock by more than the allowed skew (5 s). [s]"
        ),
    ]
    nonce: Annotated[
        str,
        Meta(
            description="16 to 64 characters, unique per request (e.g. 32 hex digits of a "
            "random 128-bit number); a nonce seen before is refused."
        ),
    ]
    qr_des: (
        Annotated[
            list[float],
            Meta(
                min_length=7,
                max_length=7,
                description="set_targets: new arm targets [q1..q7], finite and inside the "
                "joint limits. [rad]",
            ),
        ]
        | UnsetType
    ) = UNSET
    gamma_des: Annotated[
        float | UnsetType,
        Meta(description="set_targets: new yaw target, finite, in [-pi, pi]. [rad]"),
    ] = UNSET


class CommandReply(Message, tag=COMMAND_REPLY, kw_only=True, frozen=True):
    """The outcome of a command."""

    WHEN = "inside a `hil.signed` envelope, as the reply to a command query"

    platform: Annotated[str, Meta(description="Platform id of the daemon that answered.")]
    wall_time: Annotated[float, Meta(description="UNIX time of the answer. [s]")]
    nonce: Annotated[
        str, Meta(description="The request's nonce (empty when it could not be read).")
    ]
    op: Annotated[str, Meta(description="The request's op (empty when it could not be read).")]
    accepted: Annotated[bool, Meta(description="True when the control loop applied the command.")]
    code: Annotated[
        str,
        Meta(
            description="accepted, malformed, unauthorised, replayed, rate_limited, invalid, "
            "rejected (by the loop), timeout or unavailable."
        ),
    ]
    reason: Annotated[str, Meta(description="One line saying why.")]


#: Every message type, by schema name (the order of docs/telemetry.md).
MESSAGES: dict[str, type[Message]] = {
    cls.schema_name(): cls
    for cls in (State, Timing, Lifecycle, Status, Config, Signed, Command, CommandReply)
}
#: The messages published (or answered) under ``hil/<platform_id>/<key>``.
TOPIC_MESSAGES: dict[str, type[Message]] = {
    cls.KEY: cls for cls in MESSAGES.values() if cls.KEY is not None
}
#: Any message: what a decoder that does not know in advance reads.
AnyMessage = State | Timing | Lifecycle | Status | Config | Signed | Command | CommandReply
