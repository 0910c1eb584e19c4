"""A signed IMU link across daemon restarts, end to end: the restarted daemon takes the live
stream at once, and a capture of that stream replayed into a fresh daemon moves nothing.

The real plant (real time, signing as the IMU), a relay process that stands between the IMU and
the daemon (it forwards, records a second of the stream, goes silent, replays the recording:
the attacker's place), a bus probe and three daemons one after another, all in a private network
namespace, MAVLink on its 127.0.0.1. The figures are printed (``pytest -s``) and quoted in
docs/mavlink.md "Signing".
"""

from __future__ import annotations

import re
import signal
import sys
import time
from pathlib import Path

import pytest

from drivers.mavlink.keys import write_signing_key
from hil.desk.chain import Bench, BenchProcess, hil_command
from tests.e2e.conftest import bench_config
from tests.e2e.test_daemon import commands, read_probe, start_probe
from tests.waiting import wait_for_text, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

ROOT = Path(__file__).resolve().parents[2]
IMU_PORT, DAEMON_PORT = 14550, 14551
#: The daemons' window for a new signed stream [s]: tighter than the default, so that what the
#: test shows (a live stream taken at once, a capture of a few seconds refused) holds with room.
WINDOW_S = 1.0
READY = "ready: buses up and sensors fresh"
LINK_OPEN = f"IMU link udpin:127.0.0.1:{DAEMON_PORT} open"

RELAY = r"""
import select, signal, socket, sys, time

listen, daemon = int(sys.argv[1]), int(sys.argv[2])
imu = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
imu.bind(("127.0.0.1", listen))
out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
out.bind(("127.0.0.1", 0))
asked = set()
signal.signal(signal.SIGUSR1, lambda *_: asked.add("silent"))
signal.signal(signal.SIGUSR2, lambda *_: asked.add("replay"))
signal.signal(signal.SIGTERM, lambda *_: asked.add("stop"))
silent, first, capture, told, heartbeats = False, None, [], False, 0
while "stop" not in asked:
    ready = select.select([imu, out], [], [], 0.05)[0]
    if out in ready:
        out.recv(2048)  # the daemon's heartbeat: it has read what came before
        heartbeats += 1
    if imu in ready:
        data = imu.recv(2048)
        now = time.monotonic()
        first = now if first is None else first
        if not silent:
            out.sendto(data, ("127.0.0.1", daemon))
            if 1.0 <= now - first < 2.0:
                capture.append(data)
            elif now - first >= 2.0 and not told:
                told = True
                print(f"captured {len(capture)}", flush=True)
    if "silent" in asked and not silent:
        silent = True
        print("silent", flush=True)
    if "replay" in asked:
        asked.discard("replay")
        for data in capture:
            out.sendto(data, ("127.0.0.1", daemon))
            time.sleep(0.005)  # paced as the IMU sent it (200 Hz)
        seen = heartbeats
        while heartbeats < seen + 2 and "stop" not in asked:
            if select.select([out], [], [], 0.1)[0]:
                out.recv(2048)
                heartbeats += 1
        print(f"replayed {len(capture)}", flush=True)
"""


def _counters(log: str) -> dict[str, int]:
    tail = log.split("counters: ")[-1].splitlines()[0]
    return {k: int(v) for k, v in (item.split("=") for item in tail.split())}


def _start_daemon(bench: Bench, name: str, cfg: Path) -> tuple[BenchProcess, float]:
    return bench.start(name, hil_command("run", "--config", str(cfg))), time.monotonic()


def _ready_after(bench: Bench, process: BenchProcess, started: float) -> tuple[float, float]:
    """(start -> ready, IMU link open -> ready) of a daemon [s], seen by polling its log."""
    path = process.log_path
    wait_for_text(path, LINK_OPEN, timeout=60)
    t_open = time.monotonic()
    wait_until(
        lambda: READY in process.log_text() or process.popen.poll() is not None,
        timeout=30,
        what=f"{process.name} ready",
    )
    assert READY in process.log_text(), process.log_text()[-2000:]
    t_ready = time.monotonic()
    return t_ready - started, t_ready - t_open


def test_a_restarted_daemon_takes_the_signed_stream_at_once_and_a_replay_moves_nothing(
    tmp_path: Path,
) -> None:
    key = tmp_path / "mavlink.key"
    write_signing_key(key)
    cfg = tmp_path / "bench.toml"
    text = bench_config("realtime", mavlink_port=DAEMON_PORT)
    text = text.replace(
        f'mavlink_url = "udpout:127.0.0.1:{DAEMON_PORT}"',
        f'mavlink_url = "udpout:127.0.0.1:{IMU_PORT}"',
    ).replace(
        f'url = "udpin:127.0.0.1:{DAEMON_PORT}"\n',
        f'url = "udpin:127.0.0.1:{DAEMON_PORT}"\nsigning_key_file = "{key}"\n'
        f"signing_window_s = {WINDOW_S}\n",
    )
    cfg.write_text(text)
    relay_script = tmp_path / "relay.py"
    relay_script.write_text(RELAY)
    with Bench(tmp_path, private_netns=True) as bench:
        probe = start_probe(bench)
        relay = bench.start(
            "relay", [sys.executable, str(relay_script), str(IMU_PORT), str(DAEMON_PORT)]
        )
        bench.start("plant", hil_command("plant", "--config", str(cfg), "--out", str(tmp_path)))
        first, t0 = _start_daemon(bench, "daemon_first", cfg)
        first_ready = _ready_after(bench, first, t0)
        wait_for_text(relay.log_path, "captured", timeout=30)
        assert bench.terminate("daemon_first") == 0
        # the restart, the IMU streaming on (and long enough that a timestamp counting 1 per
        # frame from the plant's start would lie far outside the window by now)
        restarted, t1 = _start_daemon(bench, "daemon_restarted", cfg)
        restarted_ready = _ready_after(bench, restarted, t1)
        assert bench.terminate("daemon_restarted") == 0
        # the IMU goes silent (the drives do not); a fresh daemon gets the capture replayed
        relay.popen.send_signal(signal.SIGUSR1)
        wait_for_text(relay.log_path, "silent", timeout=10)
        fresh, t2 = _start_daemon(bench, "daemon_fresh", cfg)
        wait_for_text(fresh.log_path, LINK_OPEN, timeout=60)
        t_replay = time.monotonic()
        relay.popen.send_signal(signal.SIGUSR2)
        wait_for_text(relay.log_path, "replayed", timeout=30)
        assert bench.terminate("daemon_fresh") == 0
        bench.terminate("relay")
        bench.terminate("plant")
        bench.terminate("probe")
    captured = int(re.findall(r"captured (\d+)", relay.log_text())[0])
    first_c = _counters(first.log_text())
    restarted_c = _counters(restarted.log_text())
    fresh_log = fresh.log_text()
    fresh_c = _counters(fresh_log)
    summaries = re.findall(r"frames refused by signing[^\n]*", fresh_log)
    enabled_from_fresh = [c for t, c in commands(read_probe(probe)) if t >= t2 and c.enable]
    print(
        f"\nfirst daemon: ready {first_ready[0]:.2f} s after its start "
        f"({first_ready[1]:.2f} s after its IMU link opened); restarted daemon: ready "
        f"{restarted_ready[0]:.2f} s after its start ({restarted_ready[1]:.2f} s after its IMU "
        f"link opened), refused {restarted_c.get('imu_outside_window', 0)}; capture of "
        f"{captured} frames replayed into a fresh daemon "
        f"{t_replay - t2:.1f} s after its start: outside_window "
        f"{fresh_c.get('imu_outside_window', 0)}, accepted "
        f"{fresh_c.get('imu_quaternions', 0)} + {fresh_c.get('imu_heartbeats', 0)} heartbeats, "
        f"enabled commands {len(enabled_from_fresh)}, summary lines {summaries}"
    )
    for c in (first_c, restarted_c):
        assert c["imu_quaternions"] >= 20  # the restarted one is stopped soon after ready
        assert c.get("imu_outside_window", 0) == 0 and c.get("imu_replayed", 0) == 0
    # the restarted daemon takes the stream as soon as its link is open, as the first one did;
    # from its start, the rest is the process's start-up (imports, buses), which the machine's
    # load decides
    assert restarted_ready[1] < 1.0 and first_ready[1] < 1.0, (restarted_ready, first_ready)
    # the replay: every frame refused as outside the window, counted, nothing used
    assert captured >= 150  # a second of the IMU at 200 Hz and its heartbeat
    assert fresh_c["imu_outside_window"] == captured
    assert fresh_c.get("imu_quaternions", 0) == 0 and fresh_c.get("imu_heartbeats", 0) == 0
    assert READY not in fresh_log and "-> running" not in fresh_log
    assert not enabled_from_fresh
    assert 1 <= len(summaries) <= 2, summaries  # a summary, not a line per frame
    assert "old timestamp" not in fresh_log and "bad new stream" not in fresh_log
