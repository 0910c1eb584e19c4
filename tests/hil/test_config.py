"""The typed configuration: the documented example is the defaults; errors name the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.config import Config, config_from_mapping, load_config
from hil.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.toml"


def test_example_config_is_exactly_the_defaults() -> None:
    assert load_config(EXAMPLE) == load_config(None) == Config()


def test_plant_model_overrides_only_what_it_lists() -> None:
    cfg = config_from_mapping({"model": {"wire_length": 9.0, "plant": {"mass_x": 11.0}}})
    assert cfg.model.wire_length == 9.0 and cfg.model.mass_x == 10.0
    assert cfg.plant_model.wire_length == 9.0 and cfg.plant_model.mass_x == 11.0


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"controller": {"law": "lqr"}}, r"controller.law: unknown law 'lqr'"),
        (
            {"controller": {"rate_hz": 300.0}},
            r"controller.rate_hz = 300: the period must be an integer",
        ),
        ({"controller": {"rate_hz": "fast"}}, r"controller.rate_hz must be a number"),
        ({"controller": {"speed": 1}}, r"controller.speed: unknown key"),
        ({"controller": {"qr_des": [0, 0, 0]}}, r"controller.qr_des must have 7 entries"),
        (
            {"controller": {"qr_des": [0, 3.0, 0, 0, 0, 0, 0]}},
            r"controller.qr_des\[1\] = 3 rad is outside",
        ),
        ({"gains": {"proposed": {"K_c": -4}}}, r"gains.proposed.K_c must be positive"),
        ({"gains": {"proposed": {"Kc": 4}}}, r"gains.proposed.Kc: not a gain of law 'proposed'"),
        ({"gains": {"D_r": [1, 2]}}, r"gains.D_r must have 7 entries"),
        ({"model": {"mass_x": 0}}, r"model.mass_x must be a positive finite number"),
        ({"model": {"plant": {"wire_lenght": 9}}}, r"model.plant: unknown key 'wire_lenght'"),
        ({"plant": {"mode": "turbo"}}, r"plant.mode must be one of 'realtime', 'lockstep'"),
        ({"safety": {"imu_timeout_s": 0}}, r"safety.imu_timeout_s must be positive"),
        (
            {"telemetry": {"commands_enabled": True}},
            r"telemetry.command_secret must be at least 16",
        ),
        (
            {"telemetry": {"listen": ["127.0.0.1"]}},
            r"telemetry.listen\[0\] = '127.0.0.1' is not a zenoh",
        ),
        ({"mavlink": {"imu_system": 300}}, r"mavlink.imu_system must be 0..255"),
        ({"cam": {}}, r"cam: unknown section"),
    ],
)
def test_bad_config_names_the_field(data: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        config_from_mapping(data)


def test_file_errors_are_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller\nlaw = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML") as info:
        load_config(bad)
    assert "\n" not in str(info.value)
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "missing.toml")
