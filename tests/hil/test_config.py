"""The typed configuration: the documented example is the defaults; errors name the field."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import msgspec
import numpy as np
import pytest

from controller.damping import OutputGains
from controller.tuning import default_output_gains
from description.errors import DescriptionError
from description.params import SystemParams
from hil.config import DEFAULT_LAW_GAINS, Config, as_dict, config_from_mapping, load_config
from hil.daemon.factory import output_gains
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
        (
            {"controller": {"rate_hz": "fast"}},
            r"controller.rate_hz must be a number in \[1, 2000\] Hz, got 'fast'",
        ),
        ({"controller": {"speed": 1}}, r"controller.speed: unknown key"),
        ({"controller": {"qr_des": [0, 0, 0]}}, r"controller.qr_des must have 7 entries"),
        (
            {"controller": {"qr_des": [0, 3.0, 0, 0, 0, 0, 0]}},
            r"controller.qr_des\[1\] = 3 rad is outside",
        ),
        (
            {"gains": {"proposed": {"K_c": -4}}},
            r"gains.proposed.K_c must be in \(0, 1000000\], got -4",
        ),
        ({"gains": {"proposed": {"Kc": 4}}}, r"gains.proposed.Kc: not a gain of law 'proposed'"),
        ({"gains": {"D_r": [1, 2]}}, r"gains.D_r must have 7 entries"),
        ({"model": {"mass_x": 0}}, r"model.mass_x must be in \(0, 10000\] kg, got 0"),
        ({"model": {"plant": {"wire_lenght": 9}}}, r"model.plant.wire_lenght: unknown key"),
        (
            {"plant": {"mode": "turbo"}},
            r"plant.mode must be one of 'lockstep', 'realtime', got 'turbo'",
        ),
        (
            {"safety": {"imu_timeout_s": 0}},
            r"safety.imu_timeout_s must be in \[0.005, 1\] s, got 0",
        ),
        (
            {"telemetry": {"commands_enabled": True}},
            r"telemetry.command_secret must be at least 16",
        ),
        (
            {"telemetry": {"listen": ["127.0.0.1"]}},
            r"telemetry.listen\[0\] must match `/` \(zenoh endpoints",
        ),
        ({"mavlink": {"imu_system": 300}}, r"mavlink.imu_system must be in \[1, 255\], got 300"),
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


def _keys(table: object) -> object:
    """The key tree of a TOML table (values replaced by None)."""
    if isinstance(table, dict):
        return {k: _keys(v) for k, v in table.items()}
    return None


def test_as_dict_has_exactly_the_tables_and_keys_of_the_example() -> None:
    with EXAMPLE.open("rb") as fh:
        example = tomllib.load(fh)
    published = as_dict(load_config(EXAMPLE))
    assert _keys(published) == _keys(example)
    assert published == example  # the example shows every default, so the values agree too
    assert json.loads(json.dumps(published)) == published  # plain builtins


def test_as_dict_loads_back_to_the_same_config() -> None:
    cfg = config_from_mapping(
        {
            "model": {"wire_length": 9.0, "plant": {"mass_x": 11.0}},
            "gains": {"pfl": {"K_phi": 4000}},
        }
    )
    data = as_dict(cfg)
    assert data["model"]["plant"] == {"mass_x": 11.0}
    assert data["gains"]["pfl"] == {"D_phi": 6340.0, "K_phi": 4000.0}
    assert config_from_mapping(data) == cfg


def test_the_law_gain_defaults_have_one_source() -> None:
    cfg = Config()
    assert cfg.law_gains == DEFAULT_LAW_GAINS
    og = output_gains(cfg)
    assert (og.D_gamma, og.K_gamma) == (2.0, 1.0)  # yaw at 1 rad/s, critically damped
    assert list(og.D_r) == [2.0, 2.0, 10.0, 10.0, 10.0, 10.0, 10.0]  # joints 3-7 at 5 rad/s
    assert list(og.K_r) == [1.0, 1.0, 25.0, 25.0, 25.0, 25.0, 25.0]
    tuned = default_output_gains()
    assert np.array_equal(tuned.D_r, og.D_r) and np.array_equal(tuned.K_r, og.K_r)
    assert np.array_equal(OutputGains().K_r, og.K_r)


@pytest.mark.parametrize(
    ("model", "message"),
    [
        ({"arm_link_masses": 3}, "model.arm_link_masses must be a list of 7 numbers, got 3"),
        ({"platform_size": [1, 1]}, "model.platform_size must have 3 entries, got 2"),
        ({"wire_length": [10.0]}, "model.wire_length must be a number in (0, 100] m, got [10.0]"),
        ({"arm_joint_limits": [4.0] * 7}, "model.arm_joint_limits[0] must be in (0, 3.14159] rad"),
        ({"arm_armature": [0.1] * 6 + [-1]}, "model.arm_armature[6] must be in [0, 1000] kg m^2"),
        ({"plant": {"mass_x": "heavy"}}, "model.plant.mass_x must be a number in (0, 10000] kg"),
    ],
)
def test_bad_model_is_one_line(model: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_mapping({"model": model})
    assert str(info.value).startswith(message) and "\n" not in str(info.value)


def test_system_params_built_in_code_are_held_to_the_schema() -> None:
    assert SystemParams(wire_length=8.0).wire_length == 8.0
    with pytest.raises(DescriptionError, match=r"model.mass_x: Expected `float` > 0.0"):
        SystemParams(mass_x=-1.0)
    with pytest.raises(DescriptionError, match=r"model.arm_mount_depth: Expected `float` >= 0"):
        msgspec.structs.replace(SystemParams(), arm_mount_depth=-0.1)
    with pytest.raises(DescriptionError, match=r"model: Object contains unknown field `mass`"):
        SystemParams.from_mapping({"mass": 1.0})
