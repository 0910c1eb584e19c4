"""The offline loop's stand-in for the buses: the chain's codecs without the sockets.

`WireModel` passes the controller's inputs and outputs through exactly the encodings the HIL
chain uses (the DBC for CAN, MAVLink's float32 ATTITUDE_QUATERNION for the IMU), so that
``hil simulate --wire`` shows what the wire's resolution does to the closed loop, and a
lockstep chain run can be compared against it sample for sample. `Cia402WireModel` is the same
for the CiA 402 profile (the drives' PDO units); `wire_model` picks the configured one.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from drivers.can.assembly import CommandAssembler, FeedbackAssembler
from drivers.can.protocol import CanProtocol
from drivers.can.sequence import next_seq
from drivers.mavlink import attitude
from sim_bridge.imu import FloatSample
from sim_bridge.plant import MujocoPlant

if TYPE_CHECKING:
    from hil.config import Config

Vector = NDArray[np.float64]


def imu_through_mavlink(plant: MujocoPlant, imu: FloatSample | None) -> tuple[Vector, Vector]:
    """(angles, rates) (3,) each as the daemon reads them from the IMU's ATTITUDE_QUATERNION
    (float32); `imu` None sends the plant's exact orientation and body rates."""
    if imu is None:
        R, omega = plant.platform_rotation(), plant.platform_angular_velocity_body()
    else:
        sample_arrays = imu.as_sample()
        R, omega = sample_arrays.rotation, sample_arrays.omega_body
    att = attitude.ned_attitude(attitude.as_rot9(R), attitude.as_vec3(omega))
    q32 = np.asarray(att.quaternion, dtype=np.float32).astype(np.float64)
    rates32 = attitude.as_vec3(np.array([att.p, att.q, att.r], dtype=np.float32))
    w, x, y, z = q32.tolist()
    state = attitude.model_state(attitude.quaternion_rotation(w, x, y, z), rates32)
    angles, rates = state[:3], state[3:]
    return np.asarray(angles, dtype=float), np.asarray(rates, dtype=float)


class WireModel:
    """Sensing and actuation through the wire formats, one control period at a time."""

    def __init__(self) -> None:
        self.protocol = CanProtocol()
        self.feedback = FeedbackAssembler(self.protocol)
        self.commands = CommandAssembler(self.protocol)
        self.seq = 0

    def sense(
        self, plant: MujocoPlant, applied: Vector, imu: FloatSample | None = None
    ) -> tuple[Vector, Vector]:
        """(q, qdot) (12,) as the daemon would read them from the plant's CAN frames and IMU.

        `imu` is the emulated IMU's sample to send (`hil.desk.offline_imu`); None sends the plant's
        exact orientation and body rates (a perfect IMU).
        """
        frames = self.protocol.encode_feedback(
            plant.mass_positions(),
            plant.mass_velocities(),
            applied[1:3],
            plant.arm_positions(),
            plant.arm_velocities(),
            applied[3:10],
            self.seq,
        )
        sample = None
        for frame_id, data in frames:
            frame = self.protocol.decode(frame_id, data)
            sample = self.feedback.feed(frame, 0.0)  # type: ignore[arg-type]
        assert sample is not None
        angles, rates = imu_through_mavlink(plant, imu)
        q = np.concatenate([angles, sample.qm, sample.qr])
        qdot = np.concatenate([rates, sample.qm_dot, sample.qr_dot])
        return q, qdot

    def actuate(self, u: Vector) -> Vector:
        """The command (10,) as the drives receive it from the six command frames."""
        done = None
        for frame_id, data in self.protocol.encode_commands(u, self.seq):
            done = self.commands.feed(self.protocol.decode(frame_id, data))  # type: ignore[arg-type]
        assert done is not None
        self.seq = next_seq(self.seq)
        return np.asarray(done.u)


class Cia402WireModel:
    """`WireModel` on the CiA 402 profile (``can.profile = "cia402"``): the drives' PDO units.

    Each drive's feedback passes through its TPDOs' integers and back (position actual 0x6064
    and velocity actual 0x606C in encoder increments, by the drive's factors 0x608F / 0x6092),
    each command through the RPDO's target torque 0x6071 (per mille of the rated torque
    0x6076, int16) and the drive's clamp to its max torque 0x6072, with the emulated drives' own
    objects and conversions (`sim_bridge.cia402_nodes`), which the master reads by SDO at
    start-up. The IMU goes through MAVLink as in `WireModel`.

    Parameters
    ----------
    node_ids
        Node id of each drive, by name (`hil.config.CIA402_DRIVES`).
    eds
        The drives' EDS (None: the project's).
    """

    def __init__(self, node_ids: dict[str, int], eds: str | None = None) -> None:
        from sim_bridge.cia402_nodes import Cia402Drives

        drives = Cia402Drives(node_ids) if not eds else Cia402Drives(node_ids, eds)
        self._drives = [(d.index, d.scaling, d) for d in drives.drives]

    def sense(
        self, plant: MujocoPlant, applied: Vector, imu: FloatSample | None = None
    ) -> tuple[Vector, Vector]:
        """(q, qdot) (12,) as the daemon reads them from the drives' TPDOs and the IMU."""
        del applied  # torque actual reaches the daemon's feedback, not the law
        pos, vel = np.zeros(10), np.zeros(10)
        pos[1:3], vel[1:3] = plant.mass_positions(), plant.mass_velocities()
        pos[3:10], vel[3:10] = plant.arm_positions(), plant.arm_velocities()
        for i, sc, _ in self._drives:
            pos[i] = sc.position_si(sc.position_raw(float(pos[i])))
            vel[i] = sc.position_si(sc.position_raw(float(vel[i])))
        angles, rates = imu_through_mavlink(plant, imu)
        return np.concatenate([angles, pos[1:10]]), np.concatenate([rates, vel[1:10]])

    def actuate(self, u: Vector) -> Vector:
        """The command (10,) as the drives apply it from their RPDOs."""
        out = np.zeros(10)
        for i, sc, drive in self._drives:
            out[i] = drive.torque_of(sc.torque_raw(float(u[i])))
        return out


def wire_model(cfg: Config) -> WireModel | Cia402WireModel:
    """The wire of `cfg`'s drive profile (``can.profile``): the DBC's, or CiA 402's PDOs."""
    if cfg.can.profile != "cia402":
        return WireModel()
    from hil.config import CIA402_DRIVES

    c = cfg.can.cia402
    return Cia402WireModel({n: getattr(c.node_ids, n) for n in CIA402_DRIVES}, c.eds or None)
