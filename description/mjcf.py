"""The one system description: an MJCF document generated from `SystemParams`.

MuJoCo (the plant) loads it with ``MjModel.from_xml_string`` and pinocchio (the controller's
model) with ``buildModelFromMJCF``. Every inertial is explicit, so neither side derives mass
from geometry and both see the same rigid bodies.

Frames: world z is up and the suspension point is the world origin. The body ``platform`` has
its frame at the suspension point and carries three hinges about x, y and z applied in that
order (roll alpha, pitch beta, yaw gamma), so its rotation is ``Rx(alpha) Ry(beta) Rz(gamma)``;
roll and pitch act through two small gimbal bodies at the pivot.
The platform's centre is ``wire_length`` below, along the body's -z axis. The arm hangs under
the platform with its base z axis pointing down.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager

from description.errors import DescriptionError
from description.names import (
    ACTUATORS,
    ARM_JOINTS,
    PLATFORM_BODY,
    PLATFORM_CENTRE_SITE,
    SUSPENSION_SITE,
)
from description.params import N_ARM, SystemParams

#: Physics step of the plant [s]; the control period must be an integer multiple of it.
PHYSICS_TIMESTEP = 0.001


def steps_per_period(period: float, timestep: float = PHYSICS_TIMESTEP) -> int:
    """Physics steps of `timestep` [s] in one control period `period` [s].

    Raises
    ------
    DescriptionError
        Unless `period` is positive and a whole number of steps.
    """
    if not (period > 0):
        raise DescriptionError(f"control period must be positive, got {period!r} s")
    ratio = period / timestep
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise DescriptionError(
            f"control period {period:g} s is not an integer multiple of the physics step "
            f"{timestep:g} s ({ratio:.6g} steps)"
        )
    return n


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.12g}" for v in values)


def _box_inertia(mass: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    """Diagonal inertia of a solid box of full extents sx, sy, sz [kg m^2]."""
    return (
        mass * (sy**2 + sz**2) / 12.0,
        mass * (sx**2 + sz**2) / 12.0,
        mass * (sx**2 + sy**2) / 12.0,
    )


def _cylinder_inertia(mass: float, radius: float, length: float) -> tuple[float, float, float]:
    """Diagonal inertia of a solid cylinder along z [kg m^2].

    A disc (length 0, the wrist link) sits exactly on the triangle inequality A + B >= C, which
    MuJoCo checks on the written 12-digit values: where that rounding breaks it (e.g. a link
    mass of 1.8199 kg), C is written a hair (1e-11) below A + B.
    """
    ixx = float(_fmt(mass * (3.0 * radius**2 + length**2) / 12.0))
    izz = float(_fmt(0.5 * mass * radius**2))
    if izz > 2.0 * ixx:
        izz = 2.0 * ixx * (1.0 - 1e-11)
    return (ixx, ixx, izz)


def arm_joint_offsets(params: SystemParams) -> tuple[float, ...]:
    """Distance of each arm joint from the previous one along the link axis [m].

    LWR layout: joints 1 and 2 are ``segments[0]`` apart, joints 3 and 5 sit halfway along the
    upper arm and forearm, joint 7 is at joint 6 (a wrist), the flange ``segments[3]`` beyond it.
    """
    s0, s1, s2, _ = params.arm_segments
    return (0.0, s0, s1 / 2.0, s1 / 2.0, s2 / 2.0, s2 / 2.0, 0.0)


def arm_link_lengths(params: SystemParams) -> tuple[float, ...]:
    """Length of each link, from its joint to the next joint (or to the flange) [m]."""
    offsets = arm_joint_offsets(params)
    return (*offsets[1:], params.arm_segments[3])


def build_mjcf(params: SystemParams, timestep: float = PHYSICS_TIMESTEP) -> str:
    """Return the MJCF text of the whole system for `params`."""
    p = params
    length = p.wire_length
    px, py, pz = p.platform_size
    plat_i = _box_inertia(p.platform_mass, px, py, pz)
    s = p.mass_size
    mass_x_i = _box_inertia(p.mass_x, s, s, s)
    mass_y_i = _box_inertia(p.mass_y, s, s, s)
    travel = p.rail_travel

    lines: list[str] = []
    add = lines.append
    add('<mujoco model="pendulum_platform">')
    add('  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>')
    # RK4: the plant is frictionless and smooth, and the undamped swing of the motivating
    # example must not be damped or excited by the integrator (see docs/model.md).
    add(f'  <option timestep="{timestep:.12g}" integrator="RK4" gravity="0 0 {-p.gravity:.12g}"/>')
    add("  <default>")
    add('    <geom contype="0" conaffinity="0" group="1"/>')
    add('    <joint damping="0" armature="0" frictionloss="0"/>')
    add("  </default>")
    add("  <worldbody>")
    add(f'    <site name="{SUSPENSION_SITE}" pos="0 0 0" size="0.05"/>')
    # Roll and pitch each get a gimbal body of their own: with the three hinges in one body,
    # pinocchio builds a composite joint whose Coriolis matrix disagrees with its own bias
    # forces (seen: 1.5e3 N m on C qdot at a random state). The gimbals sit at the pivot, so
    # their tiny mass adds no gravity torque and a negligible inertia.
    gimbal_i = _box_inertia(p.gimbal_mass, 0.05, 0.05, 0.05)
    for name, axis in (("roll", "1 0 0"), ("pitch", "0 1 0")):
        add(f'    <body name="{name}_gimbal" pos="0 0 0">')
        add(f'      <joint name="{name}" type="hinge" axis="{axis}"/>')
        add(
            f'      <inertial pos="0 0 0" mass="{p.gimbal_mass:.12g}" '
            f'diaginertia="{_fmt(*gimbal_i)}"/>'
        )
    add(f'    <body name="{PLATFORM_BODY}" pos="0 0 0">')
    add('      <joint name="yaw" type="hinge" axis="0 0 1"/>')
    add(
        f'      <inertial pos="0 0 {-length:.12g}" mass="{p.platform_mass:.12g}" '
        f'diaginertia="{_fmt(*plat_i)}"/>'
    )
    add(
        f'      <geom name="wire" type="capsule" fromto="0 0 0 0 0 {-length + pz / 2:.12g}" '
        'size="0.005" rgba=".3 .3 .3 1"/>'
    )
    add(
        f'      <geom name="deck" type="box" pos="0 0 {-length:.12g}" '
        f'size="{_fmt(px / 2, py / 2, pz / 2)}" rgba=".6 .6 .7 1"/>'
    )
    add(f'      <site name="{PLATFORM_CENTRE_SITE}" pos="0 0 {-length:.12g}" size="0.02"/>')
    for axis, name, mass, inertia, height in (
        ("1 0 0", "mass_x", p.mass_x, mass_x_i, p.rail_height_x),
        ("0 1 0", "mass_y", p.mass_y, mass_y_i, p.rail_height_y),
    ):
        add(f'      <body name="{name}" pos="0 0 {-length + height:.12g}">')
        add(
            f'        <joint name="{name}" type="slide" axis="{axis}" '
            f'range="{-travel:.12g} {travel:.12g}"/>'
        )
        add(f'        <inertial pos="0 0 0" mass="{mass:.12g}" diaginertia="{_fmt(*inertia)}"/>')
        add(f'        <geom type="box" size="{_fmt(s / 2, s / 2, s / 2)}" rgba=".8 .3 .2 1"/>')
        add("      </body>")
    # The arm: base frame rotated by pi about x, so its z axis points down.
    offsets = arm_joint_offsets(p)
    lengths = arm_link_lengths(p)
    indent = "      "
    for i in range(N_ARM):
        if i == 0:
            head = f'pos="0 0 {-length - p.arm_mount_depth:.12g}" quat="0 1 0 0"'
        else:
            head = f'pos="0 0 {offsets[i]:.12g}"'
        axis = "0 0 1" if i % 2 == 0 else "0 1 0"
        lim = p.arm_joint_limits[i]
        link_len = lengths[i]
        inertia = _cylinder_inertia(p.arm_link_masses[i], p.arm_link_radius, link_len)
        add(f'{indent}<body name="arm_link{i + 1}" {head}>')
        add(
            f'{indent}  <joint name="{ARM_JOINTS[i]}" type="hinge" axis="{axis}" '
            f'range="{-lim:.12g} {lim:.12g}" armature="{p.arm_armature[i]:.12g}"/>'
        )
        add(
            f'{indent}  <inertial pos="0 0 {link_len / 2:.12g}" '
            f'mass="{p.arm_link_masses[i]:.12g}" diaginertia="{_fmt(*inertia)}"/>'
        )
        if link_len > 0:
            add(
                f'{indent}  <geom type="capsule" fromto="0 0 0 0 0 {link_len:.12g}" '
                f'size="{p.arm_link_radius:.12g}" rgba="1 .55 0 1"/>'
            )
        indent += "  "
    add(f'{indent}<site name="flange" pos="0 0 {lengths[-1]:.12g}" size="0.02"/>')
    for _ in range(N_ARM):
        indent = indent[:-2]
        add(f"{indent}</body>")
    add("    </body>")
    add("    </body>")
    add("    </body>")
    add("  </worldbody>")
    add("  <actuator>")
    limits = (p.yaw_torque_limit, p.mass_force_limit, p.mass_force_limit, *p.arm_torque_limits)
    targets = ("yaw", "mass_x", "mass_y", *ARM_JOINTS)
    for name, joint, limit in zip(ACTUATORS, targets, limits, strict=True):
        add(
            f'    <motor name="{name}" joint="{joint}" gear="1" '
            f'ctrlrange="{-limit:.12g} {limit:.12g}"/>'
        )
    add("  </actuator>")
    add("</mujoco>")
    assert math.isfinite(length)
    return "\n".join(lines) + "\n"


@contextmanager
def mjcf_file(params: SystemParams) -> Iterator[str]:
    """Write the MJCF to a temporary file (for loaders that want a path) and yield its path."""
    fd, path = tempfile.mkstemp(prefix="pendulum_platform_", suffix=".xml")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(build_mjcf(params))
        yield path
    finally:
        os.unlink(path)
