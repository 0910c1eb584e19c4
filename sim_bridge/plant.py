"""The MuJoCo virtual plant: physics of the hanging platform with named accessors.

Built from the one system description (`description.mjcf`) with the plant's own parameters;
it never reads the controller's model. Commands are actuator forces/torques in the paper's
order u = [tau_yaw, tau_mx, tau_my, tau_1..tau_7], clamped to the actuator limits, and every
clamp is counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from description.mjcf import PHYSICS_TIMESTEP, build_mjcf
from description.names import ACTUATORS, JOINTS, NQ, NU, PHI, PLATFORM_BODY, QM, QP, QR
from description.params import SystemParams
from sim_bridge.errors import PlantError

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


def steps_per_period(period: float, timestep: float = PHYSICS_TIMESTEP) -> int:
    """Physics steps in one control period; raises `PlantError` unless it is a whole number."""
    if not (period > 0):
        raise PlantError(f"control period must be positive, got {period!r} s")
    ratio = period / timestep
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise PlantError(
            f"control period {period:g} s is not an integer multiple of the physics step "
            f"{timestep:g} s ({ratio:.6g} steps)"
        )
    return n


@dataclass
class SaturationCounts:
    """How many times each actuator command was clamped to its limit."""

    per_actuator: NDArray[np.int64]

    @property
    def total(self) -> int:
        return int(self.per_actuator.sum())


class MujocoPlant:
    """Physics of the platform. State in the paper's q order, SI units.

    Parameters
    ----------
    params
        The plant's (true) physical parameters.
    timestep
        Physics step [s]; 1 ms by default.
    joint_damping
        Optional viscous damping on every joint [N s/m, N m s/rad], to rehearse model error
        (the controller's model is frictionless, as in the paper).
    """

    def __init__(
        self,
        params: SystemParams,
        timestep: float = PHYSICS_TIMESTEP,
        joint_damping: float = 0.0,
    ) -> None:
        self.params = params
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(params, timestep=timestep))
        if joint_damping:
            self.model.dof_damping[:] = joint_damping
        self.data = mujoco.MjData(self.model)
        self._qadr = np.array([self.model.joint(n).qposadr[0] for n in JOINTS])
        self._vadr = np.array([self.model.joint(n).dofadr[0] for n in JOINTS])
        self._act = np.array([self.model.actuator(n).id for n in ACTUATORS])
        if self.model.nq != NQ or self.model.nu != NU:
            raise PlantError(f"MJCF has nq={self.model.nq}, nu={self.model.nu}")
        self._ctrl_lo = self.model.actuator_ctrlrange[self._act, 0].copy()
        self._ctrl_hi = self.model.actuator_ctrlrange[self._act, 1].copy()
        self._platform = self.model.body(PLATFORM_BODY).id
        self.saturation = SaturationCounts(np.zeros(NU, dtype=np.int64))
        self._last_clamped = np.zeros(NU, dtype=bool)
        self._M = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_forward(self.model, self.data)

    # ---- time -------------------------------------------------------------------------
    @property
    def timestep(self) -> float:
        """Physics step [s]."""
        return float(self.model.opt.timestep)

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return float(self.data.time)

    # ---- state ------------------------------------------------------------------------
    def reset(self, q: Vector | None = None, qdot: Vector | None = None) -> None:
        """Set the state (12,) each, zero by default, and time to 0."""
        mujoco.mj_resetData(self.model, self.data)
        if q is not None:
            self.data.qpos[self._qadr] = q
        if qdot is not None:
            self.data.qvel[self._vadr] = qdot
        mujoco.mj_forward(self.model, self.data)

    def q(self) -> Vector:
        """Generalized positions (12,) [rad, m], in the paper's order."""
        return np.array(self.data.qpos[self._qadr])

    def qdot(self) -> Vector:
        """Generalized velocities (12,) [rad/s, m/s]."""
        return np.array(self.data.qvel[self._vadr])

    def platform_angles(self) -> Vector:
        """Roll, pitch, yaw (alpha, beta, gamma) [rad]."""
        return self.q()[QP]

    def platform_tilt(self) -> Vector:
        """Roll and pitch phi = (alpha, beta) [rad]."""
        return self.q()[PHI]

    def mass_positions(self) -> Vector:
        """Positions of the two masses along their rails (2,) [m]."""
        return self.q()[QM]

    def mass_velocities(self) -> Vector:
        """Rail velocities of the two masses (2,) [m/s]."""
        return self.qdot()[QM]

    def arm_positions(self) -> Vector:
        """Arm joint angles (7,) [rad]."""
        return self.q()[QR]

    def arm_velocities(self) -> Vector:
        """Arm joint rates (7,) [rad/s]."""
        return self.qdot()[QR]

    def platform_rotation(self) -> Matrix:
        """Rotation of the platform frame in the world (3, 3), as MuJoCo computes it."""
        return np.array(self.data.xmat[self._platform]).reshape(3, 3)

    def platform_angular_velocity_body(self) -> Vector:
        """Angular velocity of the platform in its own frame (3,) [rad/s], from MuJoCo."""
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(
            self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, self._platform, vel, 1
        )
        return vel[:3].copy()

    def centre_of_mass(self) -> Vector:
        """World position of the whole system's CoM relative to the suspension point (3,) [m]."""
        return np.array(self.data.subtree_com[0])

    def mass_matrix(self) -> Matrix:
        """MuJoCo's joint-space inertia (12, 12), in the paper's order."""
        mujoco.mj_fullM(self.model, self.data, self._M)
        return np.array(self._M[np.ix_(self._vadr, self._vadr)], dtype=np.float64)

    def bias_forces(self) -> Vector:
        """C qdot + g as MuJoCo computes it (12,)."""
        return np.array(self.data.qfrc_bias[self._vadr])

    def energy(self) -> float:
        """Kinetic plus potential energy [J] (for integrator checks)."""
        mujoco.mj_energyPos(self.model, self.data)
        mujoco.mj_energyVel(self.model, self.data)
        return float(self.data.energy[0] + self.data.energy[1])

    def actuator_limits(self) -> Vector:
        """Symmetric limit of each actuator (10,) [N, N m]."""
        return np.array(self._ctrl_hi, dtype=np.float64)

    # ---- acting -----------------------------------------------------------------------
    def apply(self, u: Vector) -> Vector:
        """Hold command `u` (10,) [N, N m] until the next call; returns what was applied.

        Non-finite entries become zero and values beyond a limit are clamped; both count in
        `saturation`.
        """
        u = np.asarray(u, dtype=float)
        bad = ~np.isfinite(u)
        u = np.where(bad, 0.0, u)
        clamped = np.clip(u, self._ctrl_lo, self._ctrl_hi)
        self._last_clamped = (clamped != u) | bad
        self.saturation.per_actuator += self._last_clamped
        self.data.ctrl[self._act] = clamped
        return clamped

    def saturation_mask(self) -> NDArray[np.bool_]:
        """Which entries the last `apply` clamped (10,)."""
        return self._last_clamped.copy()

    def step(self, n: int = 1) -> None:
        """Advance `n` physics steps."""
        mujoco.mj_step(self.model, self.data, nstep=n)
