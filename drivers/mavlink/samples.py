"""What the IMU receiver hands over: accepted attitude samples and the newest heartbeat."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

SampleKind = Literal["attitude", "quaternion"]

Vector = NDArray[np.float64]


class AttitudeSample(NamedTuple):
    """One accepted attitude, in the model's coordinates (immutable).

    Attributes
    ----------
    time_boot_s
        The IMU's time since boot [s] (``time_boot_ms / 1000``).
    received_monotonic
        ``time.monotonic()`` when its bytes were read from the link [s].
    angles
        Platform angles (alpha, beta, gamma) (3,) [rad] (Rx Ry Rz, ENU world, FLU body).
    rates
        Their rates (alpha_dot, beta_dot, gamma_dot) (3,) [rad/s].
    kind
        ``"attitude"`` (ATTITUDE, Euler) or ``"quaternion"`` (ATTITUDE_QUATERNION).
    system, component
        MAVLink ids of the sender.
    repeats
        How many accepted samples of this kind and sender before this one carried exactly the
        same angles and rates (0 when they changed): a frozen sensor counts up.
    """

    time_boot_s: float
    received_monotonic: float
    angles: Vector
    rates: Vector
    kind: SampleKind
    system: int
    component: int
    repeats: int = 0


@dataclass(frozen=True)
class HeartbeatInfo:
    """The last accepted HEARTBEAT.

    Attributes
    ----------
    system, component
        Sender's ids.
    mav_type, autopilot, base_mode, custom_mode, system_status, mavlink_version
        The HEARTBEAT fields (MAV_TYPE, MAV_AUTOPILOT, MAV_MODE_FLAG bits, custom mode,
        MAV_STATE, MAVLink version).
    received_monotonic
        ``time.monotonic()`` when it was read [s].
    """

    system: int
    component: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    mavlink_version: int
    received_monotonic: float
