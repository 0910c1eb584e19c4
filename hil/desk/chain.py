"""A bench: the virtual plant, the daemon and any subscribers as separate processes.

Used by `hil demo` and by the end-to-end tests. With ``udp_multicast`` every process runs
inside one private network namespace (`hil.desk.netns`), so the multicast bus never reaches a real
interface; with ``socketcan`` (vcan0) they run on the host. Each process's stdout and stderr go
to ``<out>/<name>.log``. Only processes this bench started are ever signalled, by their pid.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Self

from drivers.closing import Closing
from hil.desk.netns import PrivateNetns


@dataclass
class BenchProcess:
    """One process of the bench."""

    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path

    @property
    def pid(self) -> int:
        return self.popen.pid

    def log_text(self) -> str:
        """What it wrote so far."""
        try:
            return self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""


def hil_command(*args: str) -> list[str]:
    """The argv that runs ``hil ARGS`` with this interpreter."""
    return [sys.executable, "-m", "hil.cli", *args]


class Bench(Closing):
    """Starts and ends the processes of one bench run; a context manager.

    Parameters
    ----------
    out_dir
        Where the logs go.
    private_netns
        Run everything in a fresh private network namespace (for udp_multicast).
    """

    def __init__(self, out_dir: str | Path, private_netns: bool) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.netns: PrivateNetns | None = PrivateNetns() if private_netns else None
        self.processes: dict[str, BenchProcess] = {}
        self._handles: list[object] = []

    def __enter__(self) -> Self:
        if self.netns is not None:
            self.netns.open()
        return self

    def wrap(self, argv: Sequence[str]) -> list[str]:
        """`argv` as it must be started to be inside the bench's network."""
        return self.netns.wrap(argv) if self.netns is not None else list(argv)

    def start(
        self,
        name: str,
        argv: Sequence[str],
        env: Mapping[str, str] | None = None,
        echo: bool = False,
    ) -> BenchProcess:
        """Start `argv` as process `name`, its output to ``<out>/<name>.log``.

        With `echo` its output goes to this process's stdout instead (a live view).
        """
        log_path = self.out_dir / f"{name}.log"
        handle = None if echo else log_path.open("wb")
        if handle is not None:
            self._handles.append(handle)
        full_env = dict(os.environ)
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        if env:
            full_env.update(env)
        popen = subprocess.Popen(
            self.wrap(argv), stdout=handle, stderr=subprocess.STDOUT, env=full_env
        )
        proc = BenchProcess(name, popen, log_path)
        self.processes[name] = proc
        return proc

    def start_chain(self, config: Path, duration: float, out: Path) -> None:
        """Start `hil plant` for `duration` simulated seconds (its log and truth into `out`),
        then `hil run`, both on `config`: processes ``plant`` and ``daemon``."""
        self.start(
            "plant",
            hil_command(
                "plant", "--config", str(config), "--duration", str(duration), "--out", str(out)
            ),
        )
        self.start("daemon", hil_command("run", "--config", str(config)))

    def wait(self, name: str, timeout: float) -> int | None:
        """Wait for process `name` to exit; its status, or None on timeout."""
        try:
            return self.processes[name].popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def terminate(self, name: str, timeout: float = 10.0) -> int:
        """SIGTERM process `name` (then SIGKILL after `timeout`); returns its status."""
        popen = self.processes[name].popen
        if popen.poll() is None:
            popen.send_signal(signal.SIGTERM)
            try:
                return popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                popen.kill()
                return popen.wait(timeout=timeout)
        return int(popen.returncode)

    def close(self) -> None:
        """End every process still running (by pid), then the namespace."""
        for name in list(self.processes):
            self.terminate(name, timeout=5.0)
        for handle in self._handles:
            handle.close()  # type: ignore[attr-defined]
        self._handles.clear()
        if self.netns is not None:
            self.netns.close()
