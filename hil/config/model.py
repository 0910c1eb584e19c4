"""The one typed configuration object, loaded from TOML and validated at start-up.

Every section is a msgspec Struct whose fields carry their type, sane range and unit in one
place (``Annotated[T, msgspec.Meta(...)]``); `msgspec.convert` checks them all, and only the
rules that relate fields to each other are code (`_check_cross_fields`: joint limits, whole
physics steps per control period, the law's gain structure, what can be known of the links
without opening them). Every error is a `ConfigError` whose one-line message names the key
path (``section.key``). The documented example with every key is ``config/example.toml``; the
reference tables ``docs/config.md`` and ``docs/config.schema.json`` are generated from these
Structs (`hil.config.reference`).

Importing this module loads neither MuJoCo nor pinocchio; the cross-field check of the laws'
gains loads the controller when a file is validated.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

from controller.errors import GainError
from controller.gain_schedule import SCHEDULED_GAINS, ScheduleConfig, ScheduleEntry
from controller.gains import (
    ALL_LAW_NAMES,
    DEFAULT_D_GAMMA,
    DEFAULT_D_R,
    DEFAULT_K_GAMMA,
    DEFAULT_K_R,
    LAW_GAIN_NAMES,
    MAX_GAIN,
    SCALAR_GAIN_DOCS,
    SCALAR_GAINS,
    ArmSwingConfig,
    check_gains,
)
from controller.gains import DEFAULT_LAW_GAINS as DEFAULT_LAW_GAINS  # re-exported
from description.errors import DescriptionError
from description.mjcf import PHYSICS_TIMESTEP, steps_per_period
from description.params import SystemParams
from hil.errors import ConfigError
from hil.msgspec_text import error_message, show
from hil.telemetry.settings import ZenohConfig as ZenohConfig  # [telemetry], physics-free

PAPER_QR_DES = (math.pi / 4, math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0)

_STRUCT = {"frozen": True, "kw_only": True, "forbid_unknown_fields": True}


def _rng(lo: float, hi: float, doc: str) -> msgspec.Meta:
    """``lo <= value <= hi``, described by `doc` (ending in its unit in brackets)."""
    return msgspec.Meta(ge=lo, le=hi, description=doc)


def _text(longest: int, doc: str, pattern: str | None = None) -> msgspec.Meta:
    """A string of at most `longest` characters (matching `pattern` if given)."""
    return msgspec.Meta(max_length=longest, pattern=pattern, description=doc)


_Angle = Annotated[float, msgspec.Meta(ge=-math.pi, le=math.pi)]
_Gain = Annotated[float, msgspec.Meta(gt=0.0, le=1e4)]
# the scheduling a process sets itself (drivers.realtime; [controller] and [plant])
_Policy = Annotated[
    Literal["other", "fifo", "rr"],
    msgspec.Meta(description="scheduling set at start: other, or fifo/rr (needs CAP_SYS_NICE)"),
]
_Priority = Annotated[int, _rng(1, 99, "SCHED_FIFO/SCHED_RR priority")]
_Cpus = Annotated[
    tuple[Annotated[int, msgspec.Meta(ge=0, le=4095)], ...],
    msgspec.Meta(max_length=64, description="CPUs to pin the process to (empty: any)"),
]
_LockMemory = Annotated[bool, msgspec.Meta(description="mlockall: no page faults in the loop")]
_Bias = Annotated[float, msgspec.Meta(ge=-0.5, le=0.5)]


class ControllerConfig(msgspec.Struct, **_STRUCT):
    """[controller]: which law, how fast, towards what."""

    law: Annotated[
        str, _text(32, f"the mass law: {' | '.join(ALL_LAW_NAMES)} (robust is not in the paper)")
    ] = "robust"
    rate_hz: Annotated[
        float, _rng(1.0, 2000.0, "control rate; a whole number of 1 ms physics steps [Hz]")
    ] = 200.0
    timing: Annotated[
        Literal["realtime", "lockstep"],
        msgspec.Meta(description="lockstep only against a lockstep virtual plant"),
    ] = "realtime"
    use_com_form: Annotated[
        bool, msgspec.Meta(description="compute u in the CoM coordinates (same u, slower)")
    ] = False
    gamma_des: Annotated[float, _rng(-2 * math.pi, 2 * math.pi, "yaw target [rad]")] = 0.0
    qr_des: Annotated[
        tuple[_Angle, _Angle, _Angle, _Angle, _Angle, _Angle, _Angle],
        msgspec.Meta(description="arm joint targets, within model.arm_joint_limits [rad]"),
    ] = PAPER_QR_DES
    rail_guard: Annotated[
        bool, msgspec.Meta(description="keep the masses' references off the end stops")
    ] = True
    rail_margin_m: Annotated[
        float, _rng(0.0, 10.0, "soft limit inside the end stops, < model.rail_travel [m]")
    ] = 0.05
    rail_brake_m_s2: Annotated[
        float, msgspec.Meta(gt=0.0, le=100.0, description="braking the guard plans [m/s^2]")
    ] = 5.0
    realtime_policy: _Policy = "other"
    realtime_priority: _Priority = 50
    realtime_cpus: _Cpus = ()
    lock_memory: _LockMemory = False


class OutputGainsConfig(msgspec.Struct, **_STRUCT):
    """[gains]: PD gains of yaw and arm (eq:PFL_gamma_ref, eq:PFL_qr_ref), critically damped."""

    D_gamma: Annotated[float, msgspec.Meta(gt=0.0, le=1e4, description="yaw damping [1/s]")] = (
        DEFAULT_D_GAMMA
    )
    K_gamma: Annotated[float, msgspec.Meta(gt=0.0, le=1e4, description="yaw stiffness [1/s^2]")] = (
        DEFAULT_K_GAMMA
    )
    D_r: Annotated[
        tuple[_Gain, _Gain, _Gain, _Gain, _Gain, _Gain, _Gain],
        msgspec.Meta(description="arm joint damping [1/s]"),
    ] = DEFAULT_D_R  # type: ignore[assignment]
    K_r: Annotated[
        tuple[_Gain, _Gain, _Gain, _Gain, _Gain, _Gain, _Gain],
        msgspec.Meta(description="arm joint stiffness [1/s^2]"),
    ] = DEFAULT_K_R  # type: ignore[assignment]


_NodeId = Annotated[int, _rng(1, 127, "CANopen node id")]

#: The CiA 402 drives, in the order of u (drivers.canopen.master.DRIVE_NAMES; no import here:
#: the config loads without the canopen package).
CIA402_DRIVES = ("yaw", "mass_x", "mass_y", *(f"arm_j{j}" for j in range(1, 8)))


class Cia402NodeIds(msgspec.Struct, **_STRUCT):
    """[can.cia402.node_ids]: the node id of each drive (distinct, not the master's)."""

    yaw: _NodeId = 2
    mass_x: _NodeId = 3
    mass_y: _NodeId = 4
    arm_j1: _NodeId = 5
    arm_j2: _NodeId = 6
    arm_j3: _NodeId = 7
    arm_j4: _NodeId = 8
    arm_j5: _NodeId = 9
    arm_j6: _NodeId = 10
    arm_j7: _NodeId = 11


class Cia402Config(msgspec.Struct, **_STRUCT):
    """[can.cia402]: the CANopen CiA 402 profile (used with ``can.profile = "cia402"``)."""

    eds: Annotated[
        str, _text(4096, "the drives' EDS/DCF file (empty: config/cia402/pendulum-drive.eds)")
    ] = ""
    master_id: Annotated[int, _rng(1, 127, "the master's node id (its heartbeat's)")] = 1
    node_ids: Cia402NodeIds = msgspec.field(default_factory=Cia402NodeIds)
    heartbeat_ms: Annotated[int, _rng(1, 65535, "the drives' heartbeat, 0x1017 [ms]")] = 100
    consumer_ms: Annotated[
        int, _rng(1, 65535, "the drives' timeout on the master's heartbeat, 0x1016 [ms]")
    ] = 300
    node_timeout_s: Annotated[
        float, _rng(0.005, 10.0, "a drive's heartbeat older: node_lost [s]")
    ] = 0.3
    startup_timeout_s: Annotated[
        float, _rng(0.01, 30.0, "each start-up step's limit (boot-up, SDO answer) [s]")
    ] = 1.0


class CanConfig(msgspec.Struct, **_STRUCT):
    """[can]: the python-can bus. Any python-can interface; [can.options] go to `can.Bus`."""

    profile: Annotated[
        Literal["pendulum-hil", "cia402"],
        msgspec.Meta(
            description="the drives' protocol: the project's DBC, or CANopen CiA 402 ([can.cia402])"
        ),
    ] = "pendulum-hil"

    interface: Annotated[str, _text(64, "any python-can interface name")] = "socketcan"
    channel: Annotated[str, _text(256, "e.g. can0, vcan0, or a multicast group")] = "vcan0"
    bitrate: Annotated[int, _rng(10_000, 8_000_000, "[bit/s]")] = 1_000_000
    fd: Annotated[bool, msgspec.Meta(description="CAN FD frames")] = False
    options: Annotated[
        dict[str, str | int | float | bool],
        msgspec.Meta(description="further keyword arguments of can.Bus(), as they are"),
    ] = {}
    cia402: Cia402Config = msgspec.field(default_factory=Cia402Config)


class MavlinkConfig(msgspec.Struct, **_STRUCT):
    """[mavlink]: the IMU link (a pymavlink connection string and its filters)."""

    url: Annotated[str, _text(4096, "pymavlink connection string")] = "udpin:127.0.0.1:14550"
    baud: Annotated[int, _rng(1200, 4_000_000, "serial rate [bit/s]")] = 57600
    imu_system: Annotated[int, _rng(1, 255, "accept attitude only from this system id")] = 1
    imu_component: Annotated[int, _rng(0, 255, "... and this component id (0: any)")] = 200
    source_system: Annotated[int, _rng(1, 255, "system id this daemon sends with")] = 190
    source_component: Annotated[int, _rng(1, 255, "component id this daemon sends with")] = 191
    max_clock_jump_s: Annotated[
        float, _rng(0.01, 60.0, "time_boot_ms back by more: reboot candidate [s]")
    ] = 1.0
    max_clock_step_s: Annotated[
        float, _rng(0.001, 10.0, "ahead of the elapsed time by more: a jump [s]")
    ] = 0.1
    reboot_confirm_samples: Annotated[
        int, _rng(2, 1000, "consistent samples before a new clock is trusted")
    ] = 10
    signing_key_file: Annotated[
        str, _text(4096, 'MAVLink 2 signing key file (32 bytes or 64 hex digits; "": off)')
    ] = ""
    signing_window_s: Annotated[
        float,
        _rng(0.1, 60.0, "a new signed stream's timestamp this far from our clock at most [s]"),
    ] = 5.0
    imu_peer: Annotated[
        str,
        _text(
            260, 'UDP: accept only from "HOST" or "HOST:PORT"; "": any', r"^[0-9A-Za-z.:\[\]-]*$"
        ),
    ] = "127.0.0.1"


class SafetyConfig(msgspec.Struct, **_STRUCT):
    """[safety]: when the loop stops actuating, and how it reacts to faults."""

    imu_timeout_s: Annotated[float, _rng(0.005, 1.0, "newest attitude older: stale [s]")] = 0.1
    feedback_timeout_s: Annotated[
        float, _rng(0.005, 1.0, "any node's newest CAN feedback older: stale [s]")
    ] = 0.1
    node_heartbeat_timeout_s: Annotated[
        float, _rng(0.05, 5.0, "a node's heartbeat older: lost [s]")
    ] = 0.3
    max_tilt_rad: Annotated[float, _rng(0.01, 0.8, "|roll| or |pitch| beyond: fault [rad]")] = 0.35
    heartbeat_rate_hz: Annotated[float, _rng(1.0, 100.0, "the controller's heartbeat [Hz]")] = 10.0
    bridge_s: Annotated[float, _rng(0.0, 2.0, "late inputs bridged this long [s]")] = 0.2
    hold_timeout_s: Annotated[float, _rng(0.0, 60.0, "then hold at most this long [s]")] = 10.0
    stop_hold_s: Annotated[float, _rng(0.0, 5.0, "SIGTERM: hold this long, then brake [s]")] = 0.3
    hold_stiffness: Annotated[float, _rng(1e-3, 1e4, "the hold's K [1/s^2]")] = 25.0
    hold_damping: Annotated[float, _rng(1e-3, 1e4, "the hold's D [1/s]")] = 10.0
    feedback_rate_hz: Annotated[
        float, _rng(1.0, 10_000.0, "the drives' sample rate (step checks 0.5x..2x) [Hz]")
    ] = 200.0
    imu_frozen_samples: Annotated[
        int, _rng(10, 100_000, "identical attitude samples in a row: imu_frozen")
    ] = 100
    fault_hold_s: Annotated[float, _rng(0.0, 10.0, "an implausible input's fault lasts [s]")] = 0.5
    max_recoveries: Annotated[int, _rng(1, 1000, "recoveries per window, beyond: flapping")] = 3
    recovery_window_s: Annotated[float, _rng(0.0, 3600.0, "the recoveries' window [s]")] = 10.0


class PlantConfig(msgspec.Struct, **_STRUCT):
    """[plant]: the virtual plant (`hil plant`) and its emulated sensors."""

    mode: Annotated[
        Literal["realtime", "lockstep"],
        msgspec.Meta(description="wall clock, or wait for each period's commands"),
    ] = "realtime"
    joint_damping: Annotated[
        float, _rng(0.0, 1e3, "viscous damping on every joint [N s/m, N m s/rad]")
    ] = 0.0
    initial_roll: Annotated[float, _rng(-0.8, 0.8, "[rad]")] = 0.0
    initial_pitch: Annotated[float, _rng(-0.8, 0.8, "[rad]")] = 0.0
    mavlink_url: Annotated[
        str, _text(4096, "where the IMU sends (signed with mavlink.signing_key_file if set)")
    ] = "udpout:127.0.0.1:14550"
    imu_rate_hz: Annotated[float, _rng(1.0, 2000.0, "[Hz]")] = 200.0
    imu_message: Annotated[
        Literal["attitude", "quaternion", "both"],
        msgspec.Meta(description="which MAVLink attitude messages the IMU sends"),
    ] = "both"
    imu_noise_rad: Annotated[float, _rng(0.0, 0.1, "white noise on each angle, 1 sigma [rad]")] = (
        0.0
    )
    imu_rate_noise_rad_s: Annotated[
        float, _rng(0.0, 1.0, "white noise on each body rate, 1 sigma [rad/s]")
    ] = 0.0
    imu_bias_rad: Annotated[
        tuple[_Bias, _Bias, _Bias], msgspec.Meta(description="roll, pitch, yaw bias [rad]")
    ] = (0.0, 0.0, 0.0)
    imu_latency_s: Annotated[float, _rng(0.0, 1.0, "[s]")] = 0.0
    imu_seed: Annotated[int, _rng(0, 2**32 - 1, "seed of the IMU noise")] = 1
    feedback_rate_hz: Annotated[float, _rng(1.0, 2000.0, "CAN feedback in realtime mode [Hz]")] = (
        200.0
    )
    heartbeat_rate_hz: Annotated[float, _rng(1.0, 100.0, "[Hz]")] = 10.0
    command_timeout_s: Annotated[
        float, _rng(0.001, 1.0, "drives stop on older commands; >= 3 control periods [s]")
    ] = 0.1
    lockstep_resend_s: Annotated[
        float, _rng(0.001, 10.0, "lockstep: resend the sample when no command came [s]")
    ] = 0.05
    log_decimation: Annotated[
        int, _rng(1, 1_000_000, "plant_log.csv: every n-th control period")
    ] = 1
    realtime_policy: _Policy = "other"
    realtime_priority: _Priority = 50
    realtime_cpus: _Cpus = ()
    lock_memory: _LockMemory = False


class IdentificationConfig(msgspec.Struct, **_STRUCT):
    """[identification]: the online identifier in the daemon (wire length, mass shares, CoM
    offset, each with its 1-sigma, in the telemetry): a worker thread, off the control loop."""

    enabled: Annotated[
        bool, msgspec.Meta(description="run the identifier beside the loop (off: no estimates)")
    ] = False
    decimation: Annotated[int, _rng(1, 1000, "the identifier takes every n-th control cycle")] = 1
    realtime: Annotated[
        bool,
        msgspec.Meta(
            description="run it also when the loop runs under SCHED_FIFO/RR (its thread then "
            "shares the GIL with a real-time loop: docs/telemetry.md)"
        ),
    ] = False
    compiled: Annotated[
        bool,
        msgspec.Meta(
            description="compile its filter step with numba in a thread of its own (plain "
            "numpy until then; NUMBA_CACHE_DIR keeps it for the next start)"
        ),
    ] = True
    queue_size: Annotated[
        int, _rng(1, 100_000, "samples held for the worker; beyond, the oldest are dropped")
    ] = 256
    attitude_noise_rad: Annotated[
        float, msgspec.Meta(gt=0.0, le=0.1, description="the IMU's attitude noise, 1 sigma [rad]")
    ] = 1e-3
    rate_noise_rad_s: Annotated[
        float, msgspec.Meta(gt=0.0, le=1.0, description="the IMU's rate noise, 1 sigma [rad/s]")
    ] = 2e-3
    imu_latency_s: Annotated[
        float, _rng(0.0, 1.0, "the IMU's latency, matched by delaying the encoders [s]")
    ] = 0.0


_SCHEDULE = ScheduleConfig()  # the schedule's defaults (one place: controller.gain_schedule)
_WireBound = Annotated[float, msgspec.Meta(gt=-0.5, lt=0.5)]
# a list, not a tuple: msgspec 0.23 corrupts memory on a union of a float and a fixed tuple
_PairGain = Annotated[list[_Gain], msgspec.Meta(min_length=2, max_length=2, description="x, y")]


class ScheduleEntrySection(msgspec.Struct, **_STRUCT):
    """[[schedule.entries]]: one gain set and the wire interval `hil analyze --wire LO HI`
    proves it stable on (every other parameter of the box at its full bounds)."""

    wire: Annotated[
        tuple[_WireBound, _WireBound],
        msgspec.Meta(description="the wire's bounds as fractions of the model's (lower, upper)"),
    ]
    D: _Gain | _PairGain
    D_c: _Gain | _PairGain
    K_c: _Gain | _PairGain
    D_m: _Gain | _PairGain
    K_m: _Gain | _PairGain

    def entry(self) -> ScheduleEntry:
        """The controller's `ScheduleEntry`."""
        gains = {k: msgspec.to_builtins(getattr(self, k)) for k in SCHEDULED_GAINS}
        return ScheduleEntry(wire=self.wire, gains=gains)


def _default_entries() -> tuple[ScheduleEntrySection, ...]:
    return tuple(
        ScheduleEntrySection(wire=e.wire, **{k: _section_gain(e.gains[k]) for k in SCHEDULED_GAINS})
        for e in _SCHEDULE.entries
    )


def _section_gain(v: Any) -> Any:
    return [float(x) for x in v] if isinstance(v, list | tuple) else float(v)


class ScheduleSection(msgspec.Struct, **_STRUCT):
    """[schedule]: the robust law's gains scheduled on the identified wire (docs/control.md,
    "The gain schedule"); it needs the identifier ([identification] enabled)."""

    enabled: Annotated[
        bool, msgspec.Meta(description="fly an entry's gains while the identified wire fits it")
    ] = True
    sigmas: Annotated[
        float, _rng(1.0, 10.0, "the identified wire's 1-sigmas the interval spans either side")
    ] = _SCHEDULE.sigmas
    dwell_s: Annotated[
        float, _rng(0.0, 3600.0, "a narrower entry is taken once it fits this long [s]")
    ] = _SCHEDULE.dwell
    masses_known: Annotated[
        float,
        _rng(
            0.0,
            0.10,
            "how well the arm's, the platform's and the masses' masses are known, as a "
            "fraction (the box's 0.10: never weighed, and the schedule never flies)",
        ),
    ] = _SCHEDULE.masses_known
    entries: tuple[ScheduleEntrySection, ...] = msgspec.field(default_factory=_default_entries)

    def settings(self, prior: tuple[float, float]) -> ScheduleConfig:
        """The controller's `ScheduleConfig`, for the box's own wire bounds `prior`."""
        return ScheduleConfig(
            entries=tuple(e.entry() for e in self.entries),
            sigmas=self.sigmas,
            dwell=self.dwell_s,
            masses_known=self.masses_known,
            prior=prior,
        )


_ARM_SWING = ArmSwingConfig()  # the mode's defaults (one place: controller.gains)
_JointNumber = Annotated[int, msgspec.Meta(ge=1, le=7)]
_PerJoint = Annotated[tuple[float, ...], msgspec.Meta(min_length=1, max_length=7)]


class ArmSwingSection(msgspec.Struct, **_STRUCT):
    """[arm_swing]: arm-assisted swing damping under the robust law (docs/control.md, "Large
    swings"): while the CoM swing is large and no yaw or arm move is under way, the arm's
    coupling joints run their stroke in the phase that drains the swing."""

    enabled: Annotated[
        bool,
        msgspec.Meta(description="the mode may run (`hil command forbid-arm-swing` at run time)"),
    ] = _ARM_SWING.enabled
    joints: Annotated[
        tuple[_JointNumber, ...],
        msgspec.Meta(min_length=1, max_length=7, description="the joints it moves, 1..7"),
    ] = tuple(j + 1 for j in _ARM_SWING.joints)
    enter_m: Annotated[
        float, msgspec.Meta(gt=0.0, le=10.0, description="CoM swing above which it runs [m]")
    ] = _ARM_SWING.enter
    exit_m: Annotated[
        float, msgspec.Meta(gt=0.0, le=10.0, description="... and below which it stops [m]")
    ] = _ARM_SWING.exit
    stroke_rad: Annotated[
        _PerJoint, msgspec.Meta(description="each joint's stroke either side of its target [rad]")
    ] = _ARM_SWING.stroke
    stroke_ratio_rad_m: Annotated[
        float,
        msgspec.Meta(gt=0.0, le=1e4, description="the stroke per metre of CoM swing [rad/m]"),
    ] = _ARM_SWING.stroke_ratio
    limit_margin_rad: Annotated[
        float, _rng(0.0, 0.99, "the stroke and the guard stay this far inside the limits [rad]")
    ] = _ARM_SWING.limit_margin
    accel_limit_rad_s2: Annotated[
        _PerJoint, msgspec.Meta(description="each joint's largest reference acceleration [rad/s^2]")
    ] = _ARM_SWING.accel_limit
    omega_rad_s: Annotated[
        float, msgspec.Meta(gt=0.0, le=100.0, description="the approach to the stroke [rad/s]")
    ] = _ARM_SWING.omega
    speed_m_s: Annotated[
        float, msgspec.Meta(gt=0.0, le=10.0, description="CoM speed the push saturates at [m/s]")
    ] = _ARM_SWING.speed
    lead_s: Annotated[
        float, _rng(0.0, 9.99, "the drive is read this far ahead on the swing [s]")
    ] = _ARM_SWING.lead
    brake_rad_s2: Annotated[
        float,
        msgspec.Meta(gt=0.0, le=1e3, description="braking the joint-limit guard plans [rad/s^2]"),
    ] = _ARM_SWING.brake
    guard_tau_s: Annotated[
        float, msgspec.Meta(gt=0.0, le=10.0, description="the guard's time constant [s]")
    ] = _ARM_SWING.guard_tau
    fade_s: Annotated[
        float, msgspec.Meta(gt=0.0, le=100.0, description="the blend in and out [s]")
    ] = _ARM_SWING.fade

    def settings(self) -> ArmSwingConfig:
        """The controller's `ArmSwingConfig` (0-based joints); raises `GainError` for a rule
        between the fields (one entry per joint, exit below enter)."""
        return ArmSwingConfig(
            enabled=self.enabled,
            joints=tuple(j - 1 for j in self.joints),
            enter=self.enter_m,
            exit=self.exit_m,
            stroke=self.stroke_rad,
            stroke_ratio=self.stroke_ratio_rad_m,
            limit_margin=self.limit_margin_rad,
            accel_limit=self.accel_limit_rad_s2,
            omega=self.omega_rad_s,
            speed=self.speed_m_s,
            lead=self.lead_s,
            brake=self.brake_rad_s2,
            guard_tau=self.guard_tau_s,
            fade=self.fade_s,
        )


class LoggingConfig(msgspec.Struct, **_STRUCT):
    """[logging]: what the daemon writes to stderr (journald)."""

    level: Annotated[
        Literal["debug", "info", "warning", "error"],
        msgspec.Meta(description="the lowest level logged"),
    ] = "info"


# ---- the gains of the laws and the model: structs built from the controller's tables --------

_MatrixGain = (
    Annotated[float, msgspec.Meta(gt=0.0, le=MAX_GAIN)]
    | Annotated[
        list[Annotated[float, msgspec.Meta(gt=0.0, le=MAX_GAIN)]],
        msgspec.Meta(min_length=2, max_length=2),
    ]
)


def _gain_field(law: str, name: str) -> tuple[str, Any, Any]:
    default = DEFAULT_LAW_GAINS[law][name]
    value: Any = (
        msgspec.field(default_factory=lambda: list(default))
        if isinstance(default, list)
        else default
    )
    if name not in SCALAR_GAINS:
        doc = "a number (both axes) or a pair for x and y"
        return name, Annotated[_MatrixGain, msgspec.Meta(description=doc)], value
    unit, lo, hi = SCALAR_GAINS[name]
    doc = f"{SCALAR_GAIN_DOCS[name]} [{unit}]"
    # A lower bound just under 0 (deadband, shaping) means 0 is allowed.
    meta = (
        msgspec.Meta(ge=0.0, le=hi, description=doc)
        if -1e-9 < lo < 0
        else msgspec.Meta(gt=lo, le=hi, description=doc)
    )
    return name, Annotated[float, meta], value


def _law_struct(law: str) -> type[msgspec.Struct]:
    name = "".join(part.title() for part in law.split("-")) + "Gains"
    fields = [_gain_field(law, g) for g in LAW_GAIN_NAMES[law]]
    return msgspec.defstruct(name, fields, **_STRUCT)  # type: ignore[arg-type]


#: [gains.<law>] of each law, by law name.
LAW_GAIN_STRUCTS: dict[str, type[msgspec.Struct]] = {law: _law_struct(law) for law in ALL_LAW_NAMES}


def _field_list(cls: type[msgspec.Struct]) -> list[tuple[str, Any, Any]]:
    return [
        (f.name, f.type, msgspec.field(default_factory=f.default_factory))
        if f.default is msgspec.NODEFAULT
        else (f.name, f.type, f.default)
        for f in msgspec.structs.fields(cls)
    ]


def _law_field(law: str, cls: type[msgspec.Struct]) -> tuple[str, Any, Any]:
    return law.replace("-", "_"), cls, msgspec.field(name=law, default_factory=cls)


#: The whole [gains] table: the output gains, then one sub-table per law.
GainsSection = msgspec.defstruct(
    "GainsSection",
    [*_field_list(OutputGainsConfig), *(_law_field(k, v) for k, v in LAW_GAIN_STRUCTS.items())],
    **_STRUCT,  # type: ignore[arg-type]
)

_MODEL_KEYS = tuple(f.name for f in msgspec.structs.fields(SystemParams))

#: [model.plant]: any [model] key, overriding it in the virtual plant's truth.
PlantModelOverrides = msgspec.defstruct(
    "PlantModelOverrides",
    [(f.name, f.type | None, None) for f in msgspec.structs.fields(SystemParams)],
    **_STRUCT,  # type: ignore[arg-type]
)

#: The whole [model] table: `SystemParams` plus [model.plant].
ModelSection = msgspec.defstruct(
    "ModelSection",
    [
        *_field_list(SystemParams),
        ("plant", PlantModelOverrides, msgspec.field(default_factory=PlantModelOverrides)),
    ],
    **_STRUCT,  # type: ignore[arg-type]
)

_SECTIONS: dict[str, type[Any]] = {
    "controller": ControllerConfig,
    "gains": GainsSection,
    "model": ModelSection,
    "can": CanConfig,
    "mavlink": MavlinkConfig,
    "safety": SafetyConfig,
    "plant": PlantConfig,
    "telemetry": ZenohConfig,
    "identification": IdentificationConfig,
    "arm_swing": ArmSwingSection,
    "schedule": ScheduleSection,
    "logging": LoggingConfig,
}

#: The TOML document: what `msgspec.convert` checks and what the docs and JSON Schema show.
ConfigFile = msgspec.defstruct(
    "ConfigFile",
    [(k, v, msgspec.field(default_factory=v)) for k, v in _SECTIONS.items()],
    **_STRUCT,  # type: ignore[arg-type]
)


def _default_law_gains() -> dict[str, dict[str, Any]]:
    return {
        law: {k: msgspec.to_builtins(v) for k, v in g.items()}
        for law, g in DEFAULT_LAW_GAINS.items()
    }


class Config(msgspec.Struct, frozen=True, kw_only=True):
    """The whole configuration. ``model`` is the controller's model, ``plant_model`` the plant's
    truth (equal unless [model.plant] says otherwise, to rehearse model error)."""

    controller: ControllerConfig = msgspec.field(default_factory=ControllerConfig)
    gains: OutputGainsConfig = msgspec.field(default_factory=OutputGainsConfig)
    law_gains: dict[str, dict[str, Any]] = msgspec.field(default_factory=_default_law_gains)
    model: SystemParams = msgspec.field(default_factory=SystemParams)
    plant_model: SystemParams = msgspec.field(default_factory=SystemParams)
    can: CanConfig = msgspec.field(default_factory=CanConfig)
    mavlink: MavlinkConfig = msgspec.field(default_factory=MavlinkConfig)
    safety: SafetyConfig = msgspec.field(default_factory=SafetyConfig)
    plant: PlantConfig = msgspec.field(default_factory=PlantConfig)
    telemetry: ZenohConfig = msgspec.field(default_factory=ZenohConfig)
    identification: IdentificationConfig = msgspec.field(default_factory=IdentificationConfig)
    arm_swing: ArmSwingSection = msgspec.field(default_factory=ArmSwingSection)
    schedule: ScheduleSection = msgspec.field(default_factory=ScheduleSection)
    logging: LoggingConfig = msgspec.field(default_factory=LoggingConfig)

    @property
    def period(self) -> float:
        """Control period [s]."""
        return 1.0 / self.controller.rate_hz


# ---- the rules that relate fields to each other ------------------------------------------


def _check_cross_fields(cfg: Config) -> None:
    """Raise `ConfigError` for a rule between fields (each field's own range is the schema's)."""
    c, m = cfg.controller, cfg.model
    if c.law not in ALL_LAW_NAMES:
        raise ConfigError(
            f"controller.law: unknown law {show(c.law)}; choose one of {', '.join(ALL_LAW_NAMES)}"
        )
    if not c.rail_margin_m < m.rail_travel:
        raise ConfigError(
            f"controller.rail_margin_m = {c.rail_margin_m:g} m is not below model.rail_travel "
            f"({m.rail_travel:g} m)"
        )
    for i, (v, lim) in enumerate(zip(c.qr_des, m.arm_joint_limits, strict=True)):
        if abs(v) > lim:
            raise ConfigError(
                f"controller.qr_des[{i}] = {v:g} rad is outside the joint limit +-{lim:.4f} rad"
            )
    try:
        steps_per_period(cfg.period)
    except DescriptionError:
        raise ConfigError(
            f"controller.rate_hz = {c.rate_hz:g}: the period must be an integer number of "
            f"{PHYSICS_TIMESTEP * 1e3:g} ms physics steps"
        ) from None
    _check_laws(cfg)
    a = cfg.arm_swing
    if len(set(a.joints)) != len(a.joints):
        raise ConfigError(f"arm_swing.joints: each joint at most once, got {list(a.joints)}")
    for key in ("stroke_rad", "accel_limit_rad_s2"):
        if len(getattr(a, key)) != len(a.joints):
            raise ConfigError(
                f"arm_swing.{key}: {len(getattr(a, key))} entries for {len(a.joints)} joints "
                f"(one per entry of arm_swing.joints)"
            )
    if not a.exit_m < a.enter_m:
        raise ConfigError(f"arm_swing.exit_m ({a.exit_m:g} m) must be below enter_m")
    try:
        a.settings()
    except GainError as exc:
        raise ConfigError(f"arm_swing: {exc}") from None
    for i, e in enumerate(cfg.schedule.entries):
        if not e.wire[0] < e.wire[1]:
            raise ConfigError(f"schedule.entries[{i}].wire: lower {e.wire[0]:g} is not below upper")
        gains = {**cfg.law_gains["robust"], **e.entry().gains}
        try:
            check_gains("robust", gains, where=f"schedule.entries[{i}]")
        except GainError as exc:
            raise ConfigError(str(exc)) from None
    t = cfg.telemetry
    if t.commands_enabled and len(t.command_secret) < 16:
        raise ConfigError(
            "telemetry.command_secret must be at least 16 characters when commands are enabled"
        )
    if t.mode == "client" and not t.connect:
        raise ConfigError("telemetry.connect: client mode needs at least one router endpoint")
    p = cfg.plant
    if p.command_timeout_s < 3 * cfg.period:
        raise ConfigError(
            f"plant.command_timeout_s = {p.command_timeout_s:g} s is under 3 control periods "
            f"({3 * cfg.period:g} s)"
        )
    _check_links(cfg)
    _check_cia402(cfg)


def _check_cia402(cfg: Config) -> None:
    """Node ids distinct and not the master's; the drives' timeout on the master's heartbeat
    longer than two of its periods (one lost heartbeat is no fault)."""
    c = cfg.can.cia402
    beat_ms = 1000.0 / cfg.safety.heartbeat_rate_hz
    if c.consumer_ms < 2 * beat_ms:
        raise ConfigError(
            f"can.cia402.consumer_ms = {c.consumer_ms} ms is under two periods of the master's "
            f"heartbeat (safety.heartbeat_rate_hz = {cfg.safety.heartbeat_rate_hz:g} Hz: "
            f"{2 * beat_ms:g} ms)"
        )
    ids = {name: getattr(c.node_ids, name) for name in CIA402_DRIVES}
    seen: dict[int, str] = {c.master_id: "master_id"}
    for name, nid in ids.items():
        if nid in seen:
            raise ConfigError(
                f"can.cia402.node_ids.{name} = {nid} is already the node id of {seen[nid]}"
            )
        seen[nid] = name


def _check_laws(cfg: Config) -> None:
    """Each law's gains fit the law (e.g. Theorem 2's D_c, K_c >> D_m, K_m)."""
    for law in ALL_LAW_NAMES:
        if law not in cfg.law_gains:
            raise ConfigError(f"gains.{law}: missing")
        try:
            check_gains(law, cfg.law_gains[law], where=f"gains.{law}")
        except GainError as exc:
            raise ConfigError(str(exc)) from None


def _cut(text: str, longest: int = 200) -> str:
    return text if len(text) <= longest else text[: longest - 3] + "..."


def _check_links(cfg: Config) -> None:
    """What can be known of the CAN bus and the MAVLink strings without opening them."""
    import can

    from drivers.can.bus import EXTRA_INTERFACES
    from drivers.mavlink.connection import parse_endpoint
    from drivers.mavlink.errors import MavlinkConfigError

    if cfg.can.interface not in can.VALID_INTERFACES | EXTRA_INTERFACES:
        raise ConfigError(
            f"can.interface: unknown python-can interface {show(cfg.can.interface)} (python-can "
            f"knows {', '.join(sorted(can.VALID_INTERFACES)[:12])}, ...)"
        )
    urls = (("mavlink.url", cfg.mavlink.url), ("plant.mavlink_url", cfg.plant.mavlink_url))
    for where, url in urls:
        try:
            parse_endpoint(url, cfg.mavlink.baud)
        except MavlinkConfigError as exc:
            raise ConfigError(f"{where}: {_cut(str(exc))}") from None


# ---- loading -----------------------------------------------------------------------------


def _resolve(doc: Any) -> Config:
    """The `Config` of a decoded `ConfigFile`: law gains as plain tables, the plant's model."""
    model = SystemParams(**{k: getattr(doc.model, k) for k in _MODEL_KEYS})
    overrides = {k: v for k in _MODEL_KEYS if (v := getattr(doc.model.plant, k)) is not None}
    try:
        plant_model = msgspec.structs.replace(model, **overrides) if overrides else model
    except DescriptionError as exc:  # pragma: no cover - each override is checked on decode
        raise ConfigError(str(exc).replace("model", "model.plant", 1)) from None
    law_gains = {
        law: msgspec.to_builtins(getattr(doc.gains, law.replace("-", "_"))) for law in ALL_LAW_NAMES
    }
    out_gains = {
        f.name: getattr(doc.gains, f.name) for f in msgspec.structs.fields(OutputGainsConfig)
    }
    return Config(
        controller=doc.controller,
        gains=OutputGainsConfig(**out_gains),
        law_gains=law_gains,
        model=model,
        plant_model=plant_model,
        can=doc.can,
        mavlink=doc.mavlink,
        safety=doc.safety,
        plant=doc.plant,
        telemetry=doc.telemetry,
        identification=doc.identification,
        arm_swing=doc.arm_swing,
        schedule=doc.schedule,
        logging=doc.logging,
    )


def config_from_mapping(data: Any) -> Config:
    """Validate a parsed TOML document (a table) into a `Config`."""
    try:
        doc = msgspec.convert(data, ConfigFile)
    except msgspec.ValidationError as exc:
        message = error_message(exc, ConfigFile, data)
        law, _, key = message.removesuffix(": unknown key").removeprefix("gains.").partition(".")
        if (
            message.startswith("gains.")
            and message.endswith("unknown key")
            and law in LAW_GAIN_NAMES
        ):
            message = (
                f"gains.{law}.{key}: not a gain of law {law!r} "
                f"(takes {', '.join(LAW_GAIN_NAMES[law])})"
            )
        raise ConfigError(message) from None
    cfg = _resolve(doc)
    _check_cross_fields(cfg)
    return cfg


#: Largest configuration file read [bytes]; a longer one (or ``/dev/zero``) is refused.
MAX_CONFIG_BYTES = 1 << 20


_UTF8_BOM = b"\xef\xbb\xbf"


def _read_text(p: Path) -> str:
    """The file's text: at most `MAX_CONFIG_BYTES`, UTF-8 (a leading byte-order mark is
    dropped), no NUL bytes."""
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
    # Editors on Windows save UTF-8 with a byte-order mark, which TOML does not allow: the
    # mark says nothing but "UTF-8", so it is dropped (the byte offsets below still count it).
    start = len(_UTF8_BOM) if raw.startswith(_UTF8_BOM) else 0
    try:
        return raw[start:].decode("utf-8")
    except UnicodeDecodeError as exc:
        at = start + exc.start
        bad = show(raw[at : at + 4])
        raise ConfigError(f"{p}: config is not UTF-8 text (byte {at}: {bad})") from None


def load_config(path: str | Path | None) -> Config:
    """Load and validate `path` (TOML, UTF-8, at most 1 MiB); the defaults when `path` is None."""
    if path is None:
        cfg = Config()
        _check_cross_fields(cfg)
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
    """Plain dicts/lists of a config or one of its sections (status queryable, MCAP metadata).

    A `Config` comes out with exactly the tables of ``config/example.toml``: the law gains as
    sub-tables of ``gains``, the plant's model as ``model.plant`` (the keys where it differs).
    """
    if not isinstance(obj, Config):
        return _lists(msgspec.to_builtins(obj))
    out: dict[str, Any] = _lists(msgspec.to_builtins(obj))
    out["gains"].update(out.pop("law_gains"))
    plant = out.pop("plant_model")
    out["model"]["plant"] = {k: v for k, v in plant.items() if v != out["model"][k]}
    return {k: out[k] for k in _SECTIONS}


def _lists(value: Any) -> Any:
    """`value` with every tuple turned into a list (the JSON/TOML shape)."""
    if isinstance(value, dict):
        return {k: _lists(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_lists(v) for v in value]
    return value
