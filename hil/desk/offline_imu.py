"""The offline loop's IMU: the virtual plant's IMU error model, sampled once per control period.

There is one IMU model, `sim_bridge.imu.ImuEmulator` (bias, white noise on the attitude and on
the body rates, latency); the plant process and ``hil simulate`` both use it with the same
settings (``[plant]`` imu_noise_rad, imu_rate_noise_rad_s, imu_bias_rad, imu_latency_s) and the
same seed (imu_seed), built by `imu_error_model`.

Offline, the IMU is sampled once per control period, at the control step, exactly as the
lockstep plant does (so the noise sequence of a seed is the lockstep chain's). The latency is a
delay of the sampled values by ``imu_latency_s`` **rounded up to whole control periods** (the
emulator's queue releases a sample taken at ``t_s`` once ``t_s + latency <= t``): at 200 Hz,
20 ms is 4 periods and 7 ms becomes 10 ms. Before the first delayed sample is due, the
controller reads the first sample (the platform is taken to have rested in its initial state).

It runs every control period, so it stays on plain floats: the emulator's `FloatSample` and
`drivers.mavlink.attitude.model_angles` and `model_rates` (the receiver's formulas).
"""

from __future__ import annotations

from typing import NamedTuple

from drivers.mavlink.attitude import model_angles, model_rates
from hil.config import PlantConfig
from sim_bridge.imu import FloatSample, ImuEmulator, ImuErrorModel, Vector3
from sim_bridge.plant import MujocoPlant


def imu_error_model(p: PlantConfig) -> ImuErrorModel:
    """The IMU error model of ``[plant]`` (the plant process and the offline loop use it)."""
    return ImuErrorModel(
        angle_noise=p.imu_noise_rad,
        rate_noise=p.imu_rate_noise_rad_s,
        bias=p.imu_bias_rad,
        latency=p.imu_latency_s,
        seed=p.imu_seed,
    )


def is_perfect(errors: ImuErrorModel) -> bool:
    """True when the model adds nothing: no noise, no bias, no latency."""
    return (
        errors.angle_noise == 0.0
        and errors.rate_noise == 0.0
        and errors.latency == 0.0
        and all(b == 0.0 for b in errors.bias)
    )


class ImuReading(NamedTuple):
    """What the controller gets from the IMU at one control step.

    Attributes
    ----------
    sample
        The emulator's sample: rotation (9,) world ENU <- platform FLU row by row and FLU body
        rates (3,) [rad/s].
    angles : (3,)
        Roll, pitch, yaw (alpha, beta, gamma) of ``sample.rotation`` [rad].
    rates : (3,)
        (alpha_dot, beta_dot, gamma_dot) from the body rates [rad/s].
    """

    sample: FloatSample
    angles: Vector3
    rates: Vector3


class OfflineImu:
    """Samples the plant through `ImuEmulator` at each control step and returns what is due.

    Parameters
    ----------
    errors
        The error model (see `imu_error_model`); its seed makes the noise reproducible.
    """

    def __init__(self, errors: ImuErrorModel) -> None:
        self.errors = errors
        self._emulator = ImuEmulator(errors)
        self._latest: ImuReading | None = None

    def read(self, plant: MujocoPlant) -> ImuReading:
        """Sample `plant` now and return the newest sample whose latency has elapsed."""
        emulator = self._emulator
        emulator.sample(plant)
        due = emulator.due_floats(float(plant.data.time))
        if due:
            self._latest = self._reading(due[-1])
        elif self._latest is None:
            first = emulator.oldest_pending_floats()
            assert first is not None  # sampled just above
            self._latest = self._reading(first)
        return self._latest

    @staticmethod
    def _reading(sample: FloatSample) -> ImuReading:
        a, b, g = model_angles(sample.rotation)
        return ImuReading(sample, (a, b, g), model_rates(sample.omega_body, b, g))
