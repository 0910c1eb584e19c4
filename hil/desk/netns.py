"""A private network namespace for a bench: the udp_multicast CAN bus never leaves it.

`PrivateNetns` starts one holder process with ``unshare -n`` (loopback up, the multicast
range 224.0.0.0/4 routed to loopback, as docs/operations.md "On a desk" does by hand) and wraps
commands with ``nsenter --net=...`` so they run inside it; the namespace vanishes when the
holder and its guests are gone. MAVLink and zenoh on 127.0.0.1 work inside it too, so a whole
bench lives there. Path-based Unix sockets (systemd's NOTIFY_SOCKET) are not namespaced and
still reach the host.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Sequence
from typing import Self

from drivers.closing import Closing
from hil.errors import HilError

_SETUP = "ip link set lo up && ip route add 224.0.0.0/4 dev lo && echo ready && exec sleep infinity"


class NetnsError(HilError):
    """The private namespace cannot be made here (no privilege, no unshare/nsenter)."""


def netns_available() -> bool:
    """True if this machine lets us make a private network namespace."""
    if not (shutil.which("unshare") and shutil.which("nsenter") and shutil.which("ip")):
        return False
    try:
        proc = subprocess.run(
            ["unshare", "-n", "sh", "-c", "ip link set lo up"],
            capture_output=True,
            timeout=10,
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return proc.returncode == 0


class PrivateNetns(Closing):
    """A fresh network namespace held open by a sleeping process; a context manager."""

    def __init__(self) -> None:
        self._holder: subprocess.Popen[str] | None = None

    def __enter__(self) -> Self:
        self.open()
        return self

    @property
    def pid(self) -> int:
        """Pid of the holder; ``/proc/<pid>/ns/net`` is the namespace."""
        if self._holder is None:
            raise NetnsError("the namespace is not open")
        return self._holder.pid

    def open(self) -> None:
        """Create the namespace (idempotent)."""
        if self._holder is not None:
            return
        for tool in ("unshare", "nsenter", "ip"):
            if shutil.which(tool) is None:
                raise NetnsError(f"cannot make a private network namespace: {tool} not found")
        holder = subprocess.Popen(
            ["unshare", "-n", "sh", "-c", _SETUP],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert holder.stdout is not None
        line = holder.stdout.readline().strip()
        if line != "ready":
            holder.kill()
            _, err = holder.communicate(timeout=5)
            reason = (err or "").strip().splitlines()
            raise NetnsError(
                "cannot make a private network namespace: "
                + (reason[-1] if reason else f"unshare exited with {holder.returncode}")
            )
        self._holder = holder

    def wrap(self, command: Sequence[str]) -> list[str]:
        """`command` prefixed so that it runs inside the namespace (same pid, no fork)."""
        return ["nsenter", f"--net=/proc/{self.pid}/ns/net", *command]

    def close(self) -> None:
        """End the holder (only it: the guests are their starters' to end)."""
        holder, self._holder = self._holder, None
        if holder is None:
            return
        holder.terminate()
        try:
            holder.wait(timeout=5)
        except subprocess.TimeoutExpired:
            holder.kill()
            holder.wait(timeout=5)
        for stream in (holder.stdout, holder.stderr):
            if stream is not None:
                stream.close()
