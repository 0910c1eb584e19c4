"""`hil run` as a service: systemd notify, SIGTERM, stale sensors, absent endpoints, bad input.

Real processes over the real protocols; a fake NOTIFY_SOCKET (a path-based Unix datagram
socket, which works across network namespaces) stands in for systemd, and a bus probe records
every CAN frame.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from drivers.can.frames import CommandFrame
from drivers.can.protocol import CanProtocol
from hil.desk.chain import Bench, BenchProcess, hil_command
from tests.e2e.conftest import bench_config, free_tcp_port
from tests.waiting import wait_until

PROBE = Path(__file__).with_name("bus_probe.py")
COMMAND_IDS = {0x101, 0x102, 0x103, 0x104, 0x105, 0x106}


class FakeSystemd:
    """Collects what a daemon sends to $NOTIFY_SOCKET, with receive times."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.messages.append((time.monotonic(), data.decode()))

    def fields(self, key: str) -> list[tuple[float, str]]:
        out = []
        for t, msg in list(self.messages):
            for line in msg.split("\n"):
                if line.startswith(key + "="):
                    out.append((t, line[len(key) + 1 :]))
        return out

    def wait_for(self, key: str, timeout: float) -> float:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = self.fields(key)
            if found:
                return found[0][0]
            time.sleep(0.05)
        raise AssertionError(f"no {key}= within {timeout} s: {self.messages[-5:]}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


@dataclass(frozen=True)
class Frame:
    t: float
    id: int
    data: bytes


def read_probe(path: Path) -> list[Frame]:
    frames = []
    for line in path.read_text().splitlines()[1:]:
        t, fid, data = [*line.split(), ""][:3]
        frames.append(Frame(float(t), int(fid, 16), bytes.fromhex(data)))
    return frames


def commands(frames: list[Frame]) -> list[tuple[float, CommandFrame]]:
    proto = CanProtocol()
    out = []
    for f in frames:
        if f.id in COMMAND_IDS:
            decoded = proto.decode(f.id, f.data)
            assert isinstance(decoded, CommandFrame)
            out.append((f.t, decoded))
    return out


def start_probe(bench: Bench) -> Path:
    out = bench.out_dir / "bus.txt"
    bench.start("probe", [sys.executable, str(PROBE), "udp_multicast", "239.74.163.2", str(out)])
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        if out.exists() and out.read_text().startswith("ready"):
            return out
        time.sleep(0.05)
    raise AssertionError("the bus probe did not start")


def wait_for_line(process: BenchProcess, text: str, timeout: float) -> None:
    """Wait until the log of a bench `process` (`hil.desk.chain`) has `text` (its READY line)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in process.log_text():
            return
        assert process.popen.poll() is None, process.log_text()[-2000:]
        time.sleep(0.05)
    raise AssertionError(f"no {text!r} within {timeout} s: {process.log_text()[-2000:]}")


@contextlib.contextmanager
def observed_bench(tmp_path: Path) -> Iterator[tuple[Path, FakeSystemd, Bench, Path]]:
    """A real-time bench config, a fake systemd, a bench in a namespace and its bus probe."""
    cfg = tmp_path / "bench.toml"
    cfg.write_text(bench_config("realtime"))
    systemd = FakeSystemd(tmp_path / "notify.sock")
    try:
        with Bench(tmp_path, private_netns=True) as bench:
            yield cfg, systemd, bench, start_probe(bench)
    finally:
        systemd.close()


@pytest.mark.e2e
@pytest.mark.usefixtures("netns_ok")
def test_notify_watchdog_and_sigterm_leaves_zero_commands(tmp_path: Path) -> None:
    with observed_bench(tmp_path) as (cfg, systemd, bench, probe):
        bench.start("plant", hil_command("plant", "--config", str(cfg), "--out", str(tmp_path)))
        env = {"NOTIFY_SOCKET": str(systemd.path), "WATCHDOG_USEC": "400000"}
        daemon = bench.start("daemon", hil_command("run", "--config", str(cfg)), env=env)
        t_ready = systemd.wait_for("READY", timeout=60)
        time.sleep(3.0)  # the scenario: 3 s of running (the watchdog pets are counted over it)
        t_term = time.monotonic()
        daemon.popen.send_signal(signal.SIGTERM)
        assert daemon.popen.wait(timeout=10) == 0, daemon.log_text()[-2000:]
        wait_until(  # the daemon's last frames have reached the probe
            lambda: len({c.name for t, c in commands(read_probe(probe)) if t >= t_term}) == 6,
            timeout=10.0,
            what="the daemon's six last command frames on the bus probe",
        )
        bench.terminate("probe")
        bench.terminate("plant")
    # READY=1 came with a STATUS line, after the buses were up and the sensors fresh.
    ready_msgs = [m for _, m in systemd.messages if "READY=1" in m]
    assert len(ready_msgs) == 1 and "STATUS=running: law proposed, 200 Hz" in ready_msgs[0]
    statuses = [s for _, s in systemd.fields("STATUS")]
    assert statuses[0].startswith("starting")
    # WATCHDOG=1 at half of WATCHDOG_USEC (0.2 s) while running: about 15 in the 3 s.
    pets = [t for t, _ in systemd.fields("WATCHDOG") if t_ready <= t <= t_term]
    assert 10 <= len(pets) <= 20, len(pets)
    gaps = [b - a for a, b in itertools.pairwise(pets)]
    assert max(gaps) < 0.4  # never near the 0.4 s watchdog limit
    assert systemd.fields("STOPPING")[-1][0] >= t_term
    # The daemon actuated, then its last command frames on the bus are disabled zeros.
    cmds = commands(read_probe(probe))
    assert any(c.enable for t, c in cmds if t < t_term)
    after = [c for t, c in cmds if t >= t_term]
    assert len(after) >= 6
    last = {c.name: c for c in after}
    assert len(last) == 6
    assert all(not c.enable and all(v == 0.0 for v in c.values) for c in last.values())
    log = (tmp_path / "daemon.log").read_text()
    assert "received SIGTERM: stopping" in log
    # the controlled stop: hold arm and masses (safety.stop_hold_s), then stopping (brakes)
    assert "state running -> holding" in log and "state holding -> stopping" in log


@pytest.mark.e2e
@pytest.mark.usefixtures("netns_ok")
def test_stale_sensors_stop_the_actuation_until_fresh_data_returns(tmp_path: Path) -> None:
    with observed_bench(tmp_path) as (cfg, systemd, bench, probe):
        plant = bench.start(
            "plant", hil_command("plant", "--config", str(cfg), "--out", str(tmp_path))
        )
        bench.start(
            "daemon",
            hil_command("run", "--config", str(cfg)),
            env={"NOTIFY_SOCKET": str(systemd.path)},
        )
        systemd.wait_for("READY", timeout=60)
        # the scenario's durations: 1 s running, 1 s with the plant silent, 2 s after
        time.sleep(1.0)
        t_freeze = time.monotonic()
        os.kill(plant.pid, signal.SIGSTOP)  # the plant (our child) goes silent
        time.sleep(1.0)
        t_thaw = time.monotonic()
        os.kill(plant.pid, signal.SIGCONT)
        time.sleep(2.0)
        t_end = time.monotonic()
        assert bench.terminate("daemon") == 0
        bench.terminate("probe")
    cmds = commands(read_probe(probe))
    # stale after 0.1 s, bridged 0.2 s (safety.bridge_s), then disabled zeros (drives brake)
    frozen = [c for t, c in cmds if t_freeze + 0.4 <= t <= t_thaw]
    assert len(frozen) > 50  # the loop kept running at its rate, sending ...
    assert all(not c.enable and all(v == 0.0 for v in c.values) for c in frozen)  # ... zeros
    resumed = [c for t, c in cmds if t_thaw + 1.0 <= t <= t_end]
    assert resumed and all(c.enable for c in resumed)
    log = (tmp_path / "daemon.log").read_text()
    # Whichever input is noticed first, both end up stale, then fresh again.
    assert re.search(r"state running -> fault: (feedback_stale|imu_stale)", log)
    # each node's stale feedback is named (feedback_stale:<node>)
    assert re.search(r"(faults now|fault:) (feedback_stale:\w+, )+imu_stale", log)
    # back to running once both are fresh; the feedback may return a few ms before the IMU,
    # and that moment is a hold (positions fresh, the last good attitude), not a brake
    assert re.search(r"state (fault|holding) -> running: inputs fresh", log)
    assert any(s.startswith("fault: feedback_stale") for _, s in systemd.fields("STATUS"))


def test_absent_bus_and_imu_endpoint_make_it_wait_not_crash(tmp_path: Path) -> None:
    # No SocketCAN device vcan9 exists here, and nothing listens on the TCP port: the daemon
    # waits, says what it waits for, keeps petting the watchdog, and stops cleanly.
    port = free_tcp_port()
    cfg = tmp_path / "absent.toml"
    cfg.write_text(
        bench_config("realtime", interface="socketcan", channel="vcan9").replace(
            'url = "udpin:127.0.0.1:14550"', f'url = "tcp:127.0.0.1:{port}"'
        )
    )
    systemd = FakeSystemd(tmp_path / "notify.sock")
    env = dict(
        os.environ, NOTIFY_SOCKET=str(systemd.path), WATCHDOG_USEC="1000000", PYTHONUNBUFFERED="1"
    )
    proc = subprocess.Popen(
        hil_command("run", "--config", str(cfg)),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        time.sleep(6.0)  # the scenario: 6 s with neither input, then it must still be waiting
        assert proc.poll() is None  # still running
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        systemd.close()
    assert proc.returncode == 0, out
    assert "waiting for CAN bus socketcan:vcan9" in out
    assert f"waiting for IMU link tcp:127.0.0.1:{port}" in out
    assert "Traceback" not in out
    assert not systemd.fields("READY")
    assert systemd.fields("STATUS")[-1][1].startswith("stopping")
    assert any(s.startswith("starting: ") and "vcan9" in s for _, s in systemd.fields("STATUS"))
    assert len(systemd.fields("WATCHDOG")) >= 8  # petted at 0.5 s while waiting


INJECTOR = r"""
import socket, struct, sys, time
import can
from drivers.can.bus import open_bus
from drivers.mavlink.dialect import new_codec

port = int(sys.argv[1])
bus = open_bus("udp_multicast", "239.74.163.2")
bad = [
    can.Message(arbitration_id=0x555, data=b"\x01\x02", is_extended_id=False),  # unknown id
    can.Message(arbitration_id=0x181, data=b"\x00\x01\x02", is_extended_id=False),  # short DLC
    can.Message(arbitration_id=0x181, data=b"\x00" * 8, is_extended_id=True),  # extended id
    can.Message(arbitration_id=0x191, data=bytes([0xff, 0xff, 0x7f, 0, 0, 0, 0, 0]),
                is_extended_id=False),  # joint angle 8.4 rad: out of range
]
class Sink:
    def write(self, data):
        sock.sendto(data, ("127.0.0.1", port))
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
wrong_sys = new_codec(Sink(), 42, 200)  # not the IMU's system id
imu = new_codec(Sink(), 1, 200)
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    for msg in bad:
        bus.send(msg)
    sock.sendto(b"\xfd\x1c\x00\x00\x00\x01\xc8\x1f\x00\x00" + b"\x55" * 30, ("127.0.0.1", port))
    wrong_sys.attitude_quaternion_send(0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    imu.attitude_quaternion_send(1, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # stale time_boot_ms
    time.sleep(0.01)
bus.shutdown()
"""


@pytest.mark.e2e
@pytest.mark.usefixtures("netns_ok")
def test_bad_frames_and_messages_are_counted_and_ignored(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    # Lockstep: a scheduler pause of the loaded test machine cannot trip the staleness rule
    # (real time on this VM saw one 0.1 s pause in some full-suite runs), so any fault would be
    # the bad input's doing. The staleness rule itself has its own test above.
    cfg = write_config(mode="lockstep")
    # A time_boot_ms far in the past would be a reboot candidate (a clock jump, a fault);
    # with the longest reboot threshold (60 s) the injected one is plainly stale.
    cfg.write_text(
        cfg.read_text().replace(
            'url = "udpin:127.0.0.1:14550"\n',
            'url = "udpin:127.0.0.1:14550"\nmax_clock_jump_s = 60.0\n',
        )
    )
    injector = tmp_path / "inject.py"
    injector.write_text(INJECTOR)
    with Bench(tmp_path, private_netns=True) as bench:
        bench.start(
            "plant",
            hil_command("plant", "--config", str(cfg), "--duration", "40", "--out", str(tmp_path)),
        )
        daemon = bench.start("daemon", hil_command("run", "--config", str(cfg)))
        wait_for_line(daemon, "ready: buses up and sensors fresh", timeout=60)
        bench.start(
            "injector",
            [sys.executable, str(injector), "14550", "6"],
            env={"PYTHONPATH": str(Path(__file__).resolve().parents[2])},
        )
        assert bench.wait("injector", timeout=30) == 0, bench.processes["injector"].log_text()
        assert bench.wait("plant", timeout=120) == 0
        assert bench.terminate("daemon") == 0
    log = (tmp_path / "daemon.log").read_text()
    counters = dict(item.split("=") for item in log.split("counters: ")[-1].split())
    # Hundreds of each kind arrived in 6 s at 100 Hz; all were counted ...
    assert int(counters["can_bad_frames"]) > 1000
    assert int(counters["can_unknown_id"]) > 300 and int(counters["can_malformed"]) > 300
    assert int(counters["can_out_of_range"]) > 300
    assert int(counters["imu_wrong_system"]) > 300
    assert int(counters["imu_bad_data"]) > 300
    assert int(counters["imu_stale"]) > 300
    # ... and the loop kept actuating through them: no fault, no stall.
    assert "-> fault" not in log, log[-3000:]
    assert int(counters["commands_sent"]) > 2000
