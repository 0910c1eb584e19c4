"""Names and order of the generalized coordinates, shared by plant, controller and logs."""

from __future__ import annotations

from description.params import N_ARM

#: The paper's q = [alpha beta gamma | m_x m_y | q_1..q_7]: joint names in the MJCF, in order.
ARM_JOINTS: tuple[str, ...] = tuple(f"arm_q{i + 1}" for i in range(N_ARM))
JOINTS: tuple[str, ...] = ("roll", "pitch", "yaw", "mass_x", "mass_y", *ARM_JOINTS)
NQ = len(JOINTS)  # 12

#: Slices of q (and of qdot) by part.
PHI = slice(0, 2)  # roll alpha, pitch beta [rad]
YAW = 2  # gamma [rad]
QP = slice(0, 3)  # platform angles [rad]
QM = slice(3, 5)  # moving masses [m]
QR = slice(5, NQ)  # arm joints [rad]
ACTUATED = slice(2, NQ)  # y = B^T q = [gamma, q_m, q_r]

#: Actuators, in the order of the paper's u = [tau_yaw, tau_m (2), tau_r (7)].
ACTUATORS: tuple[str, ...] = (
    "yaw_torque",
    "mass_x_force",
    "mass_y_force",
    *(f"arm_tau{i + 1}" for i in range(N_ARM)),
)
NU = len(ACTUATORS)  # 10

#: Body and site names that the plant's accessors use.
PLATFORM_BODY = "platform"
PLATFORM_CENTRE_SITE = "platform_centre"
SUSPENSION_SITE = "suspension"
