"""The daemon's input settings from the config: the IMU receiver's and the feedback checks'."""

from __future__ import annotations

from drivers.can.plausibility import AxisLimits, FeedbackPlausibility
from drivers.can.protocol import CanProtocol
from drivers.mavlink.errors import MavlinkError
from drivers.mavlink.keys import load_signing_key
from drivers.mavlink.receiver import ReceiverConfig
from hil.config import Config
from hil.daemon.can_link import CanSettings
from hil.errors import ConfigError

#: Plausible motion of the feedback axes: masses (end-stop impacts included) and joints.
MASS_MAX_VELOCITY = 10.0  # [m/s]: 300 N on 10 kg over the 1.6 m rail reaches 9.8 m/s
MASS_MAX_ACCELERATION = 200.0  # [m/s^2]
JOINT_MAX_VELOCITY = 20.0  # [rad/s]
JOINT_MAX_ACCELERATION = 1000.0  # [rad/s^2]
END_STOP_MARGIN = 0.05  # [m] or [rad] beyond the travel or the joint limit
POSITION_TOLERANCE = 0.005  # [m] or [rad]
VELOCITY_TOLERANCE = 0.05  # [m/s] or [rad/s]


def can_settings(cfg: Config) -> CanSettings:
    """The daemon's CAN bus from ``[can]``."""
    c = cfg.can
    return CanSettings(c.interface, c.channel, c.bitrate, c.fd, dict(c.options))


def receiver_config(cfg: Config) -> ReceiverConfig:
    """The IMU receiver's settings from ``[mavlink]``, its signing key read from its file.

    Raises
    ------
    ConfigError
        A bad endpoint, ids, or key file (the message never shows the key).
    """
    m = cfg.mavlink
    try:
        key = load_signing_key(m.signing_key_file) if m.signing_key_file else None
        return ReceiverConfig(
            endpoint=m.url,
            baud=m.baud,
            expected_system=m.imu_system,
            expected_component=m.imu_component,
            max_clock_jump_s=m.max_clock_jump_s,
            max_clock_step_s=m.max_clock_step_s,
            reboot_confirm_samples=m.reboot_confirm_samples,
            signing_key=key,
            signing_window_s=m.signing_window_s,
            peer=m.imu_peer,
            source_system=m.source_system,
            source_component=m.source_component,
        )
    except MavlinkError as exc:
        raise ConfigError(f"mavlink: {exc}") from None


def feedback_plausibility(cfg: Config, protocol: CanProtocol) -> FeedbackPlausibility:
    """The feedback checks for the model's rails and joint limits (`cfg.model`)."""
    m = cfg.model
    limits: dict[str, AxisLimits] = {}
    for name in protocol.feedback_frames:
        if name.startswith("MASS_"):
            travel = m.rail_travel + END_STOP_MARGIN
            limits[name] = AxisLimits(
                -travel,
                travel,
                MASS_MAX_VELOCITY,
                MASS_MAX_ACCELERATION,
                POSITION_TOLERANCE,
                VELOCITY_TOLERANCE,
            )
        else:
            index = int(name.split("_J")[1].split("_")[0]) - 1
            limit = m.arm_joint_limits[index] + END_STOP_MARGIN
            limits[name] = AxisLimits(
                -limit,
                limit,
                JOINT_MAX_VELOCITY,
                JOINT_MAX_ACCELERATION,
                POSITION_TOLERANCE,
                VELOCITY_TOLERANCE,
            )
    return FeedbackPlausibility(limits, 1.0 / cfg.safety.feedback_rate_hz)
