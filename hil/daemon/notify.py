"""systemd's notify protocol (sd_notify) and watchdog: READY=1, WATCHDOG=1, STATUS=, STOPPING=1.

A datagram to the AF_UNIX socket named by ``$NOTIFY_SOCKET`` (a path, or an abstract name that
starts with "@"); without that variable every call is a no-op, so the daemon runs the same
under systemd, in a terminal and in tests. The watchdog interval comes from ``$WATCHDOG_USEC``
(honouring ``$WATCHDOG_PID``); the loop pets it at half that interval, as sd_watchdog_enabled(3)
recommends.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping


class Notifier:
    """Sends notify messages to systemd (or to whatever listens on ``$NOTIFY_SOCKET``).

    Parameters
    ----------
    environ
        Environment to read NOTIFY_SOCKET, WATCHDOG_USEC and WATCHDOG_PID from (os.environ).
    """

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self._address: str | None = None
        self._sock: socket.socket | None = None
        self.errors = 0
        self.sent = 0
        path = env.get("NOTIFY_SOCKET", "")
        if path:
            self._address = "\0" + path[1:] if path.startswith("@") else path
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        self.watchdog_interval: float | None = None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_interval = int(usec) / 1e6
        self._last_pet = -1e18
        self._last_status = ""

    @property
    def enabled(self) -> bool:
        """True when a notify socket is configured."""
        return self._sock is not None

    def send(self, *fields: str) -> bool:
        """Send ``KEY=VALUE`` fields in one datagram; False (and counted) when it fails."""
        if self._sock is None or self._address is None:
            return False
        try:
            self._sock.sendto("\n".join(fields).encode("utf-8"), self._address)
        except OSError:
            self.errors += 1
            return False
        self.sent += 1
        return True

    def ready(self, status: str) -> None:
        """READY=1 with a STATUS line."""
        self._last_status = status
        self.send("READY=1", f"STATUS={status}")

    def status(self, status: str) -> None:
        """STATUS=..., sent only when it changes."""
        if status != self._last_status:
            self._last_status = status
            self.send(f"STATUS={status}")

    def stopping(self, status: str = "stopping") -> None:
        """STOPPING=1 with a STATUS line."""
        self._last_status = status
        self.send("STOPPING=1", f"STATUS={status}")

    def pet_watchdog(self, now: float) -> bool:
        """WATCHDOG=1 if half the watchdog interval passed since the last one (monotonic `now`)."""
        if self.watchdog_interval is None:
            return False
        if now - self._last_pet < self.watchdog_interval / 2.0:
            return False
        self._last_pet = now
        return self.send("WATCHDOG=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
