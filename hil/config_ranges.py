"""The sane range of every numeric setting outside the control law's own [controller] gains."""

from __future__ import annotations

import math
import re
from typing import Any

import can

from drivers.mavlink.connection import parse_endpoint
from drivers.mavlink.errors import MavlinkConfigError
from hil.errors import ConfigError

#: Longest value shown in an error message [characters].
MAX_SHOWN = 80

#: ``section.key`` -> (lowest, highest) accepted value, in the key's unit (see
#: config/example.toml, where each comment repeats the range). A range is a sanity bound:
#: beyond it a setting switches a rule off or hangs the loop (e.g. a 1e300 s timeout).
RANGES: dict[str, tuple[float, float]] = {
    "controller.rate_hz": (1.0, 2000.0),  # [Hz]
    "controller.gamma_des": (-2 * math.pi, 2 * math.pi),  # [rad]
    "can.bitrate": (10_000, 8_000_000),  # [bit/s]
    "mavlink.baud": (1200, 4_000_000),  # [bit/s]
    "mavlink.imu_system": (1, 255),
    "mavlink.imu_component": (0, 255),  # 0: any
    "mavlink.source_system": (1, 255),
    "mavlink.source_component": (1, 255),
    "mavlink.max_clock_jump_s": (0.01, 60.0),
    "mavlink.max_clock_step_s": (0.001, 10.0),
    "mavlink.reboot_confirm_samples": (2, 1000),
    "safety.imu_timeout_s": (0.005, 1.0),
    "safety.feedback_timeout_s": (0.005, 1.0),
    "safety.node_heartbeat_timeout_s": (0.05, 5.0),
    "safety.max_tilt_rad": (0.01, 0.8),
    "safety.heartbeat_rate_hz": (1.0, 100.0),
    "safety.bridge_s": (0.0, 2.0),
    "safety.hold_timeout_s": (0.0, 60.0),
    "safety.stop_hold_s": (0.0, 5.0),
    "safety.hold_stiffness": (1e-3, 1e4),  # [1/s^2]
    "safety.hold_damping": (1e-3, 1e4),  # [1/s]
    "safety.feedback_rate_hz": (1.0, 10_000.0),
    "safety.imu_frozen_samples": (10, 100_000),
    "safety.fault_hold_s": (0.0, 10.0),
    "safety.max_recoveries": (1, 1000),
    "safety.recovery_window_s": (0.0, 3600.0),
    "plant.joint_damping": (0.0, 1e3),  # [N s/m, N m s/rad]
    "plant.initial_roll": (-0.8, 0.8),  # [rad]
    "plant.initial_pitch": (-0.8, 0.8),  # [rad]
    "plant.imu_rate_hz": (1.0, 2000.0),
    "plant.imu_noise_rad": (0.0, 0.1),
    "plant.imu_rate_noise_rad_s": (0.0, 1.0),
    "plant.imu_bias_rad": (-0.5, 0.5),  # each entry
    "plant.imu_latency_s": (0.0, 1.0),
    "plant.imu_seed": (0, 2**32 - 1),
    "plant.feedback_rate_hz": (1.0, 2000.0),
    "plant.heartbeat_rate_hz": (1.0, 100.0),
    "plant.command_timeout_s": (0.001, 1.0),  # and at least 3 control periods
    "plant.lockstep_resend_s": (0.001, 10.0),
    "plant.log_decimation": (1, 1_000_000),
    "telemetry.state_rate_hz": (0.1, 1000.0),
    "telemetry.timing_rate_hz": (0.01, 100.0),
    "telemetry.status_rate_hz": (0.01, 100.0),
    "telemetry.queue_size": (1, 1_000_000),
    "telemetry.command_rate_limit_hz": (0.01, 100.0),
}

#: Longest text settings [characters].
MAX_TEXT = {
    "can.channel": 256,
    "mavlink.url": 4096,
    "mavlink.signing_key_file": 4096,
    "mavlink.imu_peer": 260,
    "plant.mavlink_url": 4096,
    "telemetry.platform_id": 64,
}

_PEER = re.compile(r"^[0-9A-Za-z.:\[\]-]*$")


def show(value: Any) -> str:
    """``repr(value)``, cut to `MAX_SHOWN` characters (``...`` marks a cut)."""
    text = repr(value)
    return text if len(text) <= MAX_SHOWN else text[: MAX_SHOWN - 3] + "..."


def _check_range(where: str, value: Any, lo: float, hi: float) -> None:
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi):
            raise ConfigError(f"{where} must be in [{lo:g}, {hi:g}], got {show(v)}")


def check_ranges(cfg: Any) -> None:
    """Raise `ConfigError` (naming the field) for any setting outside its sane range.

    Also checks what can be known without opening anything: the python-can interface name,
    the MAVLink connection strings, the IMU peer filter, the plant's command timeout against
    the control period.
    """
    for where, (lo, hi) in RANGES.items():
        section, key = where.split(".")
        _check_range(where, getattr(getattr(cfg, section), key), lo, hi)
    for where, longest in MAX_TEXT.items():
        section, key = where.split(".")
        text = getattr(getattr(cfg, section), key)
        if len(text) > longest:
            raise ConfigError(f"{where} is longer than {longest} characters: {show(text)}")
    interface = cfg.can.interface
    if interface not in can.VALID_INTERFACES:
        raise ConfigError(
            f"can.interface: unknown python-can interface {show(interface)} (python-can knows "
            f"{', '.join(sorted(can.VALID_INTERFACES)[:12])}, ...)"
        )
    urls = (("mavlink.url", cfg.mavlink.url), ("plant.mavlink_url", cfg.plant.mavlink_url))
    for where, url in urls:
        try:
            parse_endpoint(url, cfg.mavlink.baud)
        except MavlinkConfigError as exc:
            raise ConfigError(f"{where}: {_cut(str(exc))}") from None
    if not _PEER.match(cfg.mavlink.imu_peer):
        raise ConfigError(
            f"mavlink.imu_peer must be empty, HOST or HOST:PORT, got {show(cfg.mavlink.imu_peer)}"
        )
    p = cfg.plant
    if p.command_timeout_s < 3 * cfg.period:
        raise ConfigError(
            f"plant.command_timeout_s = {p.command_timeout_s:g} s is under 3 control periods "
            f"({3 * cfg.period:g} s)"
        )


def _cut(text: str, longest: int = 200) -> str:
    return text if len(text) <= longest else text[: longest - 3] + "..."
