"""End to end: a fake 200 Hz loop process publishes, other processes receive and decode."""

from __future__ import annotations

import itertools
import os
import pty
import re
import select
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from telemetry_fake_loop import synthetic
from telemetry_helpers import Procs, finish, free_port, read_json, stop

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]


def test_a_subscriber_process_decodes_the_stream(procs: Procs, port: int, tmp_path: Path) -> None:
    loop = procs.fake_loop(
        port,
        "--fault-every",
        "1.0",
        "--state-rate",
        "20",
        "--timing-rate",
        "2",
        "--status-rate",
        "1",
    )
    probe = procs.probe(port, tmp_path / "seen.json", "--duration", "3")
    rc, _, err = finish(probe)
    assert rc == 0, err
    seen = read_json(tmp_path / "seen.json")
    assert seen["invalid"] == []
    counts = seen["counts"]
    assert 45 <= counts["state"] <= 65, counts  # 20 Hz for 3 s
    assert 4 <= counts["timing"] <= 8, counts  # 2 Hz
    assert 2 <= counts["status"] <= 5, counts  # 1 Hz
    for topic in ("state", "timing", "status", "lifecycle"):
        assert seen["encodings"][topic] == f"application/msgpack;hil.{topic}/1"

    states = seen["state"]
    assert np.all(np.diff([s["seq"] for s in states]) == 1)  # nothing lost on the way
    assert np.all(np.diff([s["cycle"] for s in states]) == 10)  # 200 Hz decimated to 20 Hz
    for s in states:
        ref = synthetic(s["t"])
        np.testing.assert_allclose(s["q"], ref["q"], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(s["qdot"], ref["qdot"], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(s["xc"], ref["xc"], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(s["u"], ref["u"], rtol=1e-12, atol=1e-15)
        assert s["phi"] == s["q"][:2] and s["law"] == "proposed"
        assert s["t"] == pytest.approx(s["cycle"] * 0.005, abs=1e-12)

    events = seen["lifecycle"]
    assert len(events) >= 2
    for a, b in itertools.pairwise(events):
        assert b["previous"] == a["state"] and b["seq"] == a["seq"] + 1
    assert {e["state"] for e in events} == {"running", "fault"}
    assert all(e["faults"] == (["imu_timeout"] if e["state"] == "fault" else []) for e in events)

    for tm in seen["timing"]:
        assert tm["period_nominal"] == 0.005 and tm["drops"] == 0 and tm["event_drops"] == 0
        assert 40 <= tm["cycles"] <= 160, tm  # about 100 cycles per 0.5 s
        assert tm["period_mean"] == pytest.approx(0.005, rel=0.2)
        assert tm["period_min"] <= tm["period_mean"] <= tm["period_max"]
        assert 0 < tm["compute_mean"] <= tm["compute_max"]
    st = seen["status"][-1]
    assert st["state"] in ("running", "fault") and st["law"] == "proposed"
    assert st["counters"]["cycles"] > 100 and st["detail"] == {"loop": "fake"}
    assert st["commands_enabled"] is False and st["drops"] == 0
    assert st["published"]["state"] > 40  # the loop ran for more than 2 s at 20 Hz by then
    assert loop.poll() is None


def test_hil_telemetry_once_and_lines(procs: Procs, port: int) -> None:
    procs.fake_loop(port, "--fault-every", "0.7", "--timing-rate", "4")
    ep = f"tcp/127.0.0.1:{port}"
    rc, out, err = finish(procs.hil("telemetry", "--connect", ep, "--once"))
    assert rc == 0, err
    assert f"hil telemetry: platform1 via {ep}" in out
    assert "law proposed" in out and "q_r " in out and "x_c " in out
    assert "timing  period min/mean/max" in out and "(nominal 5.000)" in out
    # --duration ends it (finish fails on a tool that hangs)
    rc, out, err = finish(procs.hil("telemetry", "--connect", ep, "--duration", "2.5"))
    assert rc == 0, err
    lines = out.splitlines()
    summaries = [ln for ln in lines if ln.startswith("platform1: ")]
    assert len(summaries) >= 2, out
    assert any("t=" in ln and "phi=[" in ln for ln in summaries)
    assert any("period=" in ln and "drops=0" in ln for ln in summaries)
    assert any(ln.startswith("event  t=") and "-> fault" in ln for ln in lines), out


def test_hil_telemetry_refreshes_in_place_on_a_terminal(procs: Procs, port: int) -> None:
    procs.fake_loop(port)
    master, slave = pty.openpty()
    p = procs.start(
        [
            "-m",
            "hil.cli",
            "telemetry",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--duration",
            "2",
        ],
        stdout=slave,
    )
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    rc, _, err = finish(p)
    assert rc == 0, err
    text = b"".join(chunks).decode()
    frames = text.split("\x1b[H\x1b[2J")
    assert len(frames) >= 5, text  # redrawn every 0.25 s for about 1.5 s
    assert "hil telemetry: platform1" in frames[-1] and "q_r des" in frames[-1]


def test_hil_telemetry_says_so_when_nothing_comes(procs: Procs, port: int) -> None:
    nobody = free_port()
    rc, out, err = finish(
        procs.hil("telemetry", "--connect", f"tcp/127.0.0.1:{nobody}", "--timeout", "1")
    )  # gives up (finish fails on a tool that hangs)
    assert rc == 1 and out == ""
    assert err.count("\n") == 1 and err.startswith(
        "hil: error: no telemetry from platform 'platform1' via tcp/127.0.0.1:"
    )
    assert "within 1 s" in err
    procs.fake_loop(port)
    rc, _, err = finish(
        procs.hil(
            "telemetry",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--id",
            "platform2",
            "--timeout",
            "1",
            "--once",
        )
    )
    assert rc == 1 and "'platform2'" in err


def _sockets(pid: int) -> list[list[str]]:
    out = subprocess.run(["ss", "-tuanp"], capture_output=True, text=True, check=True).stdout
    return [ln.split() for ln in out.splitlines() if f"pid={pid}," in ln]


def test_sockets_stay_on_loopback(procs: Procs, port: int, tmp_path: Path) -> None:
    loop = procs.fake_loop(port)
    probe = procs.probe(port, tmp_path / "seen.json", "--duration", "3")  # READY: connected
    loop_socks, probe_socks = _sockets(loop.pid), _sockets(probe.pid)
    assert loop_socks and probe_socks
    # columns: netid state recv-q send-q local peer process
    assert [s for s in loop_socks if s[1] == "LISTEN"] == [
        s for s in loop_socks if s[1] == "LISTEN" and s[0] == "tcp" and s[4] == f"127.0.0.1:{port}"
    ]
    assert len([s for s in loop_socks if s[1] == "LISTEN"]) == 1
    assert [s for s in probe_socks if s[1] == "LISTEN"] == []
    for s in loop_socks + probe_socks:
        assert s[0] == "tcp", s  # no UDP at all: no multicast scouting
        assert s[4].startswith("127.0.0.1:"), s
        assert s[5].startswith("127.0.0.1:") or s[5] in ("0.0.0.0:*", "*:*"), s


def _line_where(p: subprocess.Popen[str], pred: Any, timeout: float) -> str:
    """Read `p`'s stdout until a line satisfies `pred`; that line."""
    assert p.stdout is not None
    deadline = time.monotonic() + timeout
    seen: list[str] = []
    while time.monotonic() < deadline:
        ready, _, _ = select.select([p.stdout], [], [], 0.1)
        if ready:
            line = p.stdout.readline()
            if pred(line):
                return line
            seen.append(line)
            if line == "" and p.poll() is not None:
                break
    pytest.fail(f"no such line within {timeout} s: {seen[-5:]}")


def test_hil_telemetry_says_stale_with_the_age_when_the_stream_stops(
    procs: Procs, port: int
) -> None:
    loop = procs.fake_loop(port)
    viewer = procs.hil("telemetry", "--connect", f"tcp/127.0.0.1:{port}", "--duration", "60")
    first = _line_where(viewer, lambda ln: ln.startswith("platform1: "), 20.0)
    assert "STALE" not in first and "t=" in first
    stop(loop)
    line = _line_where(viewer, lambda ln: "STALE" in ln, 20.0)
    m = re.match(r"platform1: STALE: no state for (\d+\.\d) s;", line)
    assert m is not None, line
    assert 2.0 <= float(m.group(1)) < 4.0  # said within a line or two of the 2 s limit
    later = _line_where(viewer, lambda ln: ln.startswith("platform1: "), 5.0)
    assert "STALE: no state for" in later  # and it keeps saying so, the age growing
    stop(viewer)
