"""The MuJoCo virtual plant: physics of the hanging platform with named accessors.

Built from the one system description (`description.mjcf`) with the plant's own parameters;
it never reads the controller's model. Commands are actuator forces/torques in the paper's
order u = [tau_yaw, tau_mx, tau_my, tau_1..tau_7], clamped to the actuator limits, and every
clamp is counted.

Brakes: the mass drives and the arm joints have holding brakes, modelled as what a spring-applied
friction brake is, dry friction with a holding limit: MuJoCo's joint friction loss
(`dof_frictionloss`) on the braked joint, at the drive's holding force or torque (its actuator
limit by default: 300 N per mass, 176/176/100/100/100/38/38 N m on the arm). Below the limit the
joint does not move (the constraint is made stiff, solref 2 ms, and the no-slip pass removes
the creep of the soft constraint: measured 0.09 mrad in 3 s on arm joint 2 under its 59 N m
gravity load); above it, it slips against the holding force, as a real brake does. A brake
engages `brake_engage_s` of simulated time after it is requested (a real one takes tens of
milliseconds) and releases at once. The yaw propeller has no brake.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from description.errors import DescriptionError
from description.mjcf import PHYSICS_TIMESTEP, build_mjcf
from description.mjcf import steps_per_period as _steps_per_period
from description.names import ACTUATORS, JOINTS, NQ, NU, PHI, PLATFORM_BODY, QM, QR
from description.params import SystemParams
from sim_bridge.errors import PlantError

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

_BITS = 1 << np.arange(NU)  # u's entry i -> bit i of `MujocoPlant.brake_mask`


def steps_per_period(period: float, timestep: float = PHYSICS_TIMESTEP) -> int:
    """Physics steps in one control period; raises `PlantError` unless it is a whole number.

    The arithmetic is `description.mjcf.steps_per_period` (shared with the config check).
    """
    try:
        return _steps_per_period(period, timestep)
    except DescriptionError as exc:
        raise PlantError(str(exc)) from None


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
        brake_engage_s: float = 0.02,
    ) -> None:
        self.params = params
        self.brake_engage_s = brake_engage_s
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(params, timestep=timestep))
        if joint_damping:
            self.model.dof_damping[:] = joint_damping
        self.data = mujoco.MjData(self.model)
        self._qadr = np.array([self.model.joint(n).qposadr[0] for n in JOINTS])
        self._vadr = np.array([self.model.joint(n).dofadr[0] for n in JOINTS])
        self._act = np.array([self.model.actuator(n).id for n in ACTUATORS])
        if self.model.nq != NQ or self.model.nu != NU:
            raise PlantError(f"MJCF has nq={self.model.nq}, nu={self.model.nu}")
        # q, qdot and u in MuJoCo's own order (`read_state` and `apply` copy without indexing)
        self._identity = bool(
            np.array_equal(self._qadr, np.arange(NQ))
            and np.array_equal(self._vadr, np.arange(NQ))
            and np.array_equal(self._act, np.arange(NU))
            and self.model.nv == NQ
        )
        self._ctrl_lo = self.model.actuator_ctrlrange[self._act, 0].copy()
        self._ctrl_hi = self.model.actuator_ctrlrange[self._act, 1].copy()
        self._platform = self.model.body(PLATFORM_BODY).id
        self.saturation = SaturationCounts(np.zeros(NU, dtype=np.int64))
        self._last_clamped = np.zeros(NU, dtype=bool)
        self._zeros_u = np.zeros(NU)
        self._M = np.zeros((self.model.nv, self.model.nv))
        # Brakes act on u's entries 1..9 (masses, arm): generalized coordinates 3..11.
        self._brake_dofs = self._vadr[2 + np.arange(1, NU)]
        self.brake_holding = self.actuator_limits()[1:].copy()
        self.model.dof_solref[self._brake_dofs] = (2 * timestep, 1.0)
        self.model.dof_solimp[self._brake_dofs] = (0.99, 0.999, 0.001, 0.5, 2.0)
        self.model.opt.noslip_iterations = 10
        self._brake_request = np.zeros(NU, dtype=bool)
        self._brake_since = np.full(NU, np.inf)
        self._brake_on = np.zeros(NU, dtype=bool)
        self._brake_on.setflags(write=False)
        self._brakes_settled = True  # every brake is as requested (`step`'s fast path)
        self._brakes_checked_at = math.nan  # simulated time of the last `_update_brakes`
        self._brake_bits = 0
        #: Times each brake engaged.
        self.brake_engagements = np.zeros(NU, dtype=np.int64)
        #: External wrench on the platform: force (3,) [N] and torque (3,) [N m], world frame.
        self.external_wrench = np.zeros(6)
        #: The payload the arm carries at its flange [kg] (`add_arm_payload`).
        self.payload = 0.0
        # the last arm body's own mass, CoM and inertia, and the flange (`add_arm_payload`)
        self._tool_own: tuple[float, Vector, Vector, Vector] | None = None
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

    def read_state(self, q_out: Vector, qdot_out: Vector) -> None:
        """`q` and `qdot` (12,) each into the given arrays (a loop's preallocated rows)."""
        if self._identity:  # the MJCF's order is the paper's: a plain copy, no gather
            q_out[:] = self.data.qpos
            qdot_out[:] = self.data.qvel
        else:
            np.take(self.data.qpos, self._qadr, out=q_out)
            np.take(self.data.qvel, self._vadr, out=qdot_out)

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
        if math.isfinite(u.dot(self._zeros_u)):  # 0 * x is NaN for x inf or NaN only
            clamped: Vector = np.maximum(u, self._ctrl_lo)  # np.clip's result, at 60 % of its cost
            np.minimum(clamped, self._ctrl_hi, out=clamped)
            np.not_equal(clamped, u, out=self._last_clamped)
        else:
            bad = ~np.isfinite(u)
            u = np.where(bad, 0.0, u)
            clamped = np.clip(u, self._ctrl_lo, self._ctrl_hi)
            self._last_clamped = (clamped != u) | bad
        np.add(self.saturation.per_actuator, self._last_clamped, out=self.saturation.per_actuator)
        if self._identity:
            self.data.ctrl[:] = clamped
        else:
            self.data.ctrl[self._act] = clamped
        return clamped

    def saturation_mask(self) -> NDArray[np.bool_]:
        """Which entries the last `apply` clamped (10,)."""
        return self._last_clamped.copy()

    def set_brakes(self, request: NDArray[np.bool_]) -> None:
        """Ask for the brakes of u's entries (10,) (entry 0, yaw, has none and is ignored).

        A newly requested brake engages `brake_engage_s` later (simulated time); a brake no
        longer requested releases at once. Asking again for the brakes already asked for, at
        the simulated time they were last updated at, changes nothing and returns at once.
        """
        req = np.asarray(request, dtype=bool).copy()
        req[0] = False
        if self.data.time == self._brakes_checked_at and np.array_equal(req, self._brake_request):
            return
        new = req & ~self._brake_request
        self._brake_since[new] = self.time
        self._brake_since[~req] = np.inf
        self._brake_request = req
        self._update_brakes()

    def brakes_engaged(self) -> NDArray[np.bool_]:
        """Which brakes hold now (10,) (entry 0 always False)."""
        return self._brake_on.copy()

    @property
    def brakes_on(self) -> NDArray[np.bool_]:
        """`brakes_engaged` without the copy: a read-only array, replaced when a brake changes."""
        return self._brake_on

    @property
    def brake_mask(self) -> int:
        """The engaged brakes as a bit mask: bit i for u's entry i (the log's ``brakes``)."""
        return self._brake_bits

    def _update_brakes(self) -> None:
        t = self.data.time
        on = self._brake_request & (t - self._brake_since >= self.brake_engage_s - 1e-12)
        if not np.array_equal(on, self._brake_on):
            self.brake_engagements += on & ~self._brake_on
            on.setflags(write=False)
            self._brake_on = on
            self._brake_bits = int(np.dot(on, _BITS))
            self.model.dof_frictionloss[self._brake_dofs] = np.where(
                on[1:], self.brake_holding, 0.0
            )
        self._brakes_settled = np.array_equal(self._brake_on, self._brake_request)
        self._brakes_checked_at = t

    def set_external_wrench(self, force: Vector, torque: Vector) -> None:
        """An external force (3,) [N] and torque (3,) [N m] on the platform (world frame)."""
        self.external_wrench[:3] = force
        self.external_wrench[3:] = torque
        self.data.xfrc_applied[self._platform] = self.external_wrench

    def add_arm_payload(self, mass: float) -> None:
        """Add `mass` [kg] at the arm's flange (a picked-up payload; negative drops it).

        The payload is a point mass at the flange site of the arm's last body: the body's mass,
        centre of mass (`body_ipos`, along the flange axis) and inertia about it (parallel
        axes) are recomputed from the body's own and the payload carried in all. MuJoCo derives
        the composite inertias and the CoM from these at every step, so nothing else needs
        recomputing (`mj_setConst` would also reset the state to qpos0).
        """
        m = self.model
        body = self._tool_body()
        if self._tool_own is None:
            site = m.site("flange").id
            if int(m.site_bodyid[site]) != body or not np.array_equal(
                m.body_iquat[body], [1, 0, 0, 0]
            ):
                raise PlantError(
                    "the flange must lie on the last arm body, its inertia axis-aligned"
                )
            self._tool_own = (
                float(m.body_mass[body]),
                m.body_ipos[body].copy(),
                m.body_inertia[body].copy(),
                m.site_pos[site].copy(),
            )
        own_mass, own_com, own_inertia, flange = self._tool_own
        self.payload = max(0.0, self.payload + float(mass))
        total = own_mass + self.payload
        com = (own_mass * own_com + self.payload * flange) / total
        inertia = own_inertia.copy()
        for point, weight in ((own_com, own_mass), (flange, self.payload)):
            d = point - com
            inertia += weight * (float(d @ d) - d * d)  # parallel axes, principal diagonal
        m.body_mass[body] = total
        m.body_ipos[body] = com
        m.body_inertia[body] = inertia

    def _tool_body(self) -> int:
        """Id of the arm's last body (the one its seventh joint moves)."""
        return int(self.model.jnt_bodyid[self.model.joint(JOINTS[-1]).id])

    def step(self, n: int = 1) -> None:
        """Advance `n` physics steps (brakes engage on the step their delay ends)."""
        if self._brakes_settled:  # no brake is waiting for its delay
            mujoco.mj_step(self.model, self.data, nstep=n)
            return
        for _ in range(n):
            self._update_brakes()
            mujoco.mj_step(self.model, self.data)
        self._update_brakes()
