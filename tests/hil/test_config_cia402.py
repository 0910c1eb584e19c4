"""The [can] profile switch and the [can.cia402] table."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.config import CIA402_DRIVES, config_from_mapping, load_config
from hil.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def test_the_dbc_profile_stays_the_default() -> None:
    cfg = load_config(None)
    assert cfg.can.profile == "pendulum-hil"
    c = cfg.can.cia402
    assert (c.master_id, c.heartbeat_ms, c.consumer_ms, c.node_timeout_s) == (1, 100, 300, 0.3)
    assert [getattr(c.node_ids, n) for n in CIA402_DRIVES] == list(range(2, 12))


def test_the_cia402_example_loads_with_its_eds() -> None:
    cfg = load_config(ROOT / "config" / "cia402-example.toml")
    assert cfg.can.profile == "cia402"
    assert (ROOT / cfg.can.cia402.eds).is_file()


def test_drive_names_are_the_masters() -> None:
    from drivers.canopen.master import DRIVE_NAMES

    assert CIA402_DRIVES == DRIVE_NAMES


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"profile": "canopen"}, "can.profile must be one of 'cia402', 'pendulum-hil'"),
        (
            {"cia402": {"node_ids": {"arm_j7": 3}}},
            "can.cia402.node_ids.arm_j7 = 3 is already the node id of mass_x",
        ),
        (
            {"cia402": {"master_id": 2}},
            "can.cia402.node_ids.yaw = 2 is already the node id of master_id",
        ),
        ({"cia402": {"node_ids": {"yaw": 128}}}, "can.cia402.node_ids.yaw"),
        ({"cia402": {"node_ids": {"arm_j8": 20}}}, "can.cia402.node_ids.arm_j8"),
        ({"cia402": {"consumer_ms": 150}}, "can.cia402.consumer_ms = 150 ms is under two"),
    ],
)
def test_bad_cia402_settings_are_one_line_errors(table: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as err:
        config_from_mapping({"can": table})
    assert message in str(err.value) and "\n" not in str(err.value)
