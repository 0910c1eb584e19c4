"""The CiA 402 drives of the platform as the master knows them: names, configuration, status."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import canopen

from drivers.canopen import profile as p
from drivers.canopen.profile import Cia402State, DriveScaling, PdoLayout

#: The platform's drives in the order of u = [yaw, mass x, mass y, tau1..7].
DRIVE_NAMES = ("yaw", "mass_x", "mass_y", *(f"arm_j{j}" for j in range(1, 8)))


@dataclass(frozen=True)
class DriveConfig:
    """One drive on the bus.

    Attributes
    ----------
    name
        One of `DRIVE_NAMES`; its position there is its entry of u.
    node_id
        CANopen node id, 1..127.
    eds
        Its EDS (or DCF) file.
    """

    name: str
    node_id: int
    eds: Path = p.EDS_PATH


@dataclass
class DriveStatus:
    """What the master knows of one drive (monotonic times [s], values in SI units)."""

    statusword: int = 0
    state: Cia402State | None = None
    position: float = math.nan
    velocity: float = math.nan
    effort: float = math.nan
    nmt_state: int | None = None
    heartbeat_at: float = -math.inf
    tpdo_sync: tuple[int, int] = (-1, -1)  # the SYNC count each TPDO last answered
    emcy: tuple[int, float] | None = None  # (error code, when) of the newest EMCY
    emcy_faulted: bool = False  # the drive went to Fault since (a reset and enable clear it)
    enable_since: float | None = None  # enabled commands since, without Operation Enabled
    tpdo_missed: int = 0  # SYNCs in a row without both TPDOs


@dataclass
class Drive:
    """One drive as the master holds it: its configuration, entry of u, dictionary, factors,
    PDO layouts and status."""

    cfg: DriveConfig
    index: int  # entry of u
    od: canopen.ObjectDictionary
    scaling: DriveScaling
    rpdo: PdoLayout
    tpdo1: PdoLayout
    tpdo2: PdoLayout
    status: DriveStatus = field(default_factory=DriveStatus)
    reset_toggle: bool = False


def drive_label(drv: Drive) -> str:
    """``drive <name> (node <id>)``, as errors name a drive."""
    return f"drive {drv.cfg.name} (node {drv.cfg.node_id})"
