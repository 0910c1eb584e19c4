"""The settled judgement (hil.desk.analysis.judge) on synthetic logs."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from description.state_log import LOG_COLUMNS, RunTargets, StateLog
from hil.desk.analysis import (
    SettleLimits,
    judge,
    level_tilt,
    settled_mask,
    sliding_range,
    tilt_allowance,
)

QR_DES = np.array([math.pi / 4, math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0])
QM_STAR = np.array([-0.43, 0.43])
TARGETS = RunTargets(gamma_des=0.0, qr_des=QR_DES, qm_star=np.array([-0.42, 0.42]))
LIMITS_U = np.array([50.0, 300.0, 300.0, 176.0, 176.0, 100.0, 100.0, 100.0, 38.0, 38.0])

Column = Callable[[np.ndarray], np.ndarray]


def make_log(duration: float, rate: float = 20.0, **columns: Column) -> StateLog:
    """A log at rest on target (masses at QM_STAR, arm at QR_DES), with `columns` overridden."""
    t = np.arange(round(duration * rate) + 1) / rate
    data = {name: np.zeros_like(t) for name in LOG_COLUMNS}
    data["t"] = t
    data["qm_x"], data["qm_y"] = np.full_like(t, QM_STAR[0]), np.full_like(t, QM_STAR[1])
    for i, v in enumerate(QR_DES, start=1):
        data[f"q{i}"] = np.full_like(t, v)
    for name, fn in columns.items():
        data[name] = np.asarray(fn(t), dtype=float) * np.ones_like(t)
    return StateLog(data)


def limits(level: tuple[float, float] = (0.0, 0.0), travel: float = 0.8) -> SettleLimits:
    return SettleLimits(
        qm_star_true=QM_STAR,
        rail_travel=travel,
        actuator_limits=LIMITS_U,
        level_tilt=np.array(level),
    )


def test_settling_time_is_when_it_stays_settled() -> None:
    # tilt 8 mrad until t = 12 s, then 0: the 10 s windows from 10.125 s on have a mean under
    # 1.5 mrad (the masses were still throughout)
    log = make_log(30.0, alpha=lambda t: np.where(t < 12.0, 8e-3, 0.0))
    j = judge(log, TARGETS, limits())
    assert j.settled and j.settling_time == pytest.approx(10.125, abs=0.1)
    assert not j.unstable and not j.end_stop
    # a short excursion at 20 s does not move a 10 s window's mean out of the band ...
    log = make_log(30.0, alpha=lambda t: np.where((t < 12.0) | (np.abs(t - 20.0) < 0.01), 8e-3, 0))
    assert judge(log, TARGETS, limits()).settling_time == pytest.approx(10.125, abs=0.1)
    # ... a 3 s one does: settled only once a window holds less than 1.875 s of it
    log = make_log(40.0, alpha=lambda t: np.where((t < 12.0) | (np.abs(t - 22.0) < 1.5), 8e-3, 0))
    assert judge(log, TARGETS, limits()).settling_time == pytest.approx(21.625, abs=0.1)


def test_a_run_shorter_than_the_stillness_window_never_settles() -> None:
    j = judge(make_log(30.0), TARGETS, limits())
    assert j.settled and j.settling_time == 0.0  # at rest from the start
    assert judge(make_log(8.0), TARGETS, limits()).settling_time is None


def test_masses_must_be_still_over_the_trailing_ten_seconds() -> None:
    # a 2 cm step of mass x at 20 s: settled from the step on (the masses stopped there)
    step = make_log(40.0, qm_x=lambda t: QM_STAR[0] + np.where(t < 20.0, 0.02, 0.0))
    assert judge(step, TARGETS, limits()).settling_time == pytest.approx(20.0)
    # ... but a step within the last 10 s leaves the run unsettled: the trailing window sees it
    late = make_log(40.0, qm_x=lambda t: QM_STAR[0] + np.where(t < 35.0, 0.02, 0.0))
    assert judge(late, TARGETS, limits()).settling_time is None
    assert not judge(late, TARGETS, limits()).settled
    # 9 mm peak to peak is still
    wobble = make_log(40.0, qm_y=lambda t: QM_STAR[1] + 4.5e-3 * np.sin(t))
    assert judge(wobble, TARGETS, limits()).settling_time == 0.0
    # 11 mm is not
    wobble = make_log(40.0, qm_y=lambda t: QM_STAR[1] + 5.5e-3 * np.sin(t))
    j = judge(wobble, TARGETS, limits())
    assert j.settling_time is None and not j.settled
    assert j.final_qm_err == pytest.approx([0.0, 5.5e-3], abs=1e-5)


def test_the_band_is_centred_on_level_per_the_imu() -> None:
    # a platform levelled per an IMU with a +2 mrad roll bias is truly at -2 mrad
    tilted = make_log(20.0, alpha=lambda t: -2.5e-3 + 0 * t)
    assert judge(tilted, TARGETS, limits()).settling_time is None
    j = judge(tilted, TARGETS, limits(level=(-2e-3, 0.0)))
    assert j.settling_time == 0.0
    assert j.final_tilt == pytest.approx([2.5e-3, 0.0])
    # the other sign, or the other axis, is 4.5 mrad (and 2.5 mrad) from level per the IMU
    assert judge(tilted, TARGETS, limits(level=(2e-3, 0.0))).settling_time is None
    assert judge(tilted, TARGETS, limits(level=(0.0, -2e-3))).settling_time is None
    assert level_tilt((2e-3, -1e-3, 5e-3)) == pytest.approx([-2e-3, 1e-3])
    assert level_tilt((2e-3, 0.0, 0.0), math.pi / 2) == pytest.approx([0.0, -2e-3])
    assert tilt_allowance((2e-3, -1e-3, 5e-3)) == pytest.approx([2e-3, 1e-3])


def test_the_tilt_band_is_on_the_window_mean() -> None:
    # a 4 mrad swing about level is settled (its mean is 0); the same about 2 mrad is not
    swing = make_log(30.0, beta=lambda t: 4e-3 * np.sin(1.0 * t))
    assert judge(swing, TARGETS, limits()).settled
    offset = make_log(30.0, beta=lambda t: 2e-3 + 4e-3 * np.sin(1.0 * t))
    assert not judge(offset, TARGETS, limits()).settled


def test_yaw_arm_and_com_bands() -> None:
    assert judge(make_log(20.0, gamma=lambda t: 4e-3 + 0 * t), TARGETS, limits()).settled
    assert not judge(make_log(20.0, gamma=lambda t: 6e-3 + 0 * t), TARGETS, limits()).settled
    j = judge(make_log(20.0, q2=lambda t: QR_DES[1] + 6e-3 + 0 * t), TARGETS, limits())
    assert not j.settled and j.final_qr_err == pytest.approx(6e-3)
    # the outputs are judged on their window mean: +-8 mrad about the target is on it
    assert judge(
        make_log(30.0, q1=lambda t: QR_DES[0] + 8e-3 * np.sin(t)), TARGETS, limits()
    ).settled
    # |x_c| is the Euclidean norm and its largest value counts: 2.5 mm on each axis is 3.5 mm
    j = judge(
        make_log(20.0, xc=lambda t: 2.5e-3 + 0 * t, yc=lambda t: 2.5e-3 + 0 * t), TARGETS, limits()
    )
    assert not j.settled and j.final_xc == pytest.approx(math.hypot(2.5e-3, 2.5e-3))
    assert judge(make_log(20.0, xc=lambda t: 2.9e-3 * np.sin(t)), TARGETS, limits()).settled
    assert not judge(make_log(20.0, xc=lambda t: 3.1e-3 * np.sin(t)), TARGETS, limits()).settled


def test_a_mass_beyond_the_stroke_limit_never_settles() -> None:
    # one sample at 0.785 m, early in the run: never settled, the rest of the run aside
    log = make_log(40.0, qm_x=lambda t: np.where(np.abs(t - 3.0) < 0.01, -0.785, QM_STAR[0]))
    j = judge(log, TARGETS, limits())
    assert j.settling_time is None and not j.settled and not j.end_stop
    log = make_log(40.0, qm_x=lambda t: np.where(np.abs(t - 3.0) < 0.01, -0.775, QM_STAR[0]))
    assert judge(log, TARGETS, limits()).settled


def test_unstable_rules() -> None:
    growing = make_log(60.0, alpha=lambda t: 1e-3 * np.exp(0.05 * t) * np.sin(t))
    j = judge(growing, TARGETS, limits())
    assert j.unstable and "growing" in j.unstable_reason
    decaying = make_log(60.0, alpha=lambda t: 1e-1 * np.exp(-0.05 * t) * np.sin(t))
    assert not judge(decaying, TARGETS, limits()).unstable
    # noise on a level platform is not a growing envelope, however it fluctuates
    rng = np.random.default_rng(3)
    noisy = make_log(60.0, alpha=lambda t: np.where(t > 40, 6e-4, 1e-4) * rng.normal(size=t.size))
    assert not judge(noisy, TARGETS, limits()).unstable
    big = make_log(20.0, beta=lambda t: 0.4 * np.sin(t))
    assert "beyond 0.35" in judge(big, TARGETS, limits()).unstable_reason
    nan = make_log(20.0, qm_x=lambda t: np.where(t > 15, np.nan, 0.0))
    assert judge(nan, TARGETS, limits()).unstable_reason == "non-finite state"
    assert (
        "diverged"
        in judge(make_log(20.0), TARGETS, limits(), divergence_warnings=1).unstable_reason
    )


def test_end_stop_peaks_and_forces() -> None:
    near = make_log(20.0, qm_x=lambda t: np.where(np.abs(t - 3) < 0.01, 0.7995, QM_STAR[0]))
    j = judge(near, TARGETS, limits())
    assert j.end_stop and j.qm_peak == pytest.approx([0.7995, 0.43])
    clear = make_log(20.0, qm_x=lambda t: np.where(np.abs(t - 3) < 0.01, 0.79, QM_STAR[0]))
    assert not judge(clear, TARGETS, limits()).end_stop
    j = judge(make_log(20.0, u_mx=lambda t: 150 * np.sin(t)), TARGETS, limits())
    assert j.actuator_peak[1] == pytest.approx(0.5, abs=1e-3) and not j.at_force_limit
    j = judge(make_log(20.0, u_my=lambda t: np.where(t < 1, -300.0, 0.0)), TARGETS, limits())
    assert j.actuator_peak[2] == pytest.approx(1.0) and j.at_force_limit


def test_final_mass_error_is_against_the_true_balancing_point() -> None:
    log = make_log(20.0, qm_x=lambda t: -0.425 + 0 * t)
    j = judge(log, TARGETS, limits())
    assert j.final_qm_err == pytest.approx([5e-3, 0.0])  # not the model's q_m* (-0.42, 0.42)


def test_settled_mask_and_sliding_range() -> None:
    rng = np.random.default_rng(0)
    for n, w in ((100, 7), (101, 10), (5, 10), (50, 1)):
        x = rng.normal(size=n)
        hi, lo = sliding_range(x, w)
        assert np.array_equal(hi, [x[max(0, i - w + 1) : i + 1].max() for i in range(n)])
        assert np.array_equal(lo, [x[max(0, i - w + 1) : i + 1].min() for i in range(n)])
    assert settled_mask(make_log(12.0), TARGETS).sum() == 241  # at rest: every sample
    assert settled_mask(make_log(9.0), TARGETS).sum() == 0
