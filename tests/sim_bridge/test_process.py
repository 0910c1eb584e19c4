"""The plant process's lean paths: the truth log in blocks, the drives' brake mask by identity,
a received burst fed at once, and a real-time plant that falls behind saying so."""

from __future__ import annotations

import logging
import time
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest

from description.params import SystemParams
from description.state_log import (
    LOG_COLUMNS,
    LOG_EXTRA,
    LOG_Q,
    LOG_QDOT,
    LOG_U,
    LOG_XC,
    StateLogWriter,
    read_state_log,
    write_state_rows,
)
from drivers.can.frames import Node, NodeState
from drivers.can.message import to_messages
from drivers.can.protocol import CanProtocol
from sim_bridge.drive_nodes import DriveNodes
from sim_bridge.process import PlantProcess, PlantSettings


def _rows(n: int) -> np.ndarray:
    rng = np.random.default_rng(7)
    rows = rng.normal(size=(n, len(LOG_COLUMNS) + 1)) * 10.0 ** rng.integers(-12, 4, (n, 38))
    rows[:, 0] = np.arange(n) * 0.005
    rows[:, -1] = rng.integers(0, 1024, n)
    rows[2, 5], rows[3, 6] = -0.0, np.nan
    return rows


@pytest.mark.parametrize(("block", "every"), [(1, 1), (7, 1), (7, 3), (4096, 2)])
def test_a_log_in_blocks_is_the_row_writers_text(tmp_path: Path, block: int, every: int) -> None:
    rows = _rows(53)
    writer = StateLogWriter(
        tmp_path / "rows.csv", decimation=every, extra_columns=("brakes",), block_rows=block
    )
    with closing(writer):
        for r in rows:
            row = writer.next_row()
            if row is not None:  # filled in place, part by part
                row[0] = r[0]
                row[LOG_Q], row[LOG_XC], row[LOG_QDOT] = r[LOG_Q], r[LOG_XC], r[LOG_QDOT]
                row[LOG_U], row[LOG_EXTRA] = r[LOG_U], r[LOG_EXTRA]
    n = write_state_rows(tmp_path / "whole.csv", rows, every, extra_columns=("brakes",))
    assert n == writer.rows == len(range(0, 53, every))
    assert (tmp_path / "rows.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()


def test_a_flushed_block_log_has_every_row_so_far(tmp_path: Path) -> None:
    writer = StateLogWriter(tmp_path / "log.csv", block_rows=100)
    for k in range(30):
        writer.write(k * 0.005, np.full(12, k), np.zeros(12), np.zeros(2), np.zeros(10))
    writer.flush()
    log = read_state_log(tmp_path / "log.csv")
    assert len(log) == 30 and log["q7"][-1] == 29.0
    writer.close()
    writer.close()  # idempotent
    assert len(read_state_log(tmp_path / "log.csv")) == 30
    with pytest.raises(ValueError, match="at least one row, got 0"):
        StateLogWriter(tmp_path / "bad.csv", block_rows=0)
    with (
        closing(StateLogWriter(tmp_path / "x.csv", extra_columns=("brakes",))) as w,
        pytest.raises(ValueError, match="1 extra log values expected, got 0"),
    ):
        w.write(0.0, np.zeros(12), np.zeros(12), np.zeros(2), np.zeros(10))


def test_the_brake_mask_is_one_read_only_object_until_the_brakes_change() -> None:
    proto = CanProtocol()
    nodes = DriveNodes(proto, command_timeout=0.1, controller_timeout=0.3, heartbeat_period=0.1)
    idle = nodes.brakes()
    assert idle.tolist() == [False] + [True] * 9 and not idle.flags.writeable
    hb = proto.encode_heartbeat(Node.CONTROLLER, NodeState.OPERATIONAL, 0)
    done = nodes.feed_all(to_messages([hb, *proto.encode_commands(np.ones(10), 0)]), 0.0)
    assert done is not None and done.seq == 0 and nodes.counters.controller_heartbeats == 1
    nodes.output(0.0)
    released = nodes.brakes()
    assert released is not idle and not released.any()
    nodes.output(0.05)
    assert nodes.brakes() is released  # still operational: the same object
    nodes.output(0.2)  # the command timed out: braked again
    assert nodes.brakes() is not released and nodes.brakes().tolist() == idle.tolist()
    # the yaw ESC alone not enabled: the brakes (masses, arm) stay released
    u = np.ones(10)
    frames = proto.encode_commands(u, 1)
    yaw = proto.frame_id("YAW_CMD")
    disabled_yaw = [f for f in proto.encode_commands(u, 1, enable=False) if f[0] == yaw]
    others = [f for f in frames if f[0] != yaw]
    assert nodes.feed_all(to_messages([*others, *disabled_yaw]), 0.3) is not None
    out = nodes.output(0.3)
    assert out[0] == 0.0 and out[1:].tolist() == [1.0] * 9 and not nodes.brakes().any()


def test_a_real_time_plant_that_falls_behind_at_1_khz_says_so(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    settings = PlantSettings(
        params=SystemParams(),
        period=0.001,
        mode="realtime",
        duration=0.06,
        can_interface="virtual",
        can_channel="test-process-1khz",
        mavlink_url="udpout:127.0.0.1:14998",
        imu_rate_hz=1000.0,
        feedback_rate_hz=1000.0,
        log_path=tmp_path / "plant_log.csv",
    )
    plant = PlantProcess(settings)
    physics = plant.plant.step

    def slow_step(n: int = 1) -> None:  # a machine where a 1 ms period takes 4 ms
        time.sleep(0.004)
        physics(n)

    monkeypatch.setattr(plant.plant, "step", slow_step)
    with caplog.at_level(logging.INFO, logger="hil.plant"):
        stats = plant.run()
    # 60 simulated periods at >= 4 ms each: most of the wall-clock periods never ran
    assert stats.steps == 60 and stats.lost_periods >= 60
    said = [r.getMessage() for r in caplog.records if "cannot keep up" in r.getMessage()]
    assert said and said[0].startswith("plant cannot keep up at 1000 Hz:")
    stopped = [r.getMessage() for r in caplog.records if r.getMessage().startswith("plant stopped")]
    assert [r.levelno for r in caplog.records if "plant stopped" in r.getMessage()] == [
        logging.WARNING  # a plant that lost periods says so at its end too
    ]
    share = 100.0 * stats.lost_periods / (stats.steps + stats.lost_periods)
    assert f"{stats.lost_periods} lost periods ({share:.2f} % of the wall clock's)" in stopped[0]
    assert len(read_state_log(tmp_path / "plant_log.csv")) == 60
