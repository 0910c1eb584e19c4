"""Helpers of the telemetry tests: free loopback ports, and processes started and ended by pid."""

from __future__ import annotations

import json
import os
import select
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
FAKE_LOOP = HERE / "telemetry_fake_loop.py"
PROBE = HERE / "telemetry_probe.py"
SECRET = "telemetry-test-secret-0123456789"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Procs:
    """Processes a test started; each is ended by its own pid (SIGTERM, then SIGKILL)."""

    def __init__(self) -> None:
        self.started: list[subprocess.Popen[str]] = []

    def start(
        self, args: list[str], env: dict[str, str] | None = None, **kw: Any
    ) -> subprocess.Popen[str]:
        env = {**(os.environ if env is None else env), "PYTHONUNBUFFERED": "1"}
        kw.setdefault("stdout", subprocess.PIPE)
        kw.setdefault("stderr", subprocess.PIPE)
        p = subprocess.Popen([sys.executable, *args], cwd=REPO, env=env, text=True, **kw)
        self.started.append(p)
        return p

    def fake_loop(self, port: int, *extra: str) -> subprocess.Popen[str]:
        p = self.start([str(FAKE_LOOP), "--port", str(port), *extra])
        wait_line(p, "READY", 20.0)
        return p

    def probe(self, port: int, out: Path, *extra: str) -> subprocess.Popen[str]:
        p = self.start(
            [str(PROBE), "--connect", f"tcp/127.0.0.1:{port}", "--out", str(out), *extra]
        )
        wait_line(p, "READY", 20.0)
        return p

    def hil(self, *args: str) -> subprocess.Popen[str]:
        return self.start(["-m", "hil.cli", *args])

    def end_all(self) -> None:
        for p in self.started:
            if p.poll() is None:
                p.terminate()
        for p in self.started:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


def wait_line(p: subprocess.Popen[str], expected: str, timeout: float) -> None:
    """Read `p`'s stdout until a line equals `expected`; fail with its stderr otherwise."""
    assert p.stdout is not None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([p.stdout], [], [], 0.1)
        if ready:
            line = p.stdout.readline()
            if line.strip() == expected:
                return
            if line == "" and p.poll() is not None:
                break
    err = p.stderr.read() if p.stderr and p.poll() is not None else ""
    pytest.fail(f"{p.args}: no {expected!r} line within {timeout} s (rc={p.poll()}): {err}")


def wait_stderr(p: subprocess.Popen[str], prefix: str, timeout: float) -> str:
    """Read `p`'s stderr until a line starts with `prefix` (a readiness line); that line."""
    assert p.stderr is not None
    deadline = time.monotonic() + timeout
    seen: list[str] = []
    while time.monotonic() < deadline:
        ready, _, _ = select.select([p.stderr], [], [], 0.1)
        if ready:
            line = p.stderr.readline()
            if line.startswith(prefix):
                return line
            seen.append(line)
            if line == "" and p.poll() is not None:
                break
    pytest.fail(f"{p.args}: no {prefix!r} line within {timeout} s (rc={p.poll()}): {seen}")


def finish(p: subprocess.Popen[str], timeout: float = 20.0) -> tuple[int, str, str]:
    """Wait for `p` to end; (returncode, stdout, stderr)."""
    out, err = p.communicate(timeout=timeout)
    return p.returncode, out, err


def stop(p: subprocess.Popen[str], timeout: float = 20.0) -> tuple[int, str, str]:
    """SIGTERM `p` (by its pid) and wait for it."""
    if p.poll() is None:
        p.terminate()
    return finish(p, timeout)


def read_json(path: Path) -> Any:
    return json.loads(path.read_text(encoding="utf-8"))
