"""The MuJoCo plant: integrator choice, control period, command limits, accessors."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from description.params import SystemParams
from sim_bridge.errors import PlantError
from sim_bridge.plant import MujocoPlant, steps_per_period


def test_rk4_keeps_the_free_swing_energy(params: SystemParams) -> None:
    # Frictionless plant, end stops off so nothing dissipates: a 60 s free swing must keep
    # its energy. (Measured: RK4 drifts ~1e-8 J; semi-implicit Euler gains ~22 J, three times
    # the swing's own 7.4 J, which would fake an unstable law.)
    plant = MujocoPlant(params)
    assert plant.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert plant.timestep == pytest.approx(1e-3)
    plant.model.jnt_limited[:] = 0
    q0 = np.zeros(12)
    q0[:2] = [0.05, 0.03]
    plant.reset(q0)
    e0 = plant.energy()
    plant.step(60_000)
    assert plant.time == pytest.approx(60.0)
    assert abs(plant.energy() - e0) < 1e-5
    assert np.max(np.abs(plant.platform_tilt())) > 0.01  # still swinging


def test_control_period_must_be_whole_physics_steps() -> None:
    assert steps_per_period(0.005) == 5
    assert steps_per_period(0.001) == 1
    with pytest.raises(
        PlantError, match=r"0.0025 s is not an integer multiple of the physics step"
    ):
        steps_per_period(0.0025)
    with pytest.raises(PlantError, match="must be positive"):
        steps_per_period(0.0)


def test_commands_are_clamped_and_counted(params: SystemParams) -> None:
    plant = MujocoPlant(params)
    u = np.zeros(10)
    u[1] = 1000.0  # mass x force, limit 300 N
    u[3] = -500.0  # arm joint 1, limit 176 N m
    u[4] = float("nan")
    applied = plant.apply(u)
    assert applied[1] == 300.0 and applied[3] == -176.0 and applied[4] == 0.0
    assert plant.saturation.total == 3
    assert list(np.flatnonzero(plant.saturation.per_actuator)) == [1, 3, 4]
    np.testing.assert_array_equal(plant.actuator_limits()[:3], [50.0, 300.0, 300.0])


def test_forces_move_what_they_name(params: SystemParams) -> None:
    plant = MujocoPlant(params)
    plant.reset()
    u = np.zeros(10)
    u[1] = 20.0  # push mass x along +x
    plant.apply(u)
    plant.step(200)
    assert plant.mass_positions()[0] > 0.01
    assert abs(plant.mass_positions()[1]) < 1e-6
    assert plant.mass_velocities()[0] > 0
    # the reaction tilts the platform (pitch) and shifts nothing else much
    assert abs(plant.platform_tilt()[1]) > 1e-5


def test_end_stops_hold_the_masses(params: SystemParams) -> None:
    plant = MujocoPlant(params)
    u = np.zeros(10)
    u[2] = 100.0
    plant.apply(u)
    plant.step(3000)
    assert plant.mass_positions()[1] == pytest.approx(0.8, abs=0.01)
