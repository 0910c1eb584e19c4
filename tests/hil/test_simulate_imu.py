"""`hil simulate` feeds the controller the configured IMU: noise, bias, latency; seeded."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import msgspec
import numpy as np
import pytest

from hil.config import Config, load_config
from hil.desk.simulate import ClosedLoopRun, Scenario, run_closed_loop, simulate

SCENARIO = Scenario(duration=1.0, gamma_des=0.0, qr_des=load_config(None).controller.qr_des)
SWING = replace(SCENARIO, initial_roll=0.02, initial_pitch=-0.01)


def cfg_with(**imu: object) -> Config:
    cfg = load_config(None)
    return msgspec.structs.replace(cfg, plant=msgspec.structs.replace(cfg.plant, **imu))


def true_attitude(run: ClosedLoopRun) -> np.ndarray:
    """(N, 6): the plant's roll, pitch, yaw and their rates."""
    return run.log.stack(["alpha", "beta", "gamma", "alpha_dot", "beta_dot", "gamma_dot"])


def law_of(cfg: Config) -> str:
    return cfg.controller.law


def test_a_perfect_imu_is_the_exact_state() -> None:
    cfg = load_config(None)
    zero = cfg_with(
        imu_noise_rad=0.0,
        imu_rate_noise_rad_s=0.0,
        imu_bias_rad=(0.0, 0.0, 0.0),
        imu_latency_s=0.0,
        imu_seed=99,
    )
    a = run_closed_loop(cfg, law_of(cfg), SWING)
    b = run_closed_loop(zero, law_of(cfg), SWING)
    assert np.array_equal(a.measured, true_attitude(a))  # bit for bit: no IMU in the way
    assert np.array_equal(a.log.stack(list(a.log.columns)), b.log.stack(list(b.log.columns)))


def test_noise_changes_the_run_and_its_seed_reproduces_it() -> None:
    cfg = load_config(None)
    noisy = cfg_with(imu_noise_rad=1e-3, imu_rate_noise_rad_s=2e-3, imu_seed=7)
    a = run_closed_loop(noisy, law_of(cfg), SWING)
    b = run_closed_loop(noisy, law_of(cfg), SWING)
    seeded = msgspec.structs.replace(noisy.plant, imu_seed=8)
    c = run_closed_loop(msgspec.structs.replace(noisy, plant=seeded), law_of(cfg), SWING)
    clean = run_closed_loop(cfg, law_of(cfg), SWING)
    assert np.array_equal(a.measured, b.measured)
    assert np.array_equal(a.log["qm_x"], b.log["qm_x"])
    assert not np.array_equal(a.measured, c.measured)
    err = a.measured - true_attitude(a)
    assert np.std(err[:, :2]) == pytest.approx(1e-3, rel=0.15)  # 201 samples x 2 axes
    assert np.std(err[:, 3:5]) == pytest.approx(2e-3, rel=0.15)
    assert np.abs(a.log["qm_x"] - clean.log["qm_x"]).max() > 1e-6  # the controller saw it
    assert np.array_equal(a.log["alpha"][:1], clean.log["alpha"][:1])  # the log is the truth


def test_simulate_writes_a_different_log_with_noise(tmp_path: Path) -> None:
    cfg = load_config(None)
    short = replace(SWING, duration=0.2)
    simulate(cfg, law_of(cfg), short, tmp_path / "clean")
    simulate(cfg_with(imu_noise_rad=5e-4), law_of(cfg), short, tmp_path / "noisy")
    clean = (tmp_path / "clean" / "log.csv").read_bytes()
    assert clean != (tmp_path / "noisy" / "log.csv").read_bytes()
    assert '"noise_rad": 0.0005' in (tmp_path / "noisy" / "run.json").read_text()


def test_bias_is_the_measured_attitude_offset() -> None:
    cfg = cfg_with(imu_bias_rad=(2e-3, -1.5e-3, 1e-3))
    run = run_closed_loop(cfg, law_of(cfg), SCENARIO)
    offset = run.measured[:, :3] - true_attitude(run)[:, :3]
    # At rest and level the bias rotation is exactly the measured angles (same Rx Ry Rz order).
    assert offset[0] == pytest.approx([2e-3, -1.5e-3, 1e-3], abs=1e-12)
    assert np.abs(offset - [2e-3, -1.5e-3, 1e-3]).max() < 5e-5  # tilts couple in on the way
    # no bias on the rates, only the Euler-rate map taken at the biased angles (~ rate x bias)
    rate_err = np.abs(run.measured[:, 3:] - true_attitude(run)[:, 3:]).max()
    assert rate_err < 0.005 * np.abs(true_attitude(run)[:, 3:]).max()


@pytest.mark.parametrize(("latency", "periods"), [(0.02, 4), (0.007, 2), (0.005, 1)])
def test_latency_delays_the_measurement_by_whole_periods(latency: float, periods: int) -> None:
    cfg = cfg_with(imu_latency_s=latency)
    run = run_closed_loop(cfg, law_of(cfg), SWING)
    true = true_attitude(run)
    # (1e-9: MuJoCo's rotation and body rates against its joint coordinates)
    assert np.abs(run.measured[periods:] - true[:-periods]).max() < 1e-9
    assert np.abs(run.measured[:periods] - true[0]).max() < 1e-9  # holds the first sample
    # a delay of one period less would be visibly wrong while the platform swings
    assert np.abs(run.measured[periods:] - true[1 : true.shape[0] - periods + 1]).max() > 1e-6


def test_the_wire_mode_carries_the_same_imu_errors() -> None:
    cfg = cfg_with(imu_noise_rad=1e-3, imu_bias_rad=(1e-3, 0.0, 0.0), imu_latency_s=0.01)
    plain = run_closed_loop(cfg, law_of(cfg), SWING)
    wire = run_closed_loop(cfg, law_of(cfg), SWING, wire=True)
    err_plain = plain.measured[:, :3] - true_attitude(plain)[:, :3]
    err_wire = wire.measured[:, :3] - true_attitude(wire)[:, :3]
    assert np.std(err_wire[:, 1]) == pytest.approx(1e-3, rel=0.2)
    assert np.mean(err_wire[:, 0]) == pytest.approx(1e-3, abs=2.5e-4)
    # the same draws, up to MAVLink's float32 resolution
    assert np.abs(err_wire - err_plain).max() < 1e-5
