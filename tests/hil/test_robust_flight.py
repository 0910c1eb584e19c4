"""The robust law flies plants that are not its model, with a real IMU (offline, MuJoCo truth).

Each test runs `hil.desk.simulate.run_closed_loop` on a plant or an IMU a platform owner meets and
asserts what they would check, with bounds about twice the measured values (in the comments),
so that a regression breaks them. Each run is as long as the asserted behaviour needs with a
margin, not longer: the default test run flies all of them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position
from description.state_log import StateLog
from hil.config import config_from_mapping
from hil.desk.analysis import SettleLimits, judge, level_tilt
from hil.desk.demo import DEMO_IMU, DEMO_PLANT
from hil.desk.simulate import ClosedLoopRun, Scenario, run_closed_loop

PAPER_QR = (np.pi / 4, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0)
ARM = (2.5, 2.5, 2.5, 2.5, 2.0, 2.0, 1.0)


def fly(
    law: str,
    duration: float,
    plant: dict[str, Any] | None = None,
    imu: dict[str, Any] | None = None,
    tilt: float = 0.0,
    pitch: float | None = None,
) -> tuple[ClosedLoopRun, np.ndarray]:
    data: dict[str, Any] = {"controller": {"law": law}, "plant": dict(imu or {})}
    if plant:
        data["model"] = {"plant": plant}
    cfg = config_from_mapping(data)
    scenario = Scenario(duration, 0.0, PAPER_QR, tilt, tilt if pitch is None else pitch)
    run = run_closed_loop(cfg, law, scenario)
    true_qm = balancing_mass_position(PlatformDynamics(cfg.plant_model), run.targets.qr_des)
    return run, true_qm


def last(run: ClosedLoopRun, names: list[str], seconds: float) -> np.ndarray:
    sel = run.log.t >= run.log.t[-1] - seconds
    return np.asarray(run.log.stack(names)[sel])


def test_a_10_percent_heavier_arm_is_held_on_target_and_balanced() -> None:
    run, true_qm = fly("robust", 60.0, plant={"arm_link_masses": [m * 1.1 for m in ARM]})
    qr = last(run, [f"q{i}" for i in range(1, 8)], 10.0)
    assert np.abs(qr - run.targets.qr_des).max() < 0.5e-3  # 0.22 mrad (proposed: 1.5 rad sag)
    tilt = last(run, ["alpha", "beta"], 10.0)
    assert np.abs(tilt).max() < 1e-3  # level: 0.48 mrad
    qm = last(run, ["qm_x", "qm_y"], 10.0).mean(axis=0)
    # the model's balancing point is 31 mm off; the law finds the true one (within 0.9 mm)
    assert np.abs(qm - true_qm).max() < 2e-3
    assert np.abs(true_qm - run.targets.qm_star).max() > 0.02


def test_the_paper_law_loses_the_arm_on_the_same_plant() -> None:
    run, _ = fly("proposed", 15.0, plant={"arm_link_masses": [m * 1.1 for m in ARM]})
    qr = last(run, [f"q{i}" for i in range(1, 8)], 5.0)
    assert np.abs(qr - run.targets.qr_des).max() > 0.1  # 1.0 rad: what integral action is for


@pytest.mark.long
def test_imu_noise_does_not_become_mass_motion() -> None:
    noisy, _ = fly("robust", 50.0, imu={"imu_noise_rad": 1e-3, "imu_seed": 3})
    clean, _ = fly("robust", 50.0)
    tilt = last(noisy, ["alpha", "beta"], 30.0) - last(clean, ["alpha", "beta"], 30.0)
    assert float(np.sqrt(np.mean(tilt**2))) < 0.05e-3  # tilt RMS the noise causes: 0.018 mrad
    qm = last(noisy, ["qm_x", "qm_y"], 30.0) - last(clean, ["qm_x", "qm_y"], 30.0)
    assert float(np.sqrt(np.mean(qm**2, axis=0)).max()) < 2e-3  # mass motion RMS: 0.86 mm
    assert noisy.measured[:, :2].std() > 5e-4  # the controller really saw the noise (1.5 mrad)


@pytest.mark.parametrize("bias", [1e-3, -1e-3])
def test_an_imu_bias_levels_the_platform_per_the_imu(bias: float) -> None:
    run, _ = fly("robust", 60.0, imu={"imu_bias_rad": [bias, bias, 0.0]})
    tilt = last(run, ["alpha", "beta"], 10.0).mean(axis=0)
    # the IMU reads tilt + bias; levelled per the IMU means a true tilt of -bias (within 0.03 mrad)
    np.testing.assert_allclose(tilt, [-bias, -bias], atol=0.06e-3)
    # and the arm stays on target: the yaw integral's torque, which the model couples into
    # joint 1, is not taken for a disturbance of the arm (8.7 mrad off before)
    arm = last(run, [f"q{i}" for i in range(1, 8)], 10.0).mean(axis=0)
    np.testing.assert_allclose(arm, run.targets.qr_des, atol=1e-3)


def test_a_large_swing_stays_off_the_end_stops_and_within_the_force_limits() -> None:
    run, _ = fly("robust", 45.0, tilt=0.05)
    qm = np.abs(run.log.stack(["qm_x", "qm_y"]))
    assert qm.max() < run.rail_travel - 0.04  # the swing mode uses the stroke to 0.75 m
    u = np.abs(run.log.stack(["u_mx", "u_my"]))
    assert u.max() <= run.actuator_limits[1] + 1e-9
    assert run.plant_saturations == 0
    xc = np.hypot(run.log["xc"], run.log["yc"])
    early, late = xc[run.log.t <= 10.0].max(), xc[run.log.t >= run.log.t[-1] - 10.0].max()
    assert early - late > 0.07  # the CoM swing shrinks, by 0.092 m (0.7 m of amplitude to start)


def _settled(
    run: ClosedLoopRun, cfg_imu: dict[str, Any], true_qm: np.ndarray, since: float = 0.0
) -> Any:
    """The settled judgement of the run's truth from `since` [s] on (times stay absolute)."""
    lim = SettleLimits(
        true_qm,
        run.rail_travel,
        run.actuator_limits,
        level_tilt(cfg_imu.get("imu_bias_rad", [0.0] * 3)),
    )
    keep = run.log.t >= since
    log = StateLog({name: column[keep] for name, column in run.log.columns.items()})
    return judge(log, run.targets, lim, run.divergence_warnings)


def test_the_nominal_plant_settles_as_fast_as_the_paper_law_on_its_exact_model() -> None:
    run, true_qm = fly("robust", 40.0)
    j = _settled(run, {}, true_qm)
    assert j.settled and j.settling_time is not None
    assert j.settling_time < 25.0  # 19.5 s (the paper's law on its exact model: 20 s)


def test_a_pixhawk_class_imu_settles_and_leaves_the_masses_still() -> None:
    imu = {"imu_noise_rad": 1.5e-3, "imu_rate_noise_rad_s": 3e-3, "imu_latency_s": 0.025}
    run, true_qm = fly("robust", 50.0, imu=imu)
    j = _settled(run, imu, true_qm)
    assert j.settled and j.settling_time is not None
    assert j.settling_time < 40.0  # 20.0 s (the gyro's 3 mrad/s stopped the swing-based law)
    qm = last(run, ["qm_x", "qm_y"], 10.0)
    assert float(np.ptp(qm, axis=0).max()) < 0.01  # still (the settled band): 3.9 mm peak to peak


def test_a_10_percent_lighter_arm_settles() -> None:
    """A gravity model 10 % too heavy: the stiffer arm PD keeps the sag and its swing small."""
    plant = {"arm_link_masses": [m * 0.9 for m in ARM]}
    run, true_qm = fly("robust", 65.0, plant=plant)
    j = _settled(run, {}, true_qm)
    assert j.settled and j.settling_time is not None
    assert j.settling_time < 50.0  # 26.0 s (with the arm at 1 rad/s: not settled by 120 s)


def test_a_pitch_bias_does_not_keep_the_masses_chasing_a_settled_swing() -> None:
    """A +2 mrad pitch bias leaves a 2.8 mm CoM swing: within the bound, so left alone."""
    imu = {"imu_bias_rad": [0.0, 2e-3, 0.0]}
    run, true_qm = fly("robust", 50.0, imu=imu)
    j = _settled(run, imu, true_qm)
    assert j.settled and j.settling_time is not None
    assert j.settling_time < 37.0  # 18.6 s (with the deadband at 2.5 mm: 95.5 s)


def test_a_payload_picked_up_is_held_and_its_swing_damped() -> None:
    """+1 kg at the flange at 25 s, unannounced, on the demo's plant and IMU."""
    cfg = config_from_mapping(
        {
            "controller": {"law": "robust"},
            "plant": dict(DEMO_IMU),
            "model": {"plant": dict(DEMO_PLANT)},
        }
    )
    scenario = Scenario(90.0, 0.0, PAPER_QR, payload_at=25.0, payload_mass=1.0)
    run = run_closed_loop(cfg, "robust", scenario)
    t = run.log.t
    # the arm's disturbance observer holds the arm: 15 mrad of sag (its integral alone: 0.35 rad)
    sag = np.abs(run.log["q2"] - run.targets.qr_des[1])[t >= 25.0].max()
    assert 0.005 < sag < 0.03
    # and reads the weight as a mass at the flange: 0.997 kg
    assert run.diagnostics is not None
    assert run.diagnostics.carried_mass == pytest.approx(1.0, abs=0.05)
    # the weight shifts the CoM by 13 mm at once, which internal forces cannot undo: a swing
    xc = np.hypot(run.log["xc"], run.log["yc"])
    assert xc[(t >= 25.0) & (t < 35.0)].max() > 0.015  # 20.6 mm
    assert xc[t >= 65.0].max() < 3e-3  # 40 s later within the settled bound: 2.5 mm
    qm = last(run, ["qm_x", "qm_y"], 5.0)
    assert float(np.ptp(qm, axis=0).max()) < 1e-2  # the masses still by the definition: 5.6 mm
    # at the balancing point with the weight, 6 cm from the model's without it
    assert float(np.abs(qm.mean(axis=0) - run.targets.qm_star).min()) > 0.04
    # settled again 44.1 s after the pick-up; 60.2 s without the masses' disturbance observer,
    # whose loss the bound is set to catch (the masses' integral then takes the payload's pull
    # on the rails over only after the swing mode, 3 cm off the balancing point)
    true_qm = balancing_mass_position(PlatformDynamics(cfg.plant_model), run.targets.qr_des)
    j = _settled(run, DEMO_IMU, true_qm, since=25.0)
    assert j.settled and j.settling_time is not None
    assert j.settling_time - 25.0 < 55.0


@pytest.mark.long
def test_the_worst_combined_case_keeps_the_masses_inside_the_stroke() -> None:
    """Model errors, a noisy, biased, late IMU and a swing at once: never beyond 0.78 m."""
    plant = {
        "arm_link_masses": [m * 1.07 for m in ARM],
        "mass_y": 9.4,
        "wire_length": 9.6,
        "platform_mass": 10.8,
    }
    imu = {
        "imu_noise_rad": 0.8e-3,
        "imu_rate_noise_rad_s": 2e-3,
        "imu_bias_rad": [2e-3, -1e-3, 0.0],
        "imu_latency_s": 0.015,
    }
    run, _ = fly("robust", 300.0, plant=plant, imu=imu, tilt=0.03, pitch=-0.02)
    qm = np.abs(run.log.stack(["qm_x", "qm_y"]))
    assert qm.max() < 0.78  # 0.751 m (the end stops are at 0.8 m; the old law hit them)
    xc = np.hypot(run.log["xc"], run.log["yc"])
    assert xc[run.log.t >= 290.0].max() < 0.02  # from 0.3 m of CoM swing: 5 mm at 300 s
    assert run.plant_saturations == 0
