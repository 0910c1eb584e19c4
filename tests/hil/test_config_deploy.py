"""The shipped deployment configuration loads, and signs the IMU link."""

from __future__ import annotations

from pathlib import Path

from hil.config import load_config

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "config.toml"


def test_the_deployment_config_loads_with_signing_on() -> None:
    cfg = load_config(DEPLOY)
    assert cfg.mavlink.signing_key_file == "/etc/pendulum-hil/mavlink.key"
    assert (cfg.mavlink.imu_system, cfg.mavlink.imu_component) == (1, 200)
    assert cfg.can.interface == "socketcan" and cfg.can.channel == "can0"
