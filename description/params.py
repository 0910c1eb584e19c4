"""Physical parameters of the hanging platform: lengths, masses, travel and actuator limits (SI)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

from description.errors import DescriptionError

#: Number of arm joints (a KUKA-LWR-like 7-DoF arm).
N_ARM = 7

# KUKA LWR 4 joint ranges [rad]: +-170 deg on the z axes, +-120 deg on the y axes.
_LWR_LIMITS = tuple(math.radians(170.0 if i % 2 == 0 else 120.0) for i in range(N_ARM))
# KUKA LWR 4 rated joint torques [N m].
_LWR_TORQUES = (176.0, 176.0, 100.0, 100.0, 100.0, 38.0, 38.0)


@dataclass(frozen=True)
class SystemParams:
    """Everything that shapes the dynamics of the platform.

    The controller and the plant each hold their own instance, so a test can give the
    controller a deliberately wrong model (model error) while the plant keeps the truth.

    Attributes
    ----------
    wire_length
        Suspension point to platform centre, along the platform's -z axis [m].
    platform_mass
        Mass of the bare platform [kg].
    platform_size
        Full extents of the platform box (x, y, z) [m]; gives its inertia.
    mass_x, mass_y
        The two moving masses [kg].
    mass_size
        Edge of the cube that gives each moving mass its inertia [m].
    rail_travel
        Each mass moves within +-rail_travel along its rail [m].
    rail_height_x, rail_height_y
        Height of the x and y rails above the platform centre [m] (the masses sit on top).
    arm_mount_depth
        Distance from the platform centre down to the arm's base [m].
    arm_segments
        LWR-like link lengths [m]: base to joint 2, joint 2 to joint 4, joint 4 to joint 6,
        joint 6 to the flange.
    arm_link_masses
        Mass of each of the seven links [kg] (15 kg in all by default).
    arm_link_radius
        Radius of the cylinder that gives each link its inertia [m].
    arm_armature
        Reflected rotor inertia of each joint drive [kg m^2] (rotor inertia times the gear
        ratio squared: about 1.7e-5 kg m^2 x 160^2 = 0.4 kg m^2 for an LWR-class harmonic drive).
        It dominates the inertia of the wrist joints about their own axes.
    arm_joint_limits
        Symmetric range of each arm joint [rad].
    mass_force_limit
        Largest force of each mass drive [N].
    yaw_torque_limit
        Largest yaw torque of the propeller [N m].
    arm_torque_limits
        Largest torque of each arm joint [N m].
    gravity
        Gravitational acceleration, acting along world -z [m/s^2].
    gimbal_mass
        Mass of each of the two gimbal bodies at the suspension point [kg]; it sits on the pivot
        and only exists because every moving body needs a mass.
    """

    wire_length: float = 10.0
    platform_mass: float = 10.0
    platform_size: tuple[float, float, float] = (1.0, 1.0, 0.1)
    mass_x: float = 10.0
    mass_y: float = 10.0
    mass_size: float = 0.15
    rail_travel: float = 0.8
    rail_height_x: float = 0.125
    rail_height_y: float = 0.275
    arm_mount_depth: float = 0.05
    arm_segments: tuple[float, float, float, float] = (0.31, 0.40, 0.39, 0.078)
    arm_link_masses: tuple[float, ...] = (2.5, 2.5, 2.5, 2.5, 2.0, 2.0, 1.0)
    arm_link_radius: float = 0.06
    arm_armature: tuple[float, ...] = (0.4, 0.4, 0.3, 0.3, 0.1, 0.1, 0.1)
    arm_joint_limits: tuple[float, ...] = field(default=_LWR_LIMITS)
    mass_force_limit: float = 300.0
    yaw_torque_limit: float = 50.0
    arm_torque_limits: tuple[float, ...] = field(default=_LWR_TORQUES)
    gravity: float = 9.81
    gimbal_mass: float = 1e-3

    def __post_init__(self) -> None:
        positive = (
            "wire_length",
            "platform_mass",
            "mass_x",
            "mass_y",
            "mass_size",
            "rail_travel",
            "arm_link_radius",
            "mass_force_limit",
            "yaw_torque_limit",
            "gravity",
            "gimbal_mass",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise DescriptionError(
                    f"model.{name} must be a positive finite number, got {value!r}"
                )
        for name, size in (
            ("platform_size", 3),
            ("arm_segments", 4),
            ("arm_link_masses", N_ARM),
            ("arm_joint_limits", N_ARM),
            ("arm_torque_limits", N_ARM),
        ):
            value = getattr(self, name)
            if len(value) != size or not all(
                isinstance(v, int | float) and math.isfinite(v) and v > 0 for v in value
            ):
                raise DescriptionError(
                    f"model.{name} must be {size} positive finite numbers, got {list(value)!r}"
                )
        if len(self.arm_armature) != N_ARM or not all(
            isinstance(v, int | float) and math.isfinite(v) and v >= 0 for v in self.arm_armature
        ):
            raise DescriptionError(
                f"model.arm_armature must be {N_ARM} non-negative numbers, "
                f"got {list(self.arm_armature)!r}"
            )
        if not math.isfinite(self.arm_mount_depth) or self.arm_mount_depth < 0:
            raise DescriptionError(
                f"model.arm_mount_depth must be >= 0, got {self.arm_mount_depth!r}"
            )
        for name in ("rail_height_x", "rail_height_y"):
            if not math.isfinite(getattr(self, name)):
                raise DescriptionError(f"model.{name} must be finite")
        if any(lim > math.pi for lim in self.arm_joint_limits):
            raise DescriptionError("model.arm_joint_limits must each be at most pi")

    @property
    def total_mass(self) -> float:
        """Mass of everything that hangs on the wires [kg]."""
        return (
            self.platform_mass
            + self.mass_x
            + self.mass_y
            + sum(self.arm_link_masses)
            + 2.0 * self.gimbal_mass
        )

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "model") -> SystemParams:
        """Build from a TOML table, naming the offending key on error."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise DescriptionError(f"{where}: unknown key {unknown[0]!r}")
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if isinstance(value, list):
                value = tuple(value)
            kwargs[key] = value
        for key, value in kwargs.items():
            if isinstance(value, tuple):
                if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
                    raise DescriptionError(f"{where}.{key} must be a list of numbers")
            elif isinstance(value, bool) or not isinstance(value, int | float):
                raise DescriptionError(f"{where}.{key} must be a number, got {value!r}")
        try:
            return replace(cls(), **kwargs)
        except DescriptionError as exc:
            raise DescriptionError(str(exc).replace("model.", f"{where}.", 1)) from None
