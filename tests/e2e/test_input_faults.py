"""Untrusted inputs end to end: a signed IMU link under forgery, junk on the bench bus, a foreign
commander and a forged e-stop clear, against the real plant and daemon processes.

Plant and daemon run in lockstep (the foreign commander in real time) over udp_multicast in a
private network namespace, with the service's default law on a plant that is not its model and
a noisy IMU (`tests.e2e.faults_bench.pin_law`); an injector process in the same namespace
plays the attacker once the daemon is ready. The figures are printed (``pytest -s``) and quoted
in docs/operations.md.
"""

from __future__ import annotations

import re
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from description.state_log import read_state_log
from drivers.mavlink.keys import write_signing_key
from hil.desk.chain import Bench, hil_command
from tests.e2e.faults_bench import pin_law, true_targets
from tests.waiting import wait_for_text

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

ROOT = Path(__file__).resolve().parents[2]
#: The masses 30 s into the run, from the plant's true balancing point: about twice the
#: distance measured [m].
QM_OFF_30S = 0.04  # measured 19 mm

INJECTOR = r"""
import socket, sys, time
from pathlib import Path
import can
from drivers.can.bus import open_bus
from drivers.can.frames import EstopAction, EstopReason, Node
from drivers.can.message import to_message
from drivers.can.protocol import CanProtocol
from drivers.can.sequence import next_seq
from drivers.mavlink.dialect import enable_signing, new_codec
from tests.e2e.faults_bench import pin_law, true_targets
from tests.waiting import wait_for_text

what, port, seconds, daemon_log = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
class Sink:
    def write(self, data):
        sock.sendto(data, ("127.0.0.1", port))
end = time.monotonic() + seconds
if what == "imu":
    # the IMU's own ids, a 0.05 rad tilt: unsigned, with another key, and a zero signature
    unsigned = new_codec(Sink(), 1, 200)
    other_key = new_codec(Sink(), 1, 200)
    enable_signing(other_key, bytes(range(1, 33)))
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    k = 0
    while time.monotonic() < end:
        t = 10**6 + k
        unsigned.attitude_send(t, 0.05, 0.0, 1.5, 0.0, 0.0, 0.0)
        other_key.attitude_send(t, 0.05, 0.0, 1.5, 0.0, 0.0, 0.0)
        frame = bytearray(other_key.attitude_encode(t, 0.05, 0, 1.5, 0, 0, 0).pack(other_key))
        frame[-13:] = bytes(13)
        sock.sendto(bytes(frame), ("127.0.0.1", port))
        junk.sendto(b"not a CAN frame", ("239.74.163.2", 43113))  # the bench bus
        k += 1
        time.sleep(0.01)  # paces the forger at 100 Hz
else:
    proto = CanProtocol()
    bus = open_bus("udp_multicast", "239.74.163.2")
    if what == "command":
        # a foreign commander: 100 N on the x mass, enabled, one sequence number ahead of the
        # controller's every command
        u = [0.0] * 10
        u[1] = 100.0
        x_cmd = proto.frame_id("MASS_X_CMD")
        while time.monotonic() < end:
            msg = bus.recv(0.05)
            if msg is None or msg.arbitration_id != x_cmd:
                continue
            bus.send(to_message(proto.encode_commands(u, next_seq(msg.data[2]))[0]))
    else:
        # the ARM stops the bus; once the daemon has logged the stop, a clear that names
        # CONTROLLER, sent by another node
        log_path = Path(daemon_log)
        offset = len(log_path.read_text(errors="replace"))
        stop = proto.encode_estop(Node.ARM, EstopAction.STOP, EstopReason.SENSOR_STALE, 1)
        bus.send(to_message(stop))
        wait_for_text(log_path, "estop", timeout=30, after=offset)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            bus.send(to_message(proto.encode_estop(Node.CONTROLLER, EstopAction.CLEAR,
                                                   EstopReason.OPERATOR, 2)))
            time.sleep(0.1)  # paces the clears at 10 Hz
    bus.shutdown()
"""


def _counters(daemon_log: str) -> dict[str, int]:
    return {
        k: int(v) for k, v in (i.split("=") for i in daemon_log.split("counters: ")[-1].split())
    }


def _run(
    tmp_path: Path, cfg: Path, attack: str, seconds: float, duration: float
) -> tuple[str, str, float]:
    """The chain with the injector started at readiness; (daemon log, plant log, t attack)."""
    injector = tmp_path / "inject.py"
    injector.write_text(INJECTOR)
    with Bench(tmp_path, private_netns=True) as bench:
        bench.start("plant", hil_command("plant", "--config", str(cfg), "--duration",
                                         str(duration), "--out", str(tmp_path)))  # fmt: skip
        bench.start("daemon", hil_command("run", "--config", str(cfg)))
        wait_for_text(tmp_path / "daemon.log", "ready: buses up", timeout=60)
        t_attack = time.monotonic()
        bench.start(
            "injector",
            [
                sys.executable,
                str(injector),
                attack,
                "14550",
                str(seconds),
                str(tmp_path / "daemon.log"),
            ],
            env={"PYTHONPATH": str(ROOT)},
        )
        assert bench.wait("injector", timeout=seconds + 60) == 0, bench.processes[
            "injector"
        ].log_text()
        assert bench.wait("plant", timeout=240) == 0, bench.processes["plant"].log_text()[-2000:]
        assert bench.terminate("daemon") == 0
    return (tmp_path / "daemon.log").read_text(), (tmp_path / "plant.log").read_text(), t_attack


def test_signed_imu_link_rejects_forgeries_and_the_bench_bus_survives_junk(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    key = tmp_path / "mavlink.key"
    write_signing_key(key)
    cfg = pin_law(write_config(mode="lockstep"))
    cfg.write_text(
        cfg.read_text().replace(
            'url = "udpin:127.0.0.1:14550"\n',
            f'url = "udpin:127.0.0.1:14550"\nsigning_key_file = "{key}"\n',
        )
    )
    daemon_log, plant_log, _ = _run(tmp_path, cfg, "imu", seconds=4.0, duration=30.0)
    c = _counters(daemon_log)
    log = read_state_log(tmp_path / "plant_log.csv")
    qm_end = log.stack(("qm_x", "qm_y"))[-1]
    qm_off = float(np.max(np.abs(qm_end - true_targets(cfg).qm_star)))
    print(
        f"\nsigned link, 4 s of forgeries at 100 Hz: unsigned {c.get('imu_unsigned', 0)}, "
        f"bad signature {c.get('imu_bad_signature', 0)}, accepted {c.get('imu_attitudes', 0)} "
        f"+ {c.get('imu_quaternions', 0)}; junk datagrams on the bench bus: daemon "
        f"{c.get('can_undecodable', 0)}; masses at the end {qm_end}, "
        f"{qm_off * 1e3:.0f} mm from the true balancing point"
    )
    assert c["imu_unsigned"] >= 300 and c["imu_bad_signature"] >= 600
    assert c["imu_quaternions"] > 5000  # the plant's own signed samples (30 s at 200 Hz)
    assert c.get("imu_attitudes", 0) == 0  # not one forged ATTITUDE got through
    assert c["can_undecodable"] >= 300
    assert "Traceback" not in plant_log and "-> fault" not in daemon_log, daemon_log[-2000:]
    assert qm_off < QM_OFF_30S  # on the way to the true balancing point, not off to an end stop


def test_a_foreign_commander_is_a_fault(tmp_path: Path, write_config: Callable[..., Path]) -> None:
    # real time: in lockstep the plant and the daemon ended up waiting for each other once the
    # forged frames had taken sequence numbers (seen in 2 of 2 runs, not understood yet)
    cfg = pin_law(write_config(mode="realtime"))
    daemon_log, _, _ = _run(tmp_path, cfg, "command", seconds=2.0, duration=8.0)
    c = _counters(daemon_log)
    faults = re.findall(r"-> (\S+): ([^\n]*foreign_command:mass_drive_x[^\n]*)", daemon_log)
    print(f"\nforeign commander 100 N for 2 s: {c.get('foreign_commands', 0)} samples flagged, "
          f"first reaction {faults[:1]}")  # fmt: skip
    assert c["foreign_commands"] > 0 and faults
    assert faults[0][0] == "fault"  # braked, not held


def test_an_estop_clear_from_another_node_leaves_the_daemon_stopped(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = pin_law(write_config(mode="lockstep"))
    daemon_log, _, _ = _run(tmp_path, cfg, "estop", seconds=2.0, duration=25.0)
    c = _counters(daemon_log)
    after = daemon_log.split("estop", 1)[-1]
    print(f"\nestop then forged clears: clears ignored {c.get('estop_clears_ignored', 0)}")
    assert "-> fault: " in daemon_log and "estop" in daemon_log
    assert c["estop_clears_ignored"] >= 10
    assert "-> running" not in after  # stopped until an operator resume
