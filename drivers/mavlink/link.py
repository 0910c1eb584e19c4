"""The IMU link's two ends in one import: `ImuSender` (the IMU) and `ImuReceiver` (the daemon).

Each concept lives in its own module (`connection` for the transports, `dialect` for the wire
format, `sender`, `receiver`); this module only gathers the public names.
"""

from __future__ import annotations

from drivers.mavlink.connection import Connection, Endpoint, parse_endpoint
from drivers.mavlink.errors import MavlinkConfigError, MavlinkError, MavlinkLinkError
from drivers.mavlink.receiver import (
    AttitudeSample,
    HeartbeatInfo,
    ImuReceiver,
    ReceiverConfig,
    ReceiverStats,
)
from drivers.mavlink.sender import ImuSender, SenderStats

__all__ = [
    "AttitudeSample",
    "Connection",
    "Endpoint",
    "HeartbeatInfo",
    "ImuReceiver",
    "ImuSender",
    "MavlinkConfigError",
    "MavlinkError",
    "MavlinkLinkError",
    "ReceiverConfig",
    "ReceiverStats",
    "SenderStats",
    "parse_endpoint",
]
