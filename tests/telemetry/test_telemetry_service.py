"""TelemetryService in one process: decimation, drop counting, events, queryables, start/close."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pytest
import zenoh
from msgspec.structs import replace
from telemetry_fake_loop import fake_snapshot, synthetic

from hil.config import Config, ZenohConfig, as_dict
from hil.daemon.telemetry.publisher import TelemetryService
from hil.daemon.telemetry.snapshot import CycleSnapshot, LifecycleEvent
from hil.operator.client import query, subscribe
from hil.telemetry.auth import REDACTED
from hil.telemetry.errors import TelemetryError
from hil.telemetry.keys import Keys
from hil.telemetry.messages import Config as ConfigMsg
from hil.telemetry.messages import Lifecycle, Message, State, Status, Timing
from hil.telemetry.schema import decode, decode_any
from hil.telemetry.session import open_session, tool_settings

pytestmark = pytest.mark.timeout(60)
PERIOD = 0.005
M = TypeVar("M", bound=Message)


def snapshot(k: int, t: float | None = None) -> CycleSnapshot:
    """Cycle `k` of a 200 Hz loop, with the fake plant's state."""
    return fake_snapshot(k * PERIOD if t is None else t, k, period=PERIOD)


class Listener:
    """A tool session in this process collecting every decoded message."""

    def __init__(self, port: int, platform: str = "platform1") -> None:
        self.session = open_session(tool_settings([f"tcp/127.0.0.1:{port}"]))
        self.keys = Keys(platform)
        self.lock = threading.Lock()
        self.msgs: list[Message] = []
        self.sub = subscribe(self.session, self.keys, self._on)

    def _on(self, key: str, data: bytes, t_ns: int) -> None:
        msg = decode_any(data)
        with self.lock:
            self.msgs.append(msg)

    def of(self, cls: type[M]) -> list[M]:
        with self.lock:
            return [m for m in self.msgs if isinstance(m, cls)]

    def wait(self, cond: Callable[[], bool], timeout: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return True
            time.sleep(0.01)
        return cond()

    def close(self) -> None:
        close: Any = self.session.close
        close()


def _cfg(port: int, **kw: Any) -> ZenohConfig:
    base = ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",), status_rate_hz=10.0, timing_rate_hz=10.0)
    return replace(base, **kw)


@pytest.fixture
def make(port: int) -> Iterator[Callable[..., tuple[TelemetryService, Listener]]]:
    made: list[tuple[TelemetryService, Listener]] = []

    def factory(
        status_fn: Callable[[], Mapping[str, Any]] = dict,
        config: Mapping[str, Any] | None = None,
        **kw: Any,
    ) -> tuple[TelemetryService, Listener]:
        svc = TelemetryService(
            _cfg(port, **kw), status_fn, as_dict(Config()) if config is None else config
        )
        svc.start()
        listener = Listener(port)
        made.append((svc, listener))
        # the subscription is live once a status (10 Hz) came through it
        assert listener.wait(lambda: bool(listener.of(Status)), 10.0), "no status received"
        return svc, listener

    yield factory
    for svc, listener in made:
        listener.close()
        svc.close()


def _drain(svc: TelemetryService, timeout: float = 10.0) -> None:
    """Wait until the publisher thread has handled everything handed over."""
    deadline = time.monotonic() + timeout
    while not svc.drained:
        assert time.monotonic() < deadline, "the publisher thread did not drain its queue"
        time.sleep(0.005)


def _feed(svc: TelemetryService, snaps: list[CycleSnapshot], batch: int = 25) -> None:
    """Hand cycles over faster than real time, in batches the queue can hold."""
    for i in range(0, len(snaps), batch):
        for s in snaps[i : i + batch]:
            svc.on_cycle(s)
        _drain(svc)


def _states(svc: TelemetryService, lis: Listener) -> list[State]:
    """Every state the service published, once the listener has them all (a drained stream)."""
    _drain(svc)
    n = svc.published["state"]
    assert lis.wait(lambda: len(lis.of(State)) >= n), (len(lis.of(State)), n)
    states = lis.of(State)
    assert len(states) == n
    return states


def test_state_is_decimated_on_controller_time(make: Any) -> None:
    svc, lis = make(state_rate_hz=20.0)
    _feed(svc, [snapshot(k) for k in range(400)])  # 2 s of a 200 Hz loop
    states = _states(svc, lis)
    assert [s.cycle for s in states] == list(range(0, 400, 10))
    assert [s.seq for s in states] == list(range(40))
    np.testing.assert_allclose([s.t for s in states], np.arange(40) * 0.05, atol=1e-12)
    for s in states[:5]:
        np.testing.assert_array_equal(s.q, synthetic(s.t)["q"])
    assert svc.drops == 0


def test_full_rate_when_state_rate_is_at_least_the_loop_rate(make: Any) -> None:
    svc, lis = make(state_rate_hz=200.0)
    _feed(svc, [snapshot(k) for k in range(100)])
    assert [s.cycle for s in _states(svc, lis)] == list(range(100))


def test_controller_time_going_back_restarts_the_decimation(make: Any) -> None:
    svc, lis = make(state_rate_hz=10.0)
    snaps = [snapshot(k) for k in range(60)] + [snapshot(60 + k, k * PERIOD) for k in range(60)]
    _feed(svc, snaps)
    assert [s.cycle for s in _states(svc, lis)] == [0, 20, 40, 60, 80, 100]


def test_a_stalled_publisher_thread_drops_and_counts_never_blocks_the_loop(make: Any) -> None:
    armed, entered, release = threading.Event(), threading.Event(), threading.Event()

    def status_fn() -> dict[str, Any]:
        if armed.is_set():  # once armed, the next status call stalls the publisher thread
            armed.clear()
            entered.set()
            release.wait(10.0)
        return {}

    svc, lis = make(status_fn, state_rate_hz=1000.0, queue_size=100)
    armed.set()
    assert entered.wait(5.0)
    # the loop's side returns at once while the publisher thread is stuck (the speed of that
    # call is benchmarks/telemetry_loop.py's business; here: it never waits for the thread)
    for k in range(300):
        svc.on_cycle(snapshot(k))
    for i in range(150):  # the event queue holds max(queue_size, 64) = 100
        svc.on_event(LifecycleEvent(i * 0.01, "running", "running", (), f"event {i}"))
    assert not release.is_set() and not svc.drained
    release.set()
    assert lis.wait(lambda: any(m.drops == 200 for m in lis.of(Timing)))
    assert svc.drops == 200 and svc.event_drops == 50
    assert lis.wait(lambda: len(lis.of(Lifecycle)) >= 100)
    assert [e.reason for e in lis.of(Lifecycle)] == [f"event {i}" for i in range(50, 150)]
    states = _states(svc, lis)
    assert [s.cycle for s in states] == list(range(200, 300))  # drop-oldest: newest kept
    assert lis.wait(lambda: any(m.drops == 200 for m in lis.of(Status)))


def test_lifecycle_events_are_all_published_in_order(make: Any) -> None:
    svc, lis = make()
    for i in range(50):
        svc.on_event(
            LifecycleEvent(
                i * 0.1,
                "fault" if i % 2 else "running",
                "running" if i % 2 else "fault",
                ("f",) if i % 2 else (),
                f"change {i}",
            )
        )
    assert lis.wait(lambda: len(lis.of(Lifecycle)) >= 50)
    evs = lis.of(Lifecycle)
    assert [e.reason for e in evs] == [f"change {i}" for i in range(50)]
    assert [e.seq for e in evs] == list(range(50))
    assert evs[1].faults == ["f"] and evs[1].state == "fault"


def test_status_and_config_queryables(make: Any, port: int) -> None:
    cfg = as_dict(Config())
    cfg["telemetry"]["command_secret"] = "a-very-secret-value-123"
    status = {
        "state": "running",
        "law": "pfl",
        "faults": ["rail_guard"],
        "counters": {"can_rx": 12, "bad": "x"},
        "uptime": 42.5,
        "bus": "vcan0",
    }
    svc, lis = make(lambda: status, cfg)
    svc.on_cycle(snapshot(7))
    _drain(svc)
    st = query(lis.session, lis.keys.status, Status)
    assert st is not None
    assert (st.state, st.law, st.faults, st.uptime) == ("running", "pfl", ["rail_guard"], 42.5)
    assert st.counters == {"can_rx": 12}  # a non-integer counter is left out
    assert st.detail == {"bus": "vcan0"} and st.cycle == 7
    assert st.commands_enabled is False
    replies = list(lis.session.get(lis.keys.config, timeout=2.0))
    raw = replies[0].ok.payload.to_bytes()  # type: ignore[union-attr]
    assert b"a-very-secret-value-123" not in raw
    conf = decode(raw, ConfigMsg).config
    assert conf["telemetry"]["command_secret"] == REDACTED
    assert conf["controller"]["rate_hz"] == 200.0
    assert conf["telemetry"]["platform_id"] == "platform1"
    # exactly the configuration handed over, the secret redacted: no section added or lost
    cfg["telemetry"]["command_secret"] = REDACTED
    assert conf == json.loads(json.dumps(cfg))
    assert str(replies[0].ok.encoding) == "application/msgpack;hil.config/1"  # type: ignore[union-attr]


def test_status_falls_back_on_the_latest_cycle_and_reports_a_failing_status_fn(make: Any) -> None:
    def broken() -> dict[str, Any]:
        raise RuntimeError("bus gone")

    svc, lis = make(broken)
    svc.on_cycle(snapshot(3))
    _drain(svc)
    st = query(lis.session, lis.keys.status, Status)
    assert st is not None
    assert st.state == "running" and st.law == "proposed" and st.cycle == 3
    assert st.detail == {"status_error": "RuntimeError: bus gone"}


def test_close_publishes_the_last_event(make: Any) -> None:
    svc, lis = make()
    svc.on_event(LifecycleEvent(9.0, "stopping", "running", (), "SIGTERM"))
    svc.close()
    assert lis.wait(lambda: bool(lis.of(Lifecycle)))
    assert lis.of(Lifecycle)[0].reason == "SIGTERM"
    svc.on_cycle(snapshot(1))  # after close: ignored, no error
    assert svc.take_commands() == []


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_disabled_service_opens_nothing(port: int) -> None:
    svc = TelemetryService(_cfg(port, enabled=False), dict, {})
    svc.start()
    try:
        assert not _listening(port)
        svc.on_cycle(snapshot(0))
        svc.on_event(LifecycleEvent(0.0, "running", "starting", (), ""))
        assert svc.take_commands() == [] and svc.published["state"] == 0
    finally:
        svc.close()


def test_a_taken_port_is_one_line(port: int) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        svc = TelemetryService(_cfg(port), dict, {})
        with pytest.raises(TelemetryError) as err:
            svc.start()
    msg = str(err.value)
    assert "\n" not in msg and ".rs:" not in msg
    assert f"tcp/127.0.0.1:{port}" in msg and "Address already in use" in msg


def test_no_multicast_no_gossip_in_any_session(port: int) -> None:
    from hil.telemetry.session import config_dict, zenoh_config

    for cfg in (
        _cfg(port),
        tool_settings([f"tcp/127.0.0.1:{port}"]),
        tool_settings(["tcp/192.0.2.1:7447"], mode="client"),
    ):
        d = config_dict(cfg)
        assert d["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
        zc = zenoh_config(cfg)
        assert json.loads(zc.get_json("scouting/multicast/enabled")) is False
        assert json.loads(zc.get_json("scouting/gossip/enabled")) is False
        assert json.loads(zc.get_json("mode")) == cfg.mode
    assert config_dict(_cfg(port))["listen"]["endpoints"] == [f"tcp/127.0.0.1:{port}"]
    assert config_dict(tool_settings())["listen"]["endpoints"] == []
    client = config_dict(tool_settings(["tcp/192.0.2.1:7447"], mode="client"))
    assert client["mode"] == "client" and client["listen"]["endpoints"] == []
    with pytest.raises(TelemetryError, match="client mode needs"):
        zenoh_config(ZenohConfig(mode="client", connect=()))
    with pytest.raises(TelemetryError, match="not a zenoh endpoint"):
        zenoh_config(ZenohConfig(listen=("127.0.0.1:7447",)))
    assert isinstance(zenoh_config(_cfg(port)), zenoh.Config)


@pytest.mark.e2e
def test_a_process_that_forgets_close_still_exits(port: int, tmp_path: Path) -> None:
    script = (
        "import time\n"
        "from hil.config import ZenohConfig\n"
        "from hil.daemon.telemetry.publisher import TelemetryService\n"
        f"svc = TelemetryService(ZenohConfig(listen=('tcp/127.0.0.1:{port}',),"
        " status_rate_hz=50.0), dict, {})\n"
        "svc.start()\n"
        "input()\n"
        "print('leaving', flush=True)\n"
    )
    p = subprocess.Popen(
        [sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    listener = Listener(port)
    try:
        assert listener.wait(lambda: bool(listener.of(Status)), 10.0)  # it is up and publishing
        # its main thread ends with the session open; without the at-exit close it never exits
        out, _ = p.communicate("\n", timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        listener.close()
    assert p.returncode == 0 and out == "leaving\n"
