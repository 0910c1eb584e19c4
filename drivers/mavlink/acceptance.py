"""Which good IMU frames become samples: sender, ranges and clock checked, angles converted."""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np

from drivers.mavlink.attitude import model_state, ned_rotation, quaternion_rotation
from drivers.mavlink.errors import FrameError
from drivers.mavlink.fastcodec import MSG_ID_ATTITUDE, MSG_ID_HEARTBEAT
from drivers.mavlink.receiver_config import ReceiverConfig
from drivers.mavlink.receiver_stats import ReceiverStats
from drivers.mavlink.samples import AttitudeSample, HeartbeatInfo, SampleKind
from drivers.mavlink.sender_clocks import SenderClocks

#: Slack on the angle range checks [rad]: float32(pi) is 8.7e-8 above pi.
ANGLE_SLACK = 1e-6

_SIX_DOUBLES = struct.Struct("6d")  # angles and rates, native float64 (numpy's default dtype)


class SampleFilter:
    """Turns the good frames of the link's messages into samples, or counts why not.

    Parameters
    ----------
    config
        The receiver's settings (expected ids, ranges, clock rules).
    stats
        Counted in: ``wrong_system``, ``wrong_component``, ``out_of_range``, ``heartbeats``,
        ``attitudes``, ``quaternions`` (and the clock's counters, `SenderClocks`).

    Attributes
    ----------
    last_heartbeat
        The newest accepted HEARTBEAT, or None.
    """

    def __init__(self, config: ReceiverConfig, stats: ReceiverStats) -> None:
        self.config = config
        self.stats = stats
        self.clocks = SenderClocks(config, stats)
        self.last_heartbeat: HeartbeatInfo | None = None

    def accept(
        self,
        msg_id: int,
        system: int,
        component: int,
        values: tuple[Any, ...],
        received: float,
    ) -> AttitudeSample | None:
        """Filter and convert one good frame of `LAYOUTS` (fields in wire order)."""
        stats = self.stats
        cfg = self.config
        if cfg.expected_system and system != cfg.expected_system:
            stats.wrong_system += 1
            return None
        if cfg.expected_component and component != cfg.expected_component:
            stats.wrong_component += 1
            return None
        if msg_id == MSG_ID_HEARTBEAT:
            custom_mode, mav_type, autopilot, base_mode, system_status, version = values
            self.last_heartbeat = HeartbeatInfo(
                system,
                component,
                mav_type,
                autopilot,
                base_mode,
                custom_mode,
                system_status,
                version,
                received,
            )
            stats.heartbeats += 1
            return None
        kind: SampleKind = "attitude" if msg_id == MSG_ID_ATTITUDE else "quaternion"
        state = self.convert(values, kind)
        if state is None:
            stats.out_of_range += 1
            return None
        time_boot_ms = values[0]
        clock = self.clocks.fresh((system, component), kind, time_boot_ms, received)
        if clock is None:
            return None
        clock.repeats = clock.repeats + 1 if state == clock.values else 0
        clock.values = state
        if kind == "attitude":
            stats.attitudes += 1
        else:
            stats.quaternions += 1
        both = np.frombuffer(_SIX_DOUBLES.pack(*state))  # read-only: its buffer is bytes
        return AttitudeSample(
            time_boot_ms / 1000.0,
            received,
            both[:3],
            both[3:],
            kind,
            system,
            component,
            clock.repeats,
        )

    def convert(
        self, values: tuple[Any, ...], kind: SampleKind
    ) -> tuple[float, float, float, float, float, float] | None:
        """(alpha, beta, gamma, their rates) of ATTITUDE / ATTITUDE_QUATERNION `values`."""
        cfg = self.config
        # comparisons are False for NaN: every range check below rejects NaN and inf
        limit = cfg.max_rate
        if kind == "attitude":
            _, roll, pitch, yaw, p, q, r = values
            if not (
                abs(p) <= limit
                and abs(q) <= limit
                and abs(r) <= limit
                and abs(roll) <= math.pi + ANGLE_SLACK
                and abs(pitch) <= math.pi / 2 + ANGLE_SLACK
                and abs(yaw) <= math.pi + ANGLE_SLACK
            ):
                return None
            try:
                return model_state(ned_rotation(roll, pitch, yaw), (p, q, r), cfg.min_cos_beta)
            except FrameError:
                return None
        _, w, x, y, z, p, q, r = values[:8]
        if not (abs(p) <= limit and abs(q) <= limit and abs(r) <= limit):
            return None  # the quaternion's finiteness is checked by the conversion
        try:
            R = quaternion_rotation(w, x, y, z, cfg.quaternion_tolerance)
            return model_state(R, (p, q, r), cfg.min_cos_beta)
        except FrameError:
            return None
