"""The daemon's timing rules without processes: the heartbeat grid and the skipped periods."""

from __future__ import annotations

import numpy as np
from msgspec.structs import replace

from hil.config import CanConfig, Config
from hil.daemon.service import ControllerService


def _service(channel: str) -> ControllerService:
    return ControllerService(replace(Config(), can=CanConfig(interface="virtual", channel=channel)))


def test_the_heartbeat_keeps_its_grid_when_cycles_are_late() -> None:
    svc = _service("timing1")
    sent: list[float] = []
    svc.hub.send = lambda frames: sent.append(now) or True  # type: ignore[method-assign]
    rng = np.random.default_rng(3)
    now = 0.0
    while now < 10.0:  # 200 Hz cycles, each 0 to 2 ms late
        svc.writer.heartbeat(now)
        now = round(now / 0.005 + 1) * 0.005 + rng.uniform(0.0, 0.002)
    assert len(sent) == 100  # 10 Hz, not 9.6 Hz as with next = now + period
    # After a stall longer than a period the grid moves on instead of bursting.
    sent.clear()
    svc.writer.heartbeat(12.0)
    svc.writer.heartbeat(12.001)
    assert len(sent) == 1 and svc.writer.next_heartbeat == 12.1
