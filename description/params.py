"""Physical parameters of the hanging platform: lengths, masses, travel and actuator limits (SI)."""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Annotated, Any

import msgspec

from description.errors import DescriptionError

#: Number of arm joints (a KUKA-LWR-like 7-DoF arm).
N_ARM = 7

# KUKA LWR 4 joint ranges [rad]: +-170 deg on the z axes, +-120 deg on the y axes.
_LWR_LIMITS = tuple(math.radians(170.0 if i % 2 == 0 else 120.0) for i in range(N_ARM))
# KUKA LWR 4 rated joint torques [N m].
_LWR_TORQUES = (176.0, 176.0, 100.0, 100.0, 100.0, 38.0, 38.0)


def _between(lo: float, hi: float, doc: str) -> msgspec.Meta:
    """Constraint ``lo < value <= hi``, described by `doc` (with its unit)."""
    return msgspec.Meta(gt=lo, le=hi, description=doc)


_Length = Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]
_LinkMass = Annotated[float, msgspec.Meta(gt=0.0, le=1e3)]
_Armature = Annotated[float, msgspec.Meta(ge=0.0, le=1e3)]
_JointLimit = Annotated[float, msgspec.Meta(gt=0.0, le=math.pi)]
_Torque = Annotated[float, msgspec.Meta(gt=0.0, le=1e5)]
_Seven = tuple[float, float, float, float, float, float, float]


class SystemParams(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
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

    wire_length: Annotated[float, _between(0, 100, "suspension point to platform centre [m]")] = (
        10.0
    )
    platform_mass: Annotated[float, _between(0, 1e4, "the bare platform [kg]")] = 10.0
    platform_size: Annotated[
        tuple[_Length, _Length, _Length], msgspec.Meta(description="box extents x, y, z [m]")
    ] = (1.0, 1.0, 0.1)
    mass_x: Annotated[float, _between(0, 1e4, "moving mass on the x rail [kg]")] = 10.0
    mass_y: Annotated[float, _between(0, 1e4, "moving mass on the y rail [kg]")] = 10.0
    mass_size: Annotated[float, _between(0, 10, "edge of each mass's inertia cube [m]")] = 0.15
    rail_travel: Annotated[float, _between(0, 100, "masses move within +-rail_travel [m]")] = 0.8
    rail_height_x: Annotated[
        float, msgspec.Meta(ge=-100, le=100, description="x rail above the platform centre [m]")
    ] = 0.125
    rail_height_y: Annotated[
        float, msgspec.Meta(ge=-100, le=100, description="y rail above the platform centre [m]")
    ] = 0.275
    arm_mount_depth: Annotated[
        float, msgspec.Meta(ge=0, le=100, description="arm base below the platform centre [m]")
    ] = 0.05
    arm_segments: Annotated[
        tuple[_Length, _Length, _Length, _Length],
        msgspec.Meta(description="link lengths base-j2, j2-j4, j4-j6, j6-flange [m]"),
    ] = (0.31, 0.40, 0.39, 0.078)
    arm_link_masses: Annotated[
        tuple[_LinkMass, _LinkMass, _LinkMass, _LinkMass, _LinkMass, _LinkMass, _LinkMass],
        msgspec.Meta(description="mass of each of the 7 links [kg]"),
    ] = (2.5, 2.5, 2.5, 2.5, 2.0, 2.0, 1.0)
    arm_link_radius: Annotated[float, _between(0, 10, "each link's inertia cylinder [m]")] = 0.06
    arm_armature: Annotated[
        tuple[_Armature, _Armature, _Armature, _Armature, _Armature, _Armature, _Armature],
        msgspec.Meta(description="reflected rotor inertia of each drive [kg m^2]"),
    ] = (0.4, 0.4, 0.3, 0.3, 0.1, 0.1, 0.1)
    arm_joint_limits: Annotated[
        tuple[
            _JointLimit,
            _JointLimit,
            _JointLimit,
            _JointLimit,
            _JointLimit,
            _JointLimit,
            _JointLimit,
        ],
        msgspec.Meta(description="symmetric range of each joint [rad]"),
    ] = _LWR_LIMITS  # type: ignore[assignment]
    mass_force_limit: Annotated[float, _between(0, 1e5, "each mass drive's force [N]")] = 300.0
    yaw_torque_limit: Annotated[float, _between(0, 1e5, "the propeller's yaw torque [N m]")] = 50.0
    arm_torque_limits: Annotated[
        tuple[_Torque, _Torque, _Torque, _Torque, _Torque, _Torque, _Torque],
        msgspec.Meta(description="largest torque of each joint [N m]"),
    ] = _LWR_TORQUES
    gravity: Annotated[float, _between(0, 100, "acceleration along world -z [m/s^2]")] = 9.81
    gimbal_mass: Annotated[float, _between(0, 100, "each gimbal body at the pivot [kg]")] = 1e-3

    def __post_init__(self) -> None:
        # A struct built in code (not decoded) is held to the same constraints.
        try:
            msgspec.convert(msgspec.structs.asdict(self), _checked_type())
        except msgspec.ValidationError as exc:
            raise DescriptionError(validation_message(exc, "model")) from None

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
        """Build from a TOML table; raises `DescriptionError` naming the offending key."""
        try:
            return msgspec.convert(data, cls)
        except msgspec.ValidationError as exc:
            raise DescriptionError(validation_message(exc, where)) from None


def validation_message(exc: msgspec.ValidationError, where: str) -> str:
    """``where.key: what is wrong`` from msgspec's ``... - at `$.key` `` message."""
    msg, _, path = str(exc).partition(" - at `$")
    return f"{where}{path.rstrip('`')}: {msg}"


@functools.cache
def _checked_type() -> type[msgspec.Struct]:
    """`SystemParams`' fields and constraints without its `__post_init__` (no recursion)."""
    return msgspec.defstruct(
        "SystemParamsCheck",
        [(f.name, f.type, f.default) for f in msgspec.structs.fields(SystemParams)],
        kw_only=True,
    )
