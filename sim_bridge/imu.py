"""The emulated IMU: samples the plant's orientation, adds bias, noise and latency (PX4-style
fault injection lives here, in the simulator, not in the flight code).

The emulator runs once per control period in the offline loop and the lockstep plant, so it
works on plain Python floats (numpy's overhead on 3-vectors and 3x3 matrices is several times
the arithmetic) and allocates nothing per sample but the sample itself: the noise of a run is
drawn in blocks of `NOISE_BLOCK` samples from the model's seeded generator, in the order the
per-sample draws took (angles then rates, three each), so a seed gives the same noise values
whatever the block size.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np
from numpy.typing import NDArray

from description.names import PLATFORM_BODY
from sim_bridge.plant import MujocoPlant

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]
#: A rotation (3, 3) as its nine entries, row by row.
Rotation9 = tuple[float, float, float, float, float, float, float, float, float]
Vector3 = tuple[float, float, float]

#: Samples of noise drawn from the generator at once.
NOISE_BLOCK = 512
_IDENTITY: Rotation9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class ImuErrorModel:
    """How the emulated IMU differs from the truth.

    Attributes
    ----------
    angle_noise
        White noise on roll, pitch, yaw (1 sigma) [rad], applied as a small rotation.
    rate_noise
        White noise on each body rate (1 sigma) [rad/s].
    bias : (3,)
        Constant roll, pitch, yaw offsets [rad] (a misaligned mounting).
    latency
        Delay between the measurement and its transmission [s].
    seed
        Seed of the noise generator (runs are reproducible).
    """

    angle_noise: float = 0.0
    rate_noise: float = 0.0
    bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    latency: float = 0.0
    seed: int = 1


@dataclass(frozen=True)
class ImuSample:
    """One measurement as the IMU would send it.

    Attributes
    ----------
    time_boot_ms
        Measurement time on the IMU's clock (the plant's simulated time) [ms].
    rotation : (3, 3)
        World (ENU) <- platform (FLU) rotation as measured.
    omega_body : (3,)
        Body angular velocity in the platform frame (FLU) as measured [rad/s].
    """

    time_boot_ms: int
    rotation: Matrix
    omega_body: Vector


class FloatSample(NamedTuple):
    """One measurement as plain floats (what the emulator queues).

    Attributes
    ----------
    time_boot_ms
        Measurement time on the IMU's clock (the plant's simulated time) [ms].
    rotation : (9,)
        World (ENU) <- platform (FLU) rotation as measured, row by row.
    omega_body : (3,)
        Body angular velocity in the platform frame (FLU) as measured [rad/s].
    """

    time_boot_ms: int
    rotation: Rotation9
    omega_body: Vector3

    def as_sample(self) -> ImuSample:
        """The same measurement with numpy arrays (rotation (3, 3), rates (3,))."""
        return ImuSample(
            self.time_boot_ms,
            np.array(self.rotation).reshape(3, 3),
            np.array(self.omega_body),
        )


def _rotation9(rx: float, ry: float, rz: float) -> Rotation9:
    """Rotation Rx(rx) Ry(ry) Rz(rz), row by row."""
    cx, sx = math.cos(rx), math.sin(rx)
    cy, sy = math.cos(ry), math.sin(ry)
    cz, sz = math.cos(rz), math.sin(rz)
    sxsy, cxsy = sx * sy, cx * sy
    return (
        cy * cz,
        -cy * sz,
        sy,
        sxsy * cz + cx * sz,
        cx * cz - sxsy * sz,
        -sx * cy,
        sx * sz - cxsy * cz,
        cxsy * sz + sx * cz,
        cx * cy,
    )


def _product9(a: Rotation9, b: Rotation9) -> Rotation9:
    """The matrix product ``a b`` of two (3, 3) matrices given row by row."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (
        a0 * b0 + a1 * b3 + a2 * b6,
        a0 * b1 + a1 * b4 + a2 * b7,
        a0 * b2 + a1 * b5 + a2 * b8,
        a3 * b0 + a4 * b3 + a5 * b6,
        a3 * b1 + a4 * b4 + a5 * b7,
        a3 * b2 + a4 * b5 + a5 * b8,
        a6 * b0 + a7 * b3 + a8 * b6,
        a6 * b1 + a7 * b4 + a8 * b7,
        a6 * b2 + a7 * b5 + a8 * b8,
    )


def _small_rotation(rx: float, ry: float, rz: float) -> Matrix:
    """Rotation Rx(rx) Ry(ry) Rz(rz) (3, 3)."""
    return np.array(_rotation9(rx, ry, rz)).reshape(3, 3)


class ImuEmulator:
    """Turns the plant's true orientation into the IMU's samples.

    `sample(plant)` measures now; `due(time)` returns the samples whose latency has elapsed at
    simulated `time` [s], oldest first. With zero latency a sample is due at once. `due_floats`
    and `oldest_pending_floats` are the same as plain floats (`FloatSample`), for a caller that
    converts them itself.
    """

    def __init__(self, errors: ImuErrorModel) -> None:
        self.errors = errors
        self._rng = np.random.default_rng(errors.seed)
        self._bias: Rotation9 | None = (
            _rotation9(*errors.bias) if any(b != 0.0 for b in errors.bias) else None
        )
        self._angle_noise = errors.angle_noise if errors.angle_noise > 0 else 0.0
        self._rate_noise = errors.rate_noise if errors.rate_noise > 0 else 0.0
        self._n_angle = 3 if self._angle_noise else 0
        self._width = self._n_angle + (3 if self._rate_noise else 0)
        self._noise: list[list[float]] = []
        self._next_noise = 0
        self._latency = float(errors.latency)
        # the plant's MjData last sampled, its platform body and that body's rows of xmat and
        # of cvel's rotation part (views)
        self._data: mujoco.MjData | None = None
        self._body = 0
        self._xmat = np.eye(3).ravel()
        self._cvel_rot = np.zeros(3)
        self._queue: deque[tuple[float, FloatSample]] = deque()

    def _draw(self) -> list[float]:
        """The next sample's noise: angles [rad] then rates [rad/s], as configured."""
        if self._next_noise == len(self._noise):
            block = self._rng.standard_normal((NOISE_BLOCK, self._width))
            # scale * z: what Generator.normal(scale=...) computes for each draw
            block[:, : self._n_angle] *= self._angle_noise
            block[:, self._n_angle :] *= self._rate_noise
            self._noise = block.tolist()
            self._next_noise = 0
        row = self._noise[self._next_noise]
        self._next_noise += 1
        return row

    def sample(self, plant: MujocoPlant) -> None:
        """Measure the plant now and queue the sample for transmission after the latency."""
        data = plant.data
        if data is not self._data:
            self._data = data
            self._body = int(plant.model.body(PLATFORM_BODY).id)
            self._xmat = data.xmat[self._body]
            self._cvel_rot = data.cvel[self._body, :3]
        R: Rotation9 = tuple(self._xmat.tolist())  # type: ignore[assignment]
        # the body rates: mj_objectVelocity(..., flg_local=1)'s rotation part, xmat^T cvel[:3],
        # in its order of operations (the same numbers, without a call into MuJoCo per sample)
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = R
        c0, c1, c2 = self._cvel_rot.tolist()
        wx = r0 * c0 + r3 * c1 + r6 * c2
        wy = r1 * c0 + r4 * c1 + r7 * c2
        wz = r2 * c0 + r5 * c1 + r8 * c2
        if self._bias is not None:
            R = _product9(R, self._bias)
        if self._width:
            k = self._next_noise  # `_draw`, without its call while the block lasts
            if k < len(self._noise):
                noise = self._noise[k]
                self._next_noise = k + 1
            else:
                noise = self._draw()
            if self._angle_noise:
                R = _product9(R, _rotation9(noise[0], noise[1], noise[2]))
            if self._rate_noise:
                n = self._n_angle
                wx, wy, wz = wx + noise[n], wy + noise[n + 1], wz + noise[n + 2]
        t = float(data.time)
        self._queue.append((t + self._latency, FloatSample(round(t * 1000.0), R, (wx, wy, wz))))

    def oldest_pending_floats(self) -> FloatSample | None:
        """The oldest sample still waiting out its latency, or None (it stays queued)."""
        return self._queue[0][1] if self._queue else None

    def oldest_pending(self) -> ImuSample | None:
        """`oldest_pending_floats` as an `ImuSample`."""
        first = self.oldest_pending_floats()
        return None if first is None else first.as_sample()

    def due_floats(self, time: float) -> list[FloatSample]:
        """Samples to transmit at simulated `time` [s], oldest first."""
        out = []
        queue, until = self._queue, time + 1e-9
        while queue and queue[0][0] <= until:
            out.append(queue.popleft()[1])
        return out

    def due(self, time: float) -> list[ImuSample]:
        """Samples to transmit at simulated `time` [s], oldest first."""
        return [s.as_sample() for s in self.due_floats(time)]
