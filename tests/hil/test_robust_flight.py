"""The robust law flies plants that are not its model, with a real IMU (offline, MuJoCo truth).

Each test runs `hil.simulate.run_closed_loop` on a plant or IMU of issue 7's list and asserts
what a user of the platform would check, with bounds a regression breaks (the measured values
at the time of writing are in the comments). Each run is as long as the asserted behaviour needs
with a margin (every bound held already 10 s earlier when this was measured), not longer: the
default test run flies all of them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position
from hil.config import config_from_mapping
from hil.simulate import ClosedLoopRun, Scenario, run_closed_loop

PAPER_QR = (np.pi / 4, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0)
ARM = (2.5, 2.5, 2.5, 2.5, 2.0, 2.0, 1.0)


def fly(
    law: str,
    duration: float,
    plant: dict[str, Any] | None = None,
    imu: dict[str, Any] | None = None,
    tilt: float = 0.0,
) -> tuple[ClosedLoopRun, np.ndarray]:
    data: dict[str, Any] = {"controller": {"law": law}, "plant": dict(imu or {})}
    if plant:
        data["model"] = {"plant": plant}
    cfg = config_from_mapping(data)
    run = run_closed_loop(cfg, law, Scenario(duration, 0.0, PAPER_QR, tilt, tilt))
    true_qm = balancing_mass_position(PlatformDynamics(cfg.plant_model), run.targets.qr_des)
    return run, true_qm


def last(run: ClosedLoopRun, names: list[str], seconds: float) -> np.ndarray:
    sel = run.log.t >= run.log.t[-1] - seconds
    return np.asarray(run.log.stack(names)[sel])


def test_a_10_percent_heavier_arm_is_held_on_target_and_balanced() -> None:
    run, true_qm = fly("robust", 60.0, plant={"arm_link_masses": [m * 1.1 for m in ARM]})
    qr = last(run, [f"q{i}" for i in range(1, 8)], 10.0)
    assert np.abs(qr - run.targets.qr_des).max() < 5e-3  # 0.3 mrad (proposed: 1.5 rad sag)
    tilt = last(run, ["alpha", "beta"], 10.0)
    assert np.abs(tilt).max() < 1e-3  # level: 0.14 mrad
    qm = last(run, ["qm_x", "qm_y"], 10.0).mean(axis=0)
    # the model's balancing point is 31 mm off; the law finds the true one (within 2 mm)
    assert np.abs(qm - true_qm).max() < 0.012
    assert np.abs(true_qm - run.targets.qm_star).max() > 0.02


def test_the_paper_law_loses_the_arm_on_the_same_plant() -> None:
    run, _ = fly("proposed", 15.0, plant={"arm_link_masses": [m * 1.1 for m in ARM]})
    qr = last(run, [f"q{i}" for i in range(1, 8)], 5.0)
    assert np.abs(qr - run.targets.qr_des).max() > 0.1  # 1.0 rad: what integral action is for


def test_imu_noise_does_not_become_mass_motion() -> None:
    noisy, _ = fly("robust", 50.0, imu={"imu_noise_rad": 1e-3, "imu_seed": 3})
    clean, _ = fly("robust", 50.0)
    tilt = last(noisy, ["alpha", "beta"], 30.0) - last(clean, ["alpha", "beta"], 30.0)
    assert float(np.sqrt(np.mean(tilt**2))) < 1e-3  # tilt RMS the noise causes: 0.06 mrad
    qm = last(noisy, ["qm_x", "qm_y"], 30.0) - last(clean, ["qm_x", "qm_y"], 30.0)
    assert float(np.sqrt(np.mean(qm**2, axis=0)).max()) < 0.01  # mass motion RMS: 2.6 mm
    assert noisy.measured[:, :2].std() > 5e-4  # the controller really saw the noise (1.5 mrad)


@pytest.mark.parametrize("bias", [1e-3, -1e-3])
def test_an_imu_bias_levels_the_platform_per_the_imu(bias: float) -> None:
    run, _ = fly("robust", 60.0, imu={"imu_bias_rad": [bias, bias, 0.0]})
    tilt = last(run, ["alpha", "beta"], 10.0).mean(axis=0)
    # the IMU reads tilt + bias; levelled per the IMU means a true tilt of -bias (within 0.05 mrad)
    np.testing.assert_allclose(tilt, [-bias, -bias], atol=0.35e-3)


def test_a_large_swing_stays_off_the_end_stops_and_within_the_force_limits() -> None:
    run, _ = fly("robust", 45.0, tilt=0.05)
    qm = np.abs(run.log.stack(["qm_x", "qm_y"]))
    assert qm.max() < run.rail_travel - 0.04  # the swing mode uses the stroke to 0.75 m
    u = np.abs(run.log.stack(["u_mx", "u_my"]))
    assert u.max() <= run.actuator_limits[1] + 1e-9
    assert run.plant_saturations == 0
    xc = np.hypot(run.log["xc"], run.log["yc"])
    early, late = xc[run.log.t <= 10.0].max(), xc[run.log.t >= run.log.t[-1] - 10.0].max()
    assert early - late > 0.06  # the CoM swing shrinks, by 0.09 m (0.7 m of amplitude to start)
