"""Helpers of the end-to-end tests: bench configs and the private-namespace requirement."""

from __future__ import annotations

import socket
from collections.abc import Callable
from pathlib import Path

import pytest

from hil.desk.chain import Bench
from hil.desk.netns import netns_available


@pytest.fixture(scope="session")
def netns_ok() -> None:
    """Skip unless a private network namespace can be made (udp_multicast must not leave it)."""
    if not netns_available():
        pytest.skip("cannot make a private network namespace here (needs unshare -n, nsenter)")


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bench_config(
    mode: str,
    interface: str = "udp_multicast",
    channel: str = "239.74.163.2",
    mavlink_port: int = 14550,
    zenoh_port: int = 7447,
    telemetry: bool = False,
    extra: str = "",
    law: str = "proposed",
    plant_extra: str = "",
) -> str:
    """A chain configuration: both ends on the same bus, IMU on 127.0.0.1.

    The chain tests run the paper's `proposed` law unless told otherwise: their bounds are the
    reproduction's (the robust law, the default of `hil run`, has its own chain test).
    `extra` is appended after the last table, `plant_extra` goes into [plant].
    """
    return f"""
[controller]
law = "{law}"
timing = "{mode}"
[can]
interface = "{interface}"
channel = "{channel}"
[mavlink]
url = "udpin:127.0.0.1:{mavlink_port}"
[plant]
mode = "{mode}"
mavlink_url = "udpout:127.0.0.1:{mavlink_port}"
imu_message = "quaternion"
{plant_extra}
[telemetry]
enabled = {"true" if telemetry else "false"}
listen = ["tcp/127.0.0.1:{zenoh_port}"]
{extra}
"""


@pytest.fixture
def write_config(tmp_path: Path) -> Callable[..., Path]:
    def write(**kwargs: object) -> Path:
        path = tmp_path / "bench.toml"
        path.write_text(bench_config(**kwargs))  # type: ignore[arg-type]
        return path

    return write


def run_chain(
    cfg: Path, out: Path, duration: float, wall_limit: float, private_netns: bool = True
) -> None:
    """Plant and daemon as processes for `duration` simulated seconds; both must end with 0."""
    with Bench(out, private_netns=private_netns) as bench:
        bench.start_chain(cfg, duration, out)
        rc = bench.wait("plant", timeout=wall_limit)
        assert rc == 0, bench.processes["plant"].log_text()[-2000:]
        assert bench.terminate("daemon") == 0, bench.processes["daemon"].log_text()[-2000:]
