"""The offline loop's stand-in for the buses: the chain's codecs without the sockets.

`WireModel` passes the controller's inputs and outputs through exactly the encodings the HIL
chain uses (the DBC for CAN, MAVLink's float32 ATTITUDE_QUATERNION for the IMU), so that
``hil simulate --wire`` shows what the wire's resolution does to the closed loop, and a
lockstep chain run can be compared against it sample for sample.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from drivers.can.assembly import CommandAssembler, FeedbackAssembler
from drivers.can.protocol import CanProtocol
from drivers.can.sequence import next_seq
from drivers.mavlink import attitude
from sim_bridge.imu import FloatSample
from sim_bridge.plant import MujocoPlant

Vector = NDArray[np.float64]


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

        `imu` is the emulated IMU's sample to send (`hil.offline_imu`); None sends the plant's
        exact orientation and body rates (a perfect IMU).
        """
        frames = self.protocol.encode_feedback_data(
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
            frame = self.protocol.decode_data(frame_id, data)
            sample = self.feedback.feed(frame, 0.0)  # type: ignore[arg-type]
        assert sample is not None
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
        q = np.concatenate([state[:3], sample.qm, sample.qr])
        qdot = np.concatenate([state[3:], sample.qm_dot, sample.qr_dot])
        return q, qdot

    def actuate(self, u: Vector) -> Vector:
        """The command (10,) as the drives receive it from the six command frames."""
        done = None
        for frame_id, data in self.protocol.encode_commands_data(u, self.seq):
            done = self.commands.feed(self.protocol.decode_data(frame_id, data))  # type: ignore[arg-type]
        assert done is not None
        self.seq = next_seq(self.seq)
        return np.asarray(done.u)
