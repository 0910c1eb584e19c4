"""The ``[telemetry]`` configuration section (`ZenohConfig`), free of the physics.

It lives here, not in `hil.config`, so that the wire contract and the operator tools
(``hil telemetry``, ``record``, ``plot``, ``command``) build their zenoh sessions without
importing `hil.config`. It is the one definition of the section: its types, ranges, units and
defaults; `hil.config` decodes ``[telemetry]`` straight into it (and adds only the cross-field
rules: the command secret's length when commands are on, a router for client mode), and
docs/config.md and docs/config.schema.json are generated from it with the other sections.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

_Endpoint = Annotated[str, msgspec.Meta(max_length=4096, pattern="/")]


def _rate(lo: float, hi: float) -> msgspec.Meta:
    return msgspec.Meta(ge=lo, le=hi, description="[Hz]")


class ZenohConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """[telemetry]: zenoh publishing (loopback peer by default)."""

    enabled: Annotated[bool, msgspec.Meta(description="publish telemetry over zenoh")] = True
    platform_id: Annotated[
        str,
        msgspec.Meta(
            min_length=1,
            max_length=64,
            pattern=r"^[^/*$?# ]+$",
            description="key expression chunk: no / * $ ? # or space",
        ),
    ] = "platform1"
    mode: Annotated[
        Literal["peer", "client"],
        msgspec.Meta(description="a zenoh peer, or a client of the routers in connect"),
    ] = "peer"
    listen: Annotated[
        tuple[_Endpoint, ...],
        msgspec.Meta(max_length=64, description="zenoh endpoints, e.g. tcp/127.0.0.1:7447"),
    ] = ("tcp/127.0.0.1:7447",)
    connect: Annotated[
        tuple[_Endpoint, ...],
        msgspec.Meta(max_length=64, description="router endpoints; client mode needs one"),
    ] = ()
    state_rate_hz: Annotated[float, _rate(0.1, 1000.0)] = 20.0
    timing_rate_hz: Annotated[float, _rate(0.01, 100.0)] = 2.0
    status_rate_hz: Annotated[float, _rate(0.01, 100.0)] = 1.0
    queue_size: Annotated[
        int, msgspec.Meta(ge=1, le=1_000_000, description="samples queued per publisher")
    ] = 256
    commands_enabled: Annotated[
        bool, msgspec.Meta(description="accept operator commands (signed with command_secret)")
    ] = False
    command_secret: Annotated[
        str, msgspec.Meta(max_length=4096, description=">= 16 characters when commands are enabled")
    ] = ""
    command_rate_limit_hz: Annotated[float, _rate(0.01, 100.0)] = 5.0
