"""The reaction to faults: act, bridge a short gap, hold where we are, or brake.

`hil.daemon.safety` says *what* is wrong (the fault names); this module says *what to do*
about it, as a pure function of the active faults and of how long the episode has lasted:

========= ===================================================================================
act       no fault: the damping law
bridge    only late inputs (``imu_stale``, ``feedback_stale:*``, ``node_lost:*``,
          ``pdo_missing:*``) for at most
          `PolicyLimits.bridge_s`: the law keeps running on the newest samples (held), counted
hold      every fault leaves the arm and mass positions trustworthy (IMU faults, ``tilt_limit``,
          ``node_lost:*``), for at most `PolicyLimits.hold_timeout_s` after the bridge: a
          gravity-compensated hold of the last good positions (controller.hold)
brake     anything else, or a hold that lasted too long: disabled zero commands, on which the
          drives engage their holding brakes (docs/can-protocol.md)
========= ===================================================================================

A fault name may carry the node it concerns after a colon (``feedback_stale:arm``,
``node_lost:mass_drive_x``); the reaction is decided on the name before it (`base_name`). A
fault name this module does not know is braked: new rules are safe by default.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable
from dataclasses import dataclass

#: Faults that only say an input is late (base names).
LATE_INPUT_FAULTS = frozenset({"imu_stale", "feedback_stale", "node_lost", "pdo_missing"})

#: Every fault the daemon raises, by base name: the safety rules' (`hil.daemon.safety`), the
#: daemon's own (``controller_error``, ``operator_stop``, ``plant_lost``: no new sample from a
#: lockstep plant), the rate limit's (``fault_flapping``) and the CiA 402 master's
#: (``drive_emcy``, ``drive_fault``, ``pdo_missing``, ``drive_not_enabled``; its lost heartbeat
#: is ``node_lost``: `drivers.canopen.master.Cia402Master.faults`). docs/operations.md lists them
#: with their reactions (tests/hil/test_daemon_policy.py compares the two).
FAULT_NAMES = frozenset(
    {
        "imu_stale",
        "imu_frozen",
        "imu_clock_jump",
        "feedback_stale",
        "feedback_implausible",
        "feedback_conflict",
        "foreign_command",
        "node_lost",
        "estop",
        "tilt_limit",
        "fault_flapping",
        "controller_error",
        "operator_stop",
        "plant_lost",
        "drive_emcy",
        "drive_fault",
        "pdo_missing",
        "drive_not_enabled",
    }
)

#: The lockstep plant sent no new sample for `LOCKSTEP_STALL_S` (hil.daemon.scheduler_lockstep).
PLANT_LOST = "plant_lost"

#: Lockstep: no new sample from the plant for this long is a lost plant (``plant_lost``,
#: braked) [s]. A live lockstep plant resends its sample every ``plant.lockstep_resend_s``
#: and pauses only briefly (its log, this machine's stalls), so a second is no pause.
LOCKSTEP_STALL_S = 1.0


class Reaction(enum.Enum):
    """What the loop does this cycle."""

    ACT = "act"
    BRIDGE = "bridge"
    HOLD = "hold"
    BRAKE = "brake"


@dataclass(frozen=True)
class PolicyLimits:
    """Time limits of the reactions [s].

    Attributes
    ----------
    bridge_s
        Longest episode of late inputs bridged by running the law on held samples.
    hold_timeout_s
        Longest hold after the bridge; then the drives brake.
    """

    bridge_s: float = 0.2
    hold_timeout_s: float = 10.0


def base_name(fault: str) -> str:
    """`fault` without the node it names: ``feedback_stale:arm`` -> ``feedback_stale``."""
    return fault.partition(":")[0]


def is_late_input(fault: str) -> bool:
    """Whether `fault` only says that an input is late (bridgeable)."""
    return base_name(fault) in LATE_INPUT_FAULTS


def allows_hold(fault: str) -> bool:
    """Whether the positions of arm and masses are still trustworthy under `fault`.

    The hold needs fresh CAN feedback and drives that take commands: IMU faults (any
    ``imu_*``), the tilt limit and a lost heartbeat of one node allow it; feedback faults,
    e-stops, operator stops and controller errors do not.
    """
    base = base_name(fault)
    return base.startswith("imu_") or base in ("tilt_limit", "node_lost")


def react(faults: Iterable[str], episode_age: float, limits: PolicyLimits) -> Reaction:
    """The reaction to the active `faults`, `episode_age` [s] after the episode began."""
    active = tuple(faults)
    if not active:
        return Reaction.ACT
    if all(is_late_input(f) for f in active) and episode_age <= limits.bridge_s:
        return Reaction.BRIDGE
    if all(allows_hold(f) for f in active) and (
        episode_age <= limits.bridge_s + limits.hold_timeout_s
    ):
        return Reaction.HOLD
    return Reaction.BRAKE


class FaultEpisode:
    """Tracks when the current run of consecutive faulty cycles began."""

    def __init__(self) -> None:
        self.onset = math.nan
        #: Episodes seen so far.
        self.count = 0

    def age(self, faulty: bool, t: float) -> float:
        """Seconds since the episode began at time `t` [s] (0 on its first cycle, nan if none)."""
        if not faulty:
            self.onset = math.nan
            return math.nan
        if math.isnan(self.onset):
            self.onset = t
            self.count += 1
        return t - self.onset
