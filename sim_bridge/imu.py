"""The emulated IMU: samples the plant's orientation, adds bias, noise and latency (PX4-style
fault injection lives here, in the simulator, not in the flight code)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_bridge.plant import MujocoPlant

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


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


def _small_rotation(rx: float, ry: float, rz: float) -> Matrix:
    """Rotation Rx(rx) Ry(ry) Rz(rz)."""
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return np.asarray(Rx @ Ry @ Rz)


class ImuEmulator:
    """Turns the plant's true orientation into the IMU's samples.

    `sample(plant)` measures now; `due(time)` returns the samples whose latency has elapsed at
    simulated `time` [s], oldest first. With zero latency a sample is due at once.
    """

    def __init__(self, errors: ImuErrorModel) -> None:
        self.errors = errors
        self._rng = np.random.default_rng(errors.seed)
        self._bias_rot = _small_rotation(*errors.bias)
        self._queue: deque[tuple[float, ImuSample]] = deque()

    def sample(self, plant: MujocoPlant) -> None:
        """Measure the plant now and queue the sample for transmission after the latency."""
        e = self.errors
        R = plant.platform_rotation() @ self._bias_rot
        if e.angle_noise > 0:
            R = R @ _small_rotation(*self._rng.normal(scale=e.angle_noise, size=3))
        omega = plant.platform_angular_velocity_body()
        if e.rate_noise > 0:
            omega = omega + self._rng.normal(scale=e.rate_noise, size=3)
        t = plant.time
        self._queue.append((t + e.latency, ImuSample(round(t * 1000.0), R, omega)))

    def oldest_pending(self) -> ImuSample | None:
        """The oldest sample still waiting out its latency, or None (it stays queued)."""
        return self._queue[0][1] if self._queue else None

    def due(self, time: float) -> list[ImuSample]:
        """Samples to transmit at simulated `time` [s]."""
        out = []
        while self._queue and self._queue[0][0] <= time + 1e-9:
            out.append(self._queue.popleft()[1])
        return out
