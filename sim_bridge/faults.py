"""Scripted fault injection of the virtual plant: what goes wrong, when, for how long.

PX4's rule: faults are injected in the simulator, never in the flight code. A script is a TOML
file (``hil plant --faults FILE``) with one ``[[fault]]`` table per event:

    [[fault]]
    kind = "imu_dropout"      # see FAULT_KINDS
    start = 20.0              # simulated time [s]
    duration = 1.0            # [s]; leave out for "until the end"

Kinds and their parameters (SI units):

============== ==========================================================================
imu_dropout    the IMU sends nothing
imu_freeze     the IMU repeats the first frozen sample's values, its clock advancing
imu_bias       ``bias = [roll, pitch, yaw]`` [rad] added to the measured attitude (a step)
can_loss       each frame the plant sends (``direction = "tx"``), receives (``"rx"``) or
               both (``"both"``, default) is lost with probability ``rate`` (default 1)
can_delay      every frame the plant sends goes out ``delay`` [s] (wall clock) late
can_corrupt    one random data bit of a sent feedback frame flips, with probability ``rate``
heartbeat_loss the heartbeat of ``node`` is lost (MASS_DRIVE_X, MASS_DRIVE_Y, YAW_ESC, ARM on
               the DBC profile; a CiA 402 drive, ``yaw``, ``mass_x`` .. ``arm_j7``, on
               ``can.profile = "cia402"``)
drive_fault    CiA 402 only: drive ``node`` goes to Fault (torque off, its brake on) and sends
               EMCY ``code`` (default 0x1000, generic; 0: no EMCY frame, only its statusword
               shows Fault); after ``duration`` the cause is gone (EMCY 0x0000), and a fault
               reset of the master's brings it back
second_sender  another sender transmits ``node``'s feedback with the same seq, its positions
               ``offset`` [m or rad] off
gust           an external ``force = [x, y, z]`` [N] and ``torque = [x, y, z]`` [N m] on the
               platform (world frame)
payload        a payload of ``mass`` [kg] picked up at the arm's flange at ``start`` (a point
               mass: `sim_bridge.plant.MujocoPlant.add_arm_payload`), dropped again after
               ``duration`` (leave it out to carry it to the end)
============== ==========================================================================

Everything is decided on the plant's simulated time and a seeded generator, so a lockstep run
with a script is reproducible.
"""

from __future__ import annotations

import logging
import math
import tomllib
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can
import numpy as np
from numpy.typing import NDArray

from drivers.can.frames import Node
from sim_bridge.errors import PlantError
from sim_bridge.imu import ImuSample, _small_rotation

log = logging.getLogger("hil.plant.faults")

Vector = NDArray[np.float64]

#: Every kind a script may name, with the parameters it takes.
FAULT_KINDS: dict[str, tuple[str, ...]] = {
    "imu_dropout": (),
    "imu_freeze": (),
    "imu_bias": ("bias",),
    "can_loss": ("rate", "direction"),
    "can_delay": ("delay",),
    "can_corrupt": ("rate",),
    "heartbeat_loss": ("node",),
    "second_sender": ("node", "offset"),
    "gust": ("force", "torque"),
    "payload": ("mass",),
    "drive_fault": ("node", "code"),
}

#: The DBC profile's drive nodes a fault may name.
DBC_FAULT_NODES = ("MASS_DRIVE_X", "MASS_DRIVE_Y", "YAW_ESC", "ARM")
#: The CiA 402 profile's drives (drivers.canopen.master.DRIVE_NAMES).
CIA402_FAULT_NODES = ("yaw", "mass_x", "mass_y", *(f"arm_j{j}" for j in range(1, 8)))
#: Every node a fault may name (the plant checks it is one of its profile's).
FAULT_NODES = DBC_FAULT_NODES + CIA402_FAULT_NODES
#: The kinds that name a node, and the kinds of the CiA 402 profile alone.
NODE_KINDS = ("heartbeat_loss", "second_sender", "drive_fault")
CIA402_ONLY_KINDS = ("drive_fault",)
DBC_ONLY_KINDS = ("second_sender",)

#: Largest script file read [bytes].
MAX_SCRIPT_BYTES = 1 << 20


@dataclass(frozen=True)
class FaultEvent:
    """One scripted fault.

    Attributes
    ----------
    kind
        One of `FAULT_KINDS`.
    start
        Simulated time it begins [s].
    duration
        How long it lasts [s] (inf: to the end).
    rate
        Probability per frame (can_loss, can_corrupt), 0..1.
    direction
        can_loss: ``"tx"``, ``"rx"`` or ``"both"``.
    delay
        can_delay: extra latency of every sent frame [s].
    bias : (3,)
        imu_bias: roll, pitch, yaw offset [rad].
    node
        heartbeat_loss, second_sender: the node's name.
    offset
        second_sender: position offset of the forged feedback [m or rad].
    force, torque : (3,)
        gust: on the platform, world frame [N], [N m].
    mass
        payload: the mass picked up at the flange [kg].
    code
        drive_fault: the EMCY error code the drive sends (0: none).
    """

    kind: str
    start: float
    duration: float = math.inf
    rate: float = 1.0
    direction: str = "both"
    delay: float = 0.0
    bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    node: str = "ARM"
    offset: float = 0.0
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mass: float = 0.0
    code: int = 0x1000

    @property
    def end(self) -> float:
        """Simulated time it ends [s]."""
        return self.start + self.duration

    def active(self, t: float) -> bool:
        """Whether it acts at simulated time `t` [s]."""
        return self.start <= t + 1e-9 < self.end


def _number(value: Any, where: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlantError(f"{where} must be a number, got {str(value)[:40]!r}")
    v = float(value)
    if not (lo <= v <= hi) or math.isnan(v):
        raise PlantError(f"{where} must be within [{lo:g}, {hi:g}], got {v:g}")
    return v


def _triple(value: Any, where: str, bound: float) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise PlantError(f"{where} must be a list of 3 numbers")
    a, b, c = (_number(v, f"{where}[{i}]", -bound, bound) for i, v in enumerate(value))
    return (a, b, c)


def parse_event(data: Any, where: str) -> FaultEvent:
    """One ``[[fault]]`` table as a `FaultEvent`; raises `PlantError` naming the bad field."""
    if not isinstance(data, dict):
        raise PlantError(f"{where} must be a table")
    kind = data.get("kind")
    if kind not in FAULT_KINDS:
        raise PlantError(f"{where}.kind must be one of {', '.join(FAULT_KINDS)}, got {kind!r}")
    allowed = {"kind", "start", "duration", *FAULT_KINDS[kind]}
    for key in data:
        if key not in allowed:
            raise PlantError(f"{where}: {kind} takes no key {str(key)[:40]!r}")
    if "start" not in data:
        raise PlantError(f"{where}.start is missing")
    kw: dict[str, Any] = {
        "kind": kind,
        "start": _number(data["start"], f"{where}.start", 0.0, 1e6),
    }
    if "duration" in data:
        kw["duration"] = _number(data["duration"], f"{where}.duration", 0.0, 1e6)
    for key in ("rate",):
        if key in data:
            kw[key] = _number(data[key], f"{where}.{key}", 0.0, 1.0)
    if "delay" in data:
        kw["delay"] = _number(data["delay"], f"{where}.delay", 0.0, 10.0)
    if "offset" in data:
        kw["offset"] = _number(data["offset"], f"{where}.offset", -1.0, 1.0)
    if "mass" in data:
        kw["mass"] = _number(data["mass"], f"{where}.mass", -50.0, 50.0)
    if "bias" in data:
        kw["bias"] = _triple(data["bias"], f"{where}.bias", 1.0)
    if "force" in data:
        kw["force"] = _triple(data["force"], f"{where}.force", 1e4)
    if "torque" in data:
        kw["torque"] = _triple(data["torque"], f"{where}.torque", 1e4)
    if "direction" in data:
        if data["direction"] not in ("tx", "rx", "both"):
            raise PlantError(f"{where}.direction must be tx, rx or both")
        kw["direction"] = data["direction"]
    if "code" in data:
        code = data["code"]
        if isinstance(code, bool) or not isinstance(code, int) or not 0 <= code <= 0xFFFF:
            raise PlantError(f"{where}.code must be an EMCY error code, 0 .. 0xFFFF")
        kw["code"] = code
    if "node" in data:
        if data["node"] not in FAULT_NODES:
            raise PlantError(f"{where}.node must be one of {', '.join(FAULT_NODES)}")
        kw["node"] = data["node"]
    return FaultEvent(**kw)


def load_fault_script(path: str | Path) -> tuple[FaultEvent, ...]:
    """Read a fault script (TOML, at most 1 MiB); raises `PlantError` with one line."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            raw = fh.read(MAX_SCRIPT_BYTES + 1)
    except OSError as exc:
        raise PlantError(f"cannot read the fault script {p}: {exc.strerror}") from None
    if len(raw) > MAX_SCRIPT_BYTES:
        raise PlantError(f"fault script {p} is larger than {MAX_SCRIPT_BYTES} bytes")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise PlantError(f"fault script {p}: {str(exc).splitlines()[0][:120]}") from None
    unknown = [k for k in data if k != "fault"]
    if unknown:
        raise PlantError(f"fault script {p}: unknown key {unknown[0][:40]!r} (want [[fault]])")
    events = data.get("fault", [])
    if not isinstance(events, list):
        raise PlantError(f"fault script {p}: fault must be an array of tables ([[fault]])")
    return tuple(parse_event(e, f"fault[{i}]") for i, e in enumerate(events))


def random_script(
    seed: int, duration: float, n_faults: int = 8, quiet_tail: float = 20.0
) -> tuple[FaultEvent, ...]:
    """A seeded random script for a soak: short faults and gusts, none in the last `quiet_tail`.

    Each event lasts 0.05 to 1 s (IMU and CAN faults) or 0.1 to 0.3 s (gusts of up to 0.5 N and
    0.5 N m: the proposed law does not recover from long ones, docs/operations.md).
    """
    rng = np.random.default_rng(seed)
    kinds = ("imu_dropout", "imu_freeze", "can_loss", "can_delay", "gust", "gust")
    out: list[FaultEvent] = []
    latest = max(1.0, duration - quiet_tail)
    for _ in range(n_faults):
        kind = str(rng.choice(kinds))
        start = float(np.round(rng.uniform(1.0, latest), 3))
        if kind == "gust":
            f = rng.uniform(-0.5, 0.5, size=2)
            ev = FaultEvent(
                kind,
                start,
                float(np.round(rng.uniform(0.1, 0.3), 3)),
                force=(float(f[0]), float(f[1]), 0.0),
                torque=(0.0, 0.0, float(rng.uniform(-0.5, 0.5))),
            )
        elif kind == "can_delay":
            ev = FaultEvent(kind, start, float(np.round(rng.uniform(0.05, 1.0), 3)), delay=0.002)
        elif kind == "can_loss":
            ev = FaultEvent(kind, start, float(np.round(rng.uniform(0.05, 1.0), 3)), rate=0.05)
        else:
            ev = FaultEvent(kind, start, float(np.round(rng.uniform(0.05, 1.0), 3)))
        out.append(ev)
    return tuple(sorted(out, key=lambda e: e.start))


def script_toml(events: Iterable[FaultEvent]) -> str:
    """The TOML text of a script (what `load_fault_script` reads back)."""
    lines: list[str] = []
    default = FaultEvent("gust", 0.0)
    for ev in events:
        lines += ["[[fault]]", f'kind = "{ev.kind}"', f"start = {ev.start!r}"]
        if math.isfinite(ev.duration):
            lines.append(f"duration = {ev.duration!r}")
        for key in FAULT_KINDS[ev.kind]:
            value = getattr(ev, key)
            if value == getattr(default, key) and key != "node":
                continue
            if isinstance(value, str):
                lines.append(f'{key} = "{value}"')
            elif isinstance(value, int):
                lines.append(f"{key} = {value}")
            elif isinstance(value, tuple):
                lines.append(f"{key} = [{', '.join(repr(float(v)) for v in value)}]")
            else:
                lines.append(f"{key} = {float(value)!r}")
        lines.append("")
    return "\n".join(lines)


@dataclass
class FaultCounters:
    """What the injector did (cumulative)."""

    imu_dropped: int = 0
    imu_frozen: int = 0
    imu_biased: int = 0
    frames_lost_tx: int = 0
    frames_lost_rx: int = 0
    frames_delayed: int = 0
    frames_corrupted: int = 0
    heartbeats_lost: int = 0
    frames_forged: int = 0
    events_started: int = 0


@dataclass
class _Delayed:
    due: float
    msg: can.Message


@dataclass
class FaultInjector:
    """Applies a script to the plant's outputs and physics.

    Call `advance(t)` once per control step with the simulated time; then filter what goes
    out (`imu`, `tx`, `rx`) and take what is due (`due`, wall clock, for delays). The
    physical faults (gust, payload) are applied to the plant by the process through `wrench`
    and `payload_change`.
    """

    events: tuple[FaultEvent, ...] = ()
    seed: int = 1
    counters: FaultCounters = field(default_factory=FaultCounters)
    #: The heartbeat COB-ID of each node a script may name (`check_profile` sets it; the
    #: DBC's 0x700 + node by default).
    heartbeat_ids: dict[str, int] = field(
        default_factory=lambda: {n: 0x700 + int(Node[n]) for n in DBC_FAULT_NODES}
    )

    def check_profile(self, profile: str, heartbeat_ids: dict[str, int]) -> None:
        """Check that the script's events fit the drive `profile` (``pendulum-hil`` or
        ``cia402``) and use `heartbeat_ids` for its nodes' heartbeats.

        Raises
        ------
        PlantError
            An event of the other profile, or a node this profile does not have (one line).
        """
        for i, ev in enumerate(self.events):
            where = f"fault[{i}] ({ev.kind})"
            other = CIA402_ONLY_KINDS if profile != "cia402" else DBC_ONLY_KINDS
            if ev.kind in other:
                raise PlantError(f"{where}: not a fault of the {profile} drive profile")
            if ev.kind in NODE_KINDS and ev.node not in heartbeat_ids:
                raise PlantError(
                    f"{where}: node {ev.node} is not a drive of the {profile} profile "
                    f"({', '.join(heartbeat_ids)})"
                )
        self.heartbeat_ids = dict(heartbeat_ids)

    def of(self, kind: str) -> list[FaultEvent]:
        """The events of `kind` that act now."""
        return self._of(kind)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._active: tuple[FaultEvent, ...] = ()
        self._started: set[int] = set()
        self._ended: set[int] = set()
        self._frozen: ImuSample | None = None
        self._queue: deque[_Delayed] = deque()
        self._payload = 0.0
        self._payload_applied = 0.0

    # ---- time -------------------------------------------------------------------------
    def advance(self, t: float) -> None:
        """Make the events of simulated time `t` [s] the active ones (logs starts and ends)."""
        if not self.events:
            return
        active = []
        payload = 0.0
        for i, ev in enumerate(self.events):
            if ev.active(t):
                active.append(ev)
                if i not in self._started:
                    self._started.add(i)
                    self.counters.events_started += 1
                    log.warning("fault %s starts at t = %.3f s (%s)", ev.kind, t, _describe(ev))
                if ev.kind == "payload":
                    payload += ev.mass
            elif i in self._started and i not in self._ended and t >= ev.end - 1e-9:
                self._ended.add(i)
                log.warning("fault %s ends at t = %.3f s", ev.kind, t)
        self._active = tuple(active)
        self._payload = payload
        if not self.is_active("imu_freeze"):
            self._frozen = None

    @property
    def active(self) -> bool:
        """Whether any event acts now (none: every filter passes everything unchanged)."""
        return bool(self._active)

    def is_active(self, kind: str) -> bool:
        """Whether an event of `kind` acts now."""
        return any(ev.kind == kind for ev in self._active)

    def _of(self, kind: str) -> list[FaultEvent]:
        return [ev for ev in self._active if ev.kind == kind]

    # ---- IMU --------------------------------------------------------------------------
    def imu(self, sample: ImuSample) -> ImuSample | None:
        """The sample as the faulty IMU sends it, or None when it sends nothing."""
        if not self._active:
            return sample
        if self.is_active("imu_dropout"):
            self.counters.imu_dropped += 1
            return None
        if self.is_active("imu_freeze"):
            if self._frozen is None:
                self._frozen = sample
            self.counters.imu_frozen += 1
            sample = replace(self._frozen, time_boot_ms=sample.time_boot_ms)
        for ev in self._of("imu_bias"):
            self.counters.imu_biased += 1
            sample = replace(sample, rotation=sample.rotation @ _small_rotation(*ev.bias))
        return sample

    # ---- CAN --------------------------------------------------------------------------
    def rx(self, msg: can.Message) -> bool:
        """Whether a received frame reaches the drives (False: lost)."""
        if not self._active:
            return True
        for ev in self._of("can_loss"):
            if ev.direction in ("rx", "both") and self._rng.random() < ev.rate:
                self.counters.frames_lost_rx += 1
                return False
        return True

    def tx(self, frames: list[can.Message], now: float) -> list[can.Message]:
        """The frames to send at wall time `now` [s] out of `frames` (some lost, some held)."""
        if not self._active:
            return list(frames)
        out: list[can.Message] = []
        lost_hb = {self.heartbeat_ids[ev.node] for ev in self._of("heartbeat_loss")}
        losses = [ev for ev in self._of("can_loss") if ev.direction in ("tx", "both")]
        corrupt = self._of("can_corrupt")
        delays = [ev.delay for ev in self._of("can_delay")]
        for msg in frames:
            if msg.arbitration_id in lost_hb:
                self.counters.heartbeats_lost += 1
                continue
            if any(self._rng.random() < ev.rate for ev in losses):
                self.counters.frames_lost_tx += 1
                continue
            if (
                corrupt
                and 0x180 <= msg.arbitration_id < 0x1A0
                and any(self._rng.random() < ev.rate for ev in corrupt)
            ):
                msg = _flip_bit(msg, int(self._rng.integers(0, 8 * len(msg.data))))
                self.counters.frames_corrupted += 1
            if delays:
                self.counters.frames_delayed += 1
                self._queue.append(_Delayed(now + max(delays), msg))
                continue
            out.append(msg)
        return out

    def due(self, now: float) -> list[can.Message]:
        """Delayed frames whose time has come at wall time `now` [s], oldest first."""
        out = []
        while self._queue and self._queue[0].due <= now:
            out.append(self._queue.popleft().msg)
        return out

    def next_due(self) -> float | None:
        """Wall time of the next delayed frame [s], or None."""
        return self._queue[0].due if self._queue else None

    def second_sender(self) -> tuple[str, float] | None:
        """(node name, offset) of an active second sender, or None."""
        if not self._active:
            return None
        evs = self._of("second_sender")
        return (evs[0].node, evs[0].offset) if evs else None

    def count_forged(self, n: int) -> None:
        """Count `n` frames sent by the second sender."""
        self.counters.frames_forged += n

    # ---- physics ----------------------------------------------------------------------
    def wrench(self) -> tuple[Vector, Vector]:
        """Sum of the active gusts: force (3,) [N] and torque (3,) [N m], world frame."""
        f, m = np.zeros(3), np.zeros(3)
        for ev in self._of("gust"):
            f += ev.force
            m += ev.torque
        return f, m

    def payload_change(self) -> float:
        """Mass to add to the arm's last body now [kg] (0 when unchanged)."""
        change = self._payload - self._payload_applied
        self._payload_applied = self._payload
        return change


def _flip_bit(msg: can.Message, bit: int) -> can.Message:
    data = bytearray(msg.data)
    data[bit // 8] ^= 1 << (bit % 8)
    return can.Message(
        arbitration_id=msg.arbitration_id,
        data=bytes(data),
        is_extended_id=msg.is_extended_id,
        dlc=msg.dlc,
    )


def _describe(ev: FaultEvent) -> str:
    parts = [f"for {ev.duration:g} s" if math.isfinite(ev.duration) else "until the end"]
    parts += [f"{k} = {getattr(ev, k)}" for k in FAULT_KINDS[ev.kind]]
    return ", ".join(parts)
