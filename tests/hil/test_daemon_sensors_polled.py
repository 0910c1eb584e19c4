"""The daemon's inputs read without threads: the loop's own `poll` opens and reads."""

from __future__ import annotations

import threading
import time

import can
import numpy as np

from drivers.can.message import to_messages
from drivers.can.protocol import CanProtocol
from drivers.mavlink.link import ImuSender, ReceiverConfig
from hil.daemon.can_link import CanSettings
from hil.daemon.sensors import SensorHub


def wait(hub: SensorHub, done: object, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:  # type: ignore[operator]
        hub.wait_for_change(hub.version, 0.05)
    assert done(), "not within the timeout"  # type: ignore[operator]


def test_the_loop_reads_can_and_the_imu_itself_with_no_reader_thread() -> None:
    proto = CanProtocol()
    hub = SensorHub(
        proto,
        CanSettings("virtual", "polled-hub", None, False),
        ReceiverConfig("udpin:127.0.0.1:0", heartbeat_interval_s=None),
    )
    threads = threading.active_count()
    try:
        wait(hub, lambda: hub.view().can_open and hub.view().imu_open)  # poll opened both
        assert threading.active_count() == threads  # and started no thread
        port = hub.imu.receiver.local_address[1]  # type: ignore[union-attr,index]
        qm, qr = np.array([0.1, -0.2]), np.linspace(-0.3, 0.3, 7)
        frames = proto.encode_feedback(
            qm, np.zeros(2), np.zeros(2), qr, np.zeros(7), np.zeros(7), 7
        )
        with can.Bus(interface="virtual", channel="polled-hub") as bus:
            for f in to_messages(frames):
                bus.send(f)
            wait(hub, lambda: hub.view().feedback is not None)
        fb = hub.view().feedback
        assert fb is not None and fb.seq == 7
        np.testing.assert_allclose(fb.qm, qm, atol=1e-3)
        np.testing.assert_allclose(fb.qr, qr, atol=1e-3)
        assert hub.frame_seen(7) is not None and hub.frame_seen(8) is None
        with ImuSender(f"udpout:127.0.0.1:{port}") as tx:
            tx.send_attitude(1000, (0.02, -0.01, 0.5), (0.0, 0.0, 0.0))
            wait(hub, lambda: hub.view().imu is not None)
        imu = hub.view().imu
        assert imu is not None and imu.time_boot_s == 1.0
        assert threading.active_count() == threads
    finally:
        hub.stop()


def test_the_real_time_wait_ends_when_the_sample_set_is_complete() -> None:
    """`wait_for_sample_set` reads the sockets itself and returns True once a new IMU sample
    and a new feedback set are both in (False at its timeout); after `sample_set_used` it
    waits for a newer set."""
    proto = CanProtocol()
    hub = SensorHub(
        proto,
        CanSettings("virtual", "polled-set", None, False),
        ReceiverConfig("udpin:127.0.0.1:0", heartbeat_interval_s=None),
    )
    try:
        wait(hub, lambda: hub.view().can_open and hub.view().imu_open)
        assert not hub.wait_for_sample_set(0.02)  # nothing yet: False at the timeout
        port = hub.imu.receiver.local_address[1]  # type: ignore[union-attr,index]
        z2, z7 = np.zeros(2), np.zeros(7)
        with (
            can.Bus(interface="virtual", channel="polled-set") as bus,
            ImuSender(f"udpout:127.0.0.1:{port}") as tx,
        ):
            for f in to_messages(proto.encode_feedback(z2, z2, z2, z7, z7, z7, 1)):
                bus.send(f)
            assert not hub.wait_for_sample_set(0.05)  # the feedback alone is not a set
            tx.send_attitude(1000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            assert hub.wait_for_sample_set(5.0)  # True: it came back on the set (not timed out)
            hub.sample_set_used(hub.view())
            assert not hub.wait_for_sample_set(0.02)  # used: a newer one is waited for
            tx.send_attitude(1005, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            assert not hub.wait_for_sample_set(0.05)  # a new IMU sample, the old feedback
            for f in to_messages(proto.encode_feedback(z2, z2, z2, z7, z7, z7, 2)):
                bus.send(f)
            assert hub.wait_for_sample_set(5.0)
    finally:
        hub.stop()
