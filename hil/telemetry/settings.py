"""The ``[telemetry]`` configuration section (`ZenohConfig`), free of the physics.

It lives here, not in `hil.config`, so that the telemetry package and the operator tools
(``hil telemetry``, ``record``, ``plot``, ``command``) build their zenoh sessions without
importing `hil.config`, which loads the controller (pinocchio) and the plant (MuJoCo).
`hil.config` re-exports it and validates it like every other section.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class ZenohConfig:
    """[telemetry]: zenoh publishing (loopback peer by default)."""

    enabled: bool = True
    platform_id: str = "platform1"
    mode: Literal["peer", "client"] = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    state_rate_hz: float = 20.0
    timing_rate_hz: float = 2.0
    status_rate_hz: float = 1.0
    queue_size: int = 256
    commands_enabled: bool = False
    command_secret: str = ""
    command_rate_limit_hz: float = 5.0
