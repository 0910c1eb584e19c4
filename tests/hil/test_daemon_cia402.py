"""The daemon on the CiA 402 profile: its hub against the emulated drives (start-up, the
period's frames, the feedback sample, the master's faults, quick stop) and its one-line
start-up errors."""

from __future__ import annotations

import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from drivers.can.frames import NodeState
from drivers.can.protocol import CanProtocol
from drivers.canopen import profile as cp
from drivers.canopen.profile import Cia402State
from hil.config import CIA402_DRIVES, config_from_mapping
from hil.daemon.cia402 import Cia402Hub
from hil.daemon.sensors import SensorHub, sensor_hub
from hil.desk.chain import hil_command
from hil.errors import HilError
from sim_bridge.cia402_nodes import Cia402Drives

IDS = {name: 2 + k for k, name in enumerate(CIA402_DRIVES)}


def _cfg(channel: str, **cia402: object):  # type: ignore[no-untyped-def]
    return config_from_mapping(
        {
            "can": {
                "profile": "cia402",
                "interface": "virtual",
                "channel": channel,
                "cia402": {"startup_timeout_s": 0.2, **cia402},
            },
            "mavlink": {"url": "udpin:127.0.0.1:14996"},
        }
    )


class Drives:
    """The emulated drives on a virtual bus, served by a thread; positions 0.1 (index + 1)."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.drives = Cia402Drives(IDS)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _send(self, frames: list[tuple[int, bytes]]) -> None:
        for cob, data in frames:
            self.bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))

    def _run(self) -> None:
        q = 0.1 * (np.arange(10) + 1)
        while not self._stop.is_set():
            msg = self.bus.recv(0.002)
            now = time.monotonic()
            if msg is not None and self.drives.feed(msg.arbitration_id, bytes(msg.data), now):
                self._send(
                    self.drives.tpdos(q.tolist(), (-q).tolist(), self.drives.output().tolist())
                )
            self.drives.check(now)
            self._send(self.drives.take_outbox())
            self._send(self.drives.heartbeats(now, 0.05))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.bus.shutdown()


@pytest.fixture
def drives() -> Iterator[Drives]:
    d = Drives("daemon-cia402")
    yield d
    d.close()


def _until(hub: SensorHub, done, timeout: float = 2.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < deadline
        hub.poll(0.005)


def test_the_hub_starts_the_drives_and_reads_their_tpdos_as_feedback(drives: Drives) -> None:
    hub = sensor_hub(_cfg("daemon-cia402"), CanProtocol())
    try:
        assert isinstance(hub, Cia402Hub) and not hub.resends_commands
        assert all(d.state == Cia402State.SWITCHED_ON for d in drives.drives.drives)
        # the endpoint opens with a first, disabled SYNC: its TPDOs are the first sample
        _until(hub, lambda: hub.view().feedback is not None)
        fb = hub.view().feedback
        assert fb is not None and fb.seq == 1
        np.testing.assert_allclose(fb.qm, [0.2, 0.3], atol=1e-6)
        np.testing.assert_allclose(fb.qr, 0.1 * np.arange(4, 11), atol=1e-6)
        np.testing.assert_allclose(fb.qm_dot, [-0.2, -0.3], atol=1e-6)
        assert hub.view().node_seen == {}  # the master names lost drives itself
        # enabled commands: RPDOs + SYNC enable the drives and apply the torques
        u = np.array([0.1, 20.0, -20.0, 1, 2, 3, 4, 5, 6, 7.0])
        for k in range(2, 6):
            frames = hub.command_frames(u, 0, True)
            assert len(frames) == 11 and frames[-1] == (cp.SYNC_ID, b"")
            assert hub.send(frames)
            _until(hub, lambda k=k: (f := hub.view().feedback) is not None and f.seq == k)
        assert all(d.state == Cia402State.OPERATION_ENABLED for d in drives.drives.drives)
        np.testing.assert_allclose(drives.drives.output(), u, atol=1e-9)
        fb = hub.view().feedback
        assert fb is not None
        np.testing.assert_allclose(fb.qm_force, [20.0, -20.0], atol=0.01)
        # the drives' heartbeats on the loop's endpoint: the start-up's stamps age out of it
        _until(hub, lambda: hub.drive_faults(time.monotonic()) == [])
        # a drive's EMCY is a named fault of the decision
        drives.drives.emcy("mass_y", 0x3210)
        _until(hub, lambda: "drive_emcy:mass_y" in hub.drive_faults(time.monotonic()))
        # the controlled stop: quick stop, the drives switch on disabled (brakes hold)
        assert hub.send(hub.stop_frames(0))
        _until(
            hub,
            lambda: all(
                d.state == Cia402State.SWITCH_ON_DISABLED
                for d in drives.drives.drives
                if d.name != "mass_y"
            ),
        )
        assert drives.drives.brakes()[1:].all()
        hb = hub.heartbeat_frame(next(iter(NodeState)), 0)
        assert hb == (0x701, bytes([cp.NMT_OPERATIONAL]))
    finally:
        hub.stop()


def test_a_drive_that_is_not_on_the_bus_is_one_line() -> None:
    with pytest.raises(HilError) as err:
        sensor_hub(_cfg("daemon-cia402-empty"), CanProtocol())
    message = str(err.value)
    assert message.startswith("CiA 402 start-up: drive yaw (node 2): no boot-up within 0.2 s")
    assert "\n" not in message


def test_hil_run_refuses_a_bad_eds_with_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.eds"
    bad.write_text("[FileInfo]\nFileName=bad.eds\n")
    cfg = tmp_path / "cia402.toml"
    cfg.write_text(
        f'[can]\nprofile = "cia402"\ninterface = "virtual"\nchannel = "x"\n'
        f'[can.cia402]\neds = "{bad}"\n'
    )
    proc = subprocess.run(
        hil_command("run", "--config", str(cfg), "--no-telemetry"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("hil: error: can.cia402: ") and "bad.eds" in last
