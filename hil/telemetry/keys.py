"""Key expressions of one platform's telemetry: everything lives under ``hil/<platform_id>/``."""

from __future__ import annotations

from dataclasses import dataclass

from hil.telemetry.errors import TelemetryError

#: Where the daemon listens by default, and where the tools dial by default.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

#: Characters a platform id may not contain (they mean something in a key expression).
_FORBIDDEN = set("/*$?# ")


def check_platform_id(platform_id: str) -> str:
    """Return `platform_id` if it is one plain key chunk, else raise `TelemetryError`."""
    if not platform_id or any(ch in _FORBIDDEN for ch in platform_id):
        raise TelemetryError(
            f"platform id {platform_id!r} is not a plain key chunk "
            "(no '/', '*', '$', '?', '#' or spaces)"
        )
    return platform_id


@dataclass(frozen=True)
class Keys:
    """The key expressions of platform `platform_id`.

    Attributes
    ----------
    platform_id
        One key chunk, e.g. ``platform1``.
    """

    platform_id: str

    def __post_init__(self) -> None:
        check_platform_id(self.platform_id)

    @property
    def prefix(self) -> str:
        """``hil/<platform_id>``."""
        return f"hil/{self.platform_id}"

    def key(self, suffix: str) -> str:
        """``hil/<platform_id>/<suffix>``."""
        return f"{self.prefix}/{suffix}"

    @property
    def state(self) -> str:
        return self.key("state")

    @property
    def timing(self) -> str:
        return self.key("timing")

    @property
    def lifecycle(self) -> str:
        return self.key("lifecycle")

    @property
    def status(self) -> str:
        return self.key("status")

    @property
    def config(self) -> str:
        return self.key("config")

    @property
    def command(self) -> str:
        return self.key("command")

    @property
    def streams(self) -> str:
        """``hil/<platform_id>/*``: every published topic (state, timing, lifecycle, status)."""
        return self.key("*")
