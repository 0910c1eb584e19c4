"""The MAVLink driver's error hierarchy: one base class, one line per message."""

from __future__ import annotations


class MavlinkError(Exception):
    """Base class of every error that `drivers.mavlink` raises on purpose."""


class FrameError(MavlinkError, ValueError):
    """A value cannot be converted between frames (non-finite, not unit, or singular)."""


class MavlinkLinkError(MavlinkError):
    """A MAVLink endpoint cannot be opened, or an open link was lost.

    The message is one line that names the endpoint, fit for a log; the daemon logs it and
    retries (`ImuReceiver.open` / `ImuReceiver.try_open`).
    """


class MavlinkConfigError(MavlinkError, ValueError):
    """A setting is invalid: an endpoint string that is not understood, an id out of range."""
