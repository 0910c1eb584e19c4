"""The one typed configuration object, loaded from TOML and validated at start-up.

Every error is a `ConfigError` whose one-line message names the offending field as
``section.key``. The documented example with every key is ``config/example.toml``; a missing
key takes the default written there.
"""

from __future__ import annotations

import math
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from controller.errors import ControllerError
from controller.laws import ALL_LAW_NAMES, gain_names, make_law
from description.errors import DescriptionError
from description.mjcf import PHYSICS_TIMESTEP
from description.params import SystemParams
from hil.config_ranges import check_ranges, show
from hil.errors import ConfigError
from hil.telemetry.settings import ZenohConfig as ZenohConfig  # [telemetry], physics-free
from sim_bridge.errors import PlantError
from sim_bridge.plant import steps_per_period

PAPER_QR_DES = (math.pi / 4, math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0)

#: Default gains of the four laws: the output of `hil tune` (see controller/tuning.py),
#: rounded to two significant digits.
DEFAULT_LAW_GAINS: dict[str, dict[str, float | list[float]]] = {
    "pfl": {"D_phi": 6340.0, "K_phi": 4530.0},
    "com-only": {"D_c": 250.0, "K_c": 10600.0},
    "pfl-pd": {"D_phi": 6340.0, "K_phi": 4530.0, "D_m": 6.4, "K_m": 1.4},
    "proposed": {"D": 1.9, "D_c": 130.0, "K_c": 5500.0, "D_m": 6.4, "K_m": 1.4},
    "robust": {
        "D": 1.0,
        "D_c": [70.0, 25.0],
        "K_c": 10.0,
        "D_m": 1.0,
        "K_m": 0.5,
        "tau_b": 10.0,
        "integral_ratio": 0.1,
        "integral_limit": 0.3,
        "integral_band": 3.2,
        "est_attitude_noise": 1e-3,
        "est_rate_noise": 1e-3,
        "est_accel_noise": 0.01,
        "est_disturbance_rate": 0.01,
        "accel_limit": 10.0,
        "deadband": 1e-3,
        "shaping": 1.0,
        "swing_enter": 0.05,
        "swing_exit": 0.02,
        "swing_speed": 0.01,
        "swing_omega": 3.0,
    },
}


@dataclass(frozen=True)
class ControllerConfig:
    """[controller]: which law, how fast, towards what."""

    law: str = "robust"
    rate_hz: float = 200.0
    timing: Literal["realtime", "lockstep"] = "realtime"
    use_com_form: bool = False
    gamma_des: float = 0.0
    qr_des: tuple[float, ...] = PAPER_QR_DES
    rail_guard: bool = True
    rail_margin_m: float = 0.05
    rail_brake_m_s2: float = 1.0


@dataclass(frozen=True)
class OutputGainsConfig:
    """[gains]: PD gains of yaw and arm (eq:PFL_gamma_ref, eq:PFL_qr_ref)."""

    D_gamma: float = 2.0
    K_gamma: float = 1.0
    D_r: tuple[float, ...] = (2.0, 2.0, 10.0, 10.0, 10.0, 10.0, 10.0)
    K_r: tuple[float, ...] = (1.0, 1.0, 25.0, 25.0, 25.0, 25.0, 25.0)


@dataclass(frozen=True)
class CanConfig:
    """[can]: the python-can bus. Any python-can interface; extra keys go to `can.Bus`."""

    interface: str = "socketcan"
    channel: str = "vcan0"
    bitrate: int = 1_000_000
    fd: bool = False
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class MavlinkConfig:
    """[mavlink]: the IMU link (a pymavlink connection string and its filters)."""

    url: str = "udpin:127.0.0.1:14550"
    baud: int = 57600
    imu_system: int = 1
    imu_component: int = 200
    source_system: int = 190
    source_component: int = 191
    max_clock_jump_s: float = 1.0
    max_clock_step_s: float = 0.1
    reboot_confirm_samples: int = 10
    signing_key_file: str = ""
    imu_peer: str = "127.0.0.1"


@dataclass(frozen=True)
class SafetyConfig:
    """[safety]: when the loop stops actuating."""

    imu_timeout_s: float = 0.1
    feedback_timeout_s: float = 0.1
    node_heartbeat_timeout_s: float = 0.3
    max_tilt_rad: float = 0.35
    heartbeat_rate_hz: float = 10.0
    bridge_s: float = 0.2
    hold_timeout_s: float = 10.0
    stop_hold_s: float = 0.3
    hold_stiffness: float = 25.0
    hold_damping: float = 10.0
    feedback_rate_hz: float = 200.0
    imu_frozen_samples: int = 100
    fault_hold_s: float = 0.5
    max_recoveries: int = 3
    recovery_window_s: float = 10.0


@dataclass(frozen=True)
class PlantConfig:
    """[plant]: the virtual plant (`hil plant`) and its emulated sensors."""

    mode: Literal["realtime", "lockstep"] = "realtime"
    joint_damping: float = 0.0
    initial_roll: float = 0.0
    initial_pitch: float = 0.0
    mavlink_url: str = "udpout:127.0.0.1:14550"
    imu_rate_hz: float = 200.0
    imu_message: Literal["attitude", "quaternion", "both"] = "both"
    imu_noise_rad: float = 0.0
    imu_rate_noise_rad_s: float = 0.0
    imu_bias_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    imu_latency_s: float = 0.0
    imu_seed: int = 1
    feedback_rate_hz: float = 200.0
    heartbeat_rate_hz: float = 10.0
    command_timeout_s: float = 0.1
    lockstep_resend_s: float = 0.05
    log_decimation: int = 1


@dataclass(frozen=True)
class LoggingConfig:
    """[logging]: what the daemon writes to stderr (journald)."""

    level: Literal["debug", "info", "warning", "error"] = "info"


@dataclass(frozen=True)
class Config:
    """The whole configuration. ``model`` is the controller's model, ``plant_model`` the plant's
    truth (equal unless the file says otherwise, to rehearse model error)."""

    controller: ControllerConfig = field(default_factory=ControllerConfig)
    gains: OutputGainsConfig = field(default_factory=OutputGainsConfig)
    law_gains: Mapping[str, Mapping[str, Any]] = field(
        default_factory=lambda: {k: dict(v) for k, v in DEFAULT_LAW_GAINS.items()}
    )
    model: SystemParams = field(default_factory=SystemParams)
    plant_model: SystemParams = field(default_factory=SystemParams)
    can: CanConfig = field(default_factory=CanConfig)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    telemetry: ZenohConfig = field(default_factory=ZenohConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)

    @property
    def period(self) -> float:
        """Control period [s]."""
        return 1.0 / self.controller.rate_hz


# ---- validation ------------------------------------------------------------------------


def _check_value(value: Any, tp: Any, where: str) -> Any:
    """Check `value` against annotation `tp`; return it normalized (lists become tuples)."""
    origin = get_origin(tp)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {show(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {show(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} must be a number, got {show(value)}")
        if not math.isfinite(value):
            raise ConfigError(f"{where} must be finite, got {show(value)}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {show(value)}")
        return value
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(
                f"{where} must be one of {', '.join(map(repr, choices))}, got {show(value)}"
            )
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where} must be a list, got {show(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_check_value(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where} must have {len(args)} entries, got {len(value)}")
        return tuple(
            _check_value(v, a, f"{where}[{i}]")
            for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if origin in (Mapping, dict) or tp is Mapping:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where} must be a table, got {show(value)}")
        return dict(value)
    raise ConfigError(f"{where}: unsupported type {tp!r}")  # pragma: no cover


def _section(cls: type[Any], data: Any, where: str) -> Any:
    """Build dataclass `cls` from TOML table `data`, naming unknown or mistyped keys."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where} must be a table")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    for key in data:
        if key not in names:
            raise ConfigError(f"{where}.{show(key)[1:-1]}: unknown key")
    kwargs = {}
    for f in fields(cls):
        if f.name in data:
            kwargs[f.name] = _check_value(data[f.name], hints[f.name], f"{where}.{f.name}")
        elif f.default is MISSING and f.default_factory is MISSING:  # pragma: no cover
            raise ConfigError(f"{where}.{f.name}: missing")
    return cls(**kwargs)


def _positive(value: float, where: str) -> None:
    if not value > 0:
        raise ConfigError(f"{where} must be positive, got {value!r}")


def _non_negative(value: float, where: str) -> None:
    if value < 0:
        raise ConfigError(f"{where} must be >= 0, got {value!r}")


def _validate(cfg: Config) -> None:
    c = cfg.controller
    if c.law not in ALL_LAW_NAMES:
        raise ConfigError(
            f"controller.law: unknown law {c.law!r}; choose one of {', '.join(ALL_LAW_NAMES)}"
        )
    _positive(c.rate_hz, "controller.rate_hz")
    _positive(c.rail_brake_m_s2, "controller.rail_brake_m_s2")
    if not 0 <= c.rail_margin_m < cfg.model.rail_travel:
        raise ConfigError(
            f"controller.rail_margin_m must be in [0, model.rail_travel), got {c.rail_margin_m}"
        )
    if len(c.qr_des) != 7:
        raise ConfigError(f"controller.qr_des must have 7 entries, got {len(c.qr_des)}")
    for i, (v, lim) in enumerate(zip(c.qr_des, cfg.model.arm_joint_limits, strict=True)):
        if abs(v) > lim:
            raise ConfigError(
                f"controller.qr_des[{i}] = {v:g} rad is outside the joint limit +-{lim:.4f} rad"
            )
    try:
        steps_per_period(cfg.period)
    except PlantError:
        raise ConfigError(
            f"controller.rate_hz = {c.rate_hz:g}: the period must be an integer number of "
            f"{PHYSICS_TIMESTEP * 1e3:g} ms physics steps"
        ) from None
    for law in ALL_LAW_NAMES:
        if law not in cfg.law_gains:
            raise ConfigError(f"gains.{law}: missing")
        try:
            make_law(law, cfg.law_gains[law], where=f"gains.{law}")
        except ControllerError as exc:
            raise ConfigError(str(exc)) from None
    g = cfg.gains
    for name in ("D_gamma", "K_gamma"):
        _positive(getattr(g, name), f"gains.{name}")
    for name in ("D_r", "K_r"):
        values = getattr(g, name)
        if len(values) != 7:
            raise ConfigError(f"gains.{name} must have 7 entries, got {len(values)}")
        for i, v in enumerate(values):
            _positive(v, f"gains.{name}[{i}]")
    s = cfg.safety
    for name in (
        "imu_timeout_s",
        "feedback_timeout_s",
        "node_heartbeat_timeout_s",
        "max_tilt_rad",
        "heartbeat_rate_hz",
        "hold_stiffness",
        "hold_damping",
    ):
        _positive(getattr(s, name), f"safety.{name}")
    for name in ("bridge_s", "hold_timeout_s", "stop_hold_s"):
        _non_negative(getattr(s, name), f"safety.{name}")
    p = cfg.plant
    for name in (
        "imu_rate_hz",
        "feedback_rate_hz",
        "heartbeat_rate_hz",
        "command_timeout_s",
        "lockstep_resend_s",
    ):
        _positive(getattr(p, name), f"plant.{name}")
    for name in ("joint_damping", "imu_noise_rad", "imu_rate_noise_rad_s", "imu_latency_s"):
        _non_negative(getattr(p, name), f"plant.{name}")
    if p.log_decimation < 1:
        raise ConfigError(f"plant.log_decimation must be >= 1, got {p.log_decimation}")
    t = cfg.telemetry
    for name in ("state_rate_hz", "timing_rate_hz", "status_rate_hz", "command_rate_limit_hz"):
        _positive(getattr(t, name), f"telemetry.{name}")
    if t.queue_size < 1:
        raise ConfigError(f"telemetry.queue_size must be >= 1, got {t.queue_size}")
    if not t.platform_id or any(ch in t.platform_id for ch in "/*$?# "):
        raise ConfigError(f"telemetry.platform_id {t.platform_id!r} is not a plain key chunk")
    if t.commands_enabled and len(t.command_secret) < 16:
        raise ConfigError(
            "telemetry.command_secret must be at least 16 characters when commands are enabled"
        )
    for name in ("listen", "connect"):
        for i, ep in enumerate(getattr(t, name)):
            if "/" not in ep:
                raise ConfigError(f"telemetry.{name}[{i}] = {ep!r} is not a zenoh endpoint")
    if t.mode == "client" and not t.connect:
        raise ConfigError("telemetry.connect: client mode needs at least one router endpoint")
    m = cfg.mavlink
    for name in ("imu_system", "imu_component", "source_system", "source_component"):
        v = getattr(m, name)
        if not 0 <= v <= 255:
            raise ConfigError(f"mavlink.{name} must be 0..255, got {v}")
    _positive(m.baud, "mavlink.baud")
    _positive(m.max_clock_jump_s, "mavlink.max_clock_jump_s")
    _positive(cfg.can.bitrate, "can.bitrate")
    check_ranges(cfg)


_SECTIONS: dict[str, type[Any]] = {
    "controller": ControllerConfig,
    "can": CanConfig,
    "mavlink": MavlinkConfig,
    "safety": SafetyConfig,
    "plant": PlantConfig,
    "telemetry": ZenohConfig,
    "logging": LoggingConfig,
}


def _check_model_shapes(data: Mapping[str, Any], where: str) -> None:
    """A list where [model] has a vector, a number where it has a scalar (else one line)."""
    defaults = SystemParams()
    for key, value in data.items():
        default = getattr(defaults, key, None) if isinstance(key, str) else None
        if isinstance(default, tuple) and not isinstance(value, list):
            raise ConfigError(
                f"{where}.{key} must be a list of {len(default)} numbers, got {show(value)}"
            )
        if isinstance(default, int | float) and isinstance(value, list | dict):
            raise ConfigError(f"{where}.{key} must be a number, got {show(value)}")


def config_from_mapping(data: Mapping[str, Any]) -> Config:
    """Validate a parsed TOML document into a `Config`."""
    kwargs: dict[str, Any] = {}
    for key in data:
        if key not in (*_SECTIONS, "gains", "model"):
            raise ConfigError(f"{show(key)[1:-1]}: unknown section")
    for key, cls in _SECTIONS.items():
        if key in data:
            kwargs[key] = _section(cls, data[key], key)
    if not isinstance(data.get("gains", {}), Mapping):
        raise ConfigError("gains must be a table")
    gains = dict(data.get("gains", {}))
    law_gains: dict[str, dict[str, Any]] = {k: dict(v) for k, v in DEFAULT_LAW_GAINS.items()}
    for law in ALL_LAW_NAMES:
        if law in gains:
            table = gains.pop(law)
            if not isinstance(table, Mapping):
                raise ConfigError(f"gains.{law} must be a table")
            merged: dict[str, Any] = dict(law_gains[law])
            for k, v in table.items():
                if k not in gain_names(law):
                    raise ConfigError(
                        f"gains.{law}.{k}: not a gain of law {law!r} "
                        f"(takes {', '.join(gain_names(law))})"
                    )
                merged[k] = list(v) if isinstance(v, list) else v
            law_gains[law] = merged
    kwargs["gains"] = _section(OutputGainsConfig, gains, "gains")
    kwargs["law_gains"] = law_gains
    model_data = data.get("model", {})
    if not isinstance(model_data, Mapping):
        raise ConfigError("model must be a table")
    model_data = dict(model_data)
    plant_data = model_data.pop("plant", None)
    _check_model_shapes(model_data, "model")
    if isinstance(plant_data, Mapping):
        _check_model_shapes(plant_data, "model.plant")
    try:
        kwargs["model"] = SystemParams.from_mapping(model_data, "model")
        if plant_data is None:
            kwargs["plant_model"] = kwargs["model"]
        else:
            if not isinstance(plant_data, Mapping):
                raise ConfigError("model.plant must be a table")
            # The plant's truth: the controller's model with the listed keys overridden.
            merged = {**model_data, **plant_data}
            kwargs["plant_model"] = SystemParams.from_mapping(merged, "model.plant")
    except DescriptionError as exc:
        raise ConfigError(str(exc)) from None
    cfg = Config(**kwargs)
    _validate(cfg)
    return cfg


#: Largest configuration file read [bytes]; a longer one (or ``/dev/zero``) is refused.
MAX_CONFIG_BYTES = 1 << 20


def _read_text(p: Path) -> str:
    """The file's text: at most `MAX_CONFIG_BYTES`, UTF-8, no NUL bytes."""
    try:
        with p.open("rb") as fh:
            raw = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"cannot read config {p}: {exc.strerror or exc}") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{p}: config larger than {MAX_CONFIG_BYTES >> 20} MiB")
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise ConfigError(f"{p}: config is UTF-16; save it as UTF-8 TOML")
    if b"\x00" in raw:
        raise ConfigError(f"{p}: config is a binary file, not UTF-8 TOML text")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        bad = show(raw[exc.start : exc.start + 4])
        raise ConfigError(f"{p}: config is not UTF-8 text (byte {exc.start}: {bad})") from None


def load_config(path: str | Path | None) -> Config:
    """Load and validate `path` (TOML, UTF-8, at most 1 MiB); the defaults when `path` is None."""
    if path is None:
        cfg = Config()
        _validate(cfg)
        return cfg
    p = Path(path)
    text = _read_text(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{p}: not valid TOML: nested too deeply") from None
    try:
        return config_from_mapping(data)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def as_dict(obj: Any) -> Any:
    """Plain dicts/lists of a config (for the status queryable and logs)."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: as_dict(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): as_dict(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [as_dict(v) for v in obj]
    return obj
