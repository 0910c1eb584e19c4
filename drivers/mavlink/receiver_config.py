"""The IMU receiver's settings, validated on construction."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from drivers.mavlink import dialect
from drivers.mavlink.attitude import MIN_COS_BETA, QUATERNION_NORM_TOLERANCE
from drivers.mavlink.connection import (
    DEFAULT_BAUD,
    DEFAULT_CONNECT_TIMEOUT,
    Endpoint,
    parse_endpoint,
)
from drivers.mavlink.errors import MavlinkConfigError
from drivers.mavlink.signing import DEFAULT_WINDOW_S

#: Default largest accepted body rate [rad/s]: 2000 deg/s, a common gyro full scale.
DEFAULT_MAX_RATE = math.radians(2000.0)
#: Default shortest time between two log lines that sum up frames refused by signing [s].
DEFAULT_SIGNING_LOG_INTERVAL_S = 10.0


@dataclass(frozen=True)
class ReceiverConfig:
    """Settings of an `ImuReceiver`, validated on construction.

    Attributes
    ----------
    endpoint
        mavutil connection string: ``udpin:127.0.0.1:14550`` behind mavlink-router,
        ``/dev/ttyUSB0`` for an IMU on a serial link, ``tcp:HOST:PORT``...
    baud
        Serial baud rate [bit/s] (e.g. 921600), unless the endpoint says ``DEVICE,BAUD``.
    expected_system
        Accept only this MAVLink system id; 0 accepts any.
    expected_component
        Accept only this component id; 0 accepts any (MAV_COMP_ID_IMU is 200).
    max_clock_jump_s
        A ``time_boot_ms`` this much older than the newest accepted is a reboot candidate [s];
        less is a reordered or duplicate sample (dropped as stale).
    max_clock_step_s
        Largest lead of ``time_boot_ms`` over the time elapsed on this end since the newest
        accepted sample [s]; a sample further ahead is rejected (a forward jump).
    reboot_confirm_samples
        Consecutive consistent samples on a new clock (after a jump) before it is trusted, with
        none on the old clock meanwhile.
    signing_key
        32-byte MAVLink 2 signing key: when set, only frames signed with it are accepted and
        this end signs its own; None accepts unsigned frames (and does not check signatures).
    signing_window_s
        With signing on: how far the timestamp of a stream this receiver has not seen yet may
        lie from its own wall clock, behind or ahead [s] (`drivers.mavlink.signing`).
    signing_log_interval_s
        With signing on: shortest time between two log lines that sum up refused frames [s].
    peer
        UDP: ``""`` (any), ``HOST`` or ``HOST:PORT`` of the only address datagrams are
        accepted from.
    quaternion_tolerance
        Largest accepted | |q| - 1 | of ATTITUDE_QUATERNION before normalizing.
    max_rate
        Largest accepted |p|, |q|, |r| [rad/s].
    min_cos_beta
        Smallest accepted |cos(beta)| (Euler-rate singularity at beta = +-pi/2).
    source_system, source_component
        This end's ids on its own HEARTBEATs.
    heartbeat_interval_s
        Period of this end's HEARTBEAT, sent from `poll` [s]; None sends none. A heartbeat
        also tells a ``udpout:`` peer (mavlink-router's server endpoints) where to send.
    max_reads_per_poll
        Reads after which `poll` returns even if more data waits (bounds its time under a
        flood).
    connect_timeout
        TCP client connect timeout [s].
    """

    endpoint: str
    baud: int = DEFAULT_BAUD
    expected_system: int = 1
    expected_component: int = 0
    max_clock_jump_s: float = 1.0
    max_clock_step_s: float = 0.1
    reboot_confirm_samples: int = 10
    signing_key: bytes | None = field(default=None, repr=False)
    signing_window_s: float = DEFAULT_WINDOW_S
    signing_log_interval_s: float = DEFAULT_SIGNING_LOG_INTERVAL_S
    peer: str = ""
    quaternion_tolerance: float = QUATERNION_NORM_TOLERANCE
    max_rate: float = DEFAULT_MAX_RATE
    min_cos_beta: float = MIN_COS_BETA
    source_system: int = 1
    source_component: int = dialect.MAV_COMP_ID_ONBOARD_COMPUTER
    heartbeat_interval_s: float | None = 1.0
    max_reads_per_poll: int = 256
    connect_timeout: float = DEFAULT_CONNECT_TIMEOUT
    parsed_endpoint: Endpoint = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "parsed_endpoint", parse_endpoint(self.endpoint, self.baud))
        for name, lo, hi in (("expected_system", 0, 255), ("expected_component", 0, 255)):
            value = getattr(self, name)
            if not (isinstance(value, int) and lo <= value <= hi):
                raise MavlinkConfigError(
                    f"mavlink.{name} must be an integer in {lo}..{hi}, got {value!r}"
                )
        for name in (
            "max_clock_jump_s",
            "max_clock_step_s",
            "quaternion_tolerance",
            "max_rate",
            "min_cos_beta",
            "connect_timeout",
            "signing_window_s",
            "signing_log_interval_s",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise MavlinkConfigError(f"mavlink.{name} must be a positive number, got {value!r}")
        hb = self.heartbeat_interval_s
        if hb is not None and not (isinstance(hb, int | float) and math.isfinite(hb) and hb > 0):
            raise MavlinkConfigError(
                f"mavlink.heartbeat_interval_s must be a positive number or None, got {hb!r}"
            )
        if not (isinstance(self.reboot_confirm_samples, int) and self.reboot_confirm_samples >= 1):
            raise MavlinkConfigError(
                f"mavlink.reboot_confirm_samples must be an integer >= 1, got "
                f"{self.reboot_confirm_samples!r}"
            )
        if self.signing_key is not None and len(self.signing_key) != dialect.SIGNING_KEY_LEN:
            raise MavlinkConfigError(
                f"mavlink signing key must have {dialect.SIGNING_KEY_LEN} bytes, "
                f"got {len(self.signing_key)}"
            )
        if not (isinstance(self.max_reads_per_poll, int) and self.max_reads_per_poll >= 1):
            raise MavlinkConfigError(
                f"mavlink.max_reads_per_poll must be an integer >= 1, got "
                f"{self.max_reads_per_poll!r}"
            )
        dialect.check_source_ids(self.source_system, self.source_component)
