"""Arm-assisted swing damping (`controller.arm_damping`): switch, limits, offline runs."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.arm_damping import ArmSwingConfig, ArmSwingDamper, arm_coupling
from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position, equilibrium_state
from controller.errors import GainError
from description.params import SystemParams

sys.path.insert(0, str(Path(__file__).resolve().parent))

PAPER_QR = np.array([math.pi / 4, math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0])
OMEGA = math.sqrt(9.81 / 10.0)


def _swing(amplitude: float) -> np.ndarray:
    """A swing estimate (2, 2) along (1, -1), `amplitude` [m] on each axis, at the centre."""
    v = amplitude * OMEGA
    return np.array([[0.0, 0.0], [v, -v]])


@pytest.fixture(scope="module")
def coupling() -> np.ndarray:
    dyn = PlatformDynamics(SystemParams())
    q = equilibrium_state(balancing_mass_position(dyn, PAPER_QR), PAPER_QR, 0.0)
    return arm_coupling(dyn.compute(q, np.zeros(12)))


def test_coupling_of_the_paper_target(coupling: np.ndarray) -> None:
    # joints 2 and 4 act along (1, -1), joint 1 across it; the wrist 100 times less
    assert coupling[:, 1] == pytest.approx([0.269, -0.269], abs=0.003)
    assert coupling[:, 3] == pytest.approx([0.107, -0.107], abs=0.003)
    assert coupling[:, 0] == pytest.approx([-0.139, -0.139], abs=0.003)
    assert np.max(np.abs(coupling[:, [2, 4, 5, 6]])) < 0.005


def test_hysteresis_manipulation_and_the_operator() -> None:
    d = ArmSwingDamper(SystemParams())
    d.advance(0.005, _swing(0.04))
    assert not d.on and d.share == 0.0
    d.advance(0.005, _swing(0.06))
    assert d.on
    d.advance(0.005, _swing(0.03))  # between exit and enter: stays on
    assert d.on
    d.advance(0.005, _swing(0.03), manipulating=True)
    assert not d.on
    d.advance(0.005, _swing(0.06))
    assert d.on
    d.allowed = False
    d.advance(0.005, _swing(0.06))
    assert not d.on
    off = ArmSwingDamper(SystemParams(), ArmSwingConfig(enabled=False))
    off.advance(0.005, _swing(0.5))
    assert not off.on and off.share == 0.0


def test_share_fades_in_and_ends_exactly(coupling: np.ndarray) -> None:
    d = ArmSwingDamper(SystemParams())
    law_ref = np.arange(7.0)
    for _ in range(200):  # 1 s: one fade time constant
        d.advance(0.005, _swing(0.3))
    assert d.share == pytest.approx(1.0 - math.exp(-1.0), abs=0.01)
    ref = d.reference(law_ref, PAPER_QR, np.zeros(7), PAPER_QR, _swing(0.3), 0.0, coupling)
    assert np.array_equal(ref[[0, 2, 4, 5, 6]], law_ref[[0, 2, 4, 5, 6]])
    assert not np.allclose(ref[[1, 3]], law_ref[[1, 3]])
    for _ in range(2000):  # 10 s with a small swing
        d.advance(0.005, _swing(0.004))
    assert d.share == 0.0
    ref = d.reference(law_ref, PAPER_QR, np.zeros(7), PAPER_QR, _swing(0.3), 0.0, coupling)
    assert np.array_equal(ref, law_ref)


def test_the_target_opposes_the_drive_within_the_limits(coupling: np.ndarray) -> None:
    d = ArmSwingDamper(SystemParams(), ArmSwingConfig(lead=0.0, fade=1e-3))
    d.advance(0.005, _swing(0.3))
    assert d.share == 1.0
    mid, half = d.stroke(PAPER_QR)
    # joint 2: 1.571 + 1.6 beyond 2.094 - 0.05; joint 4: +-1.6
    assert mid + half == pytest.approx([2.0444, 1.6], abs=1e-3)
    assert mid - half == pytest.approx([1.571 - 1.6, -1.6], abs=1e-3)
    # CoM moving along +(1, -1): the drive C^T v is positive, the joints head for the low end
    q = PAPER_QR.copy()
    ref = d.reference(np.zeros(7), q, np.zeros(7), PAPER_QR, _swing(0.3), 0.0, coupling)
    assert ref[1] == pytest.approx(-12.0) and ref[3] == pytest.approx(-12.0)
    ref = d.reference(np.zeros(7), q, np.zeros(7), PAPER_QR, -_swing(0.3), 0.0, coupling)
    assert ref[1] > 0 and ref[3] > 0
    # a yaw of pi turns the world's swing around: the same estimate asks the other way
    ref = d.reference(np.zeros(7), q, np.zeros(7), PAPER_QR, _swing(0.3), math.pi, coupling)
    assert ref[1] > 0


def test_the_guard_brakes_before_the_joint_limit(coupling: np.ndarray) -> None:
    d = ArmSwingDamper(SystemParams(), ArmSwingConfig(fade=1e-3))
    d.advance(0.005, _swing(0.3))
    q, qd = PAPER_QR.copy(), np.zeros(7)
    q[1] = 2.06  # past the guard's limit (2.044 rad), the drive asking for the high end
    ref = d.reference(np.zeros(7), q, qd, PAPER_QR, -_swing(0.3), 0.0, coupling)
    # the approach alone asks 64 * (2.044 - 2.06) = -1.0; the guard -sqrt(2 b 0.0156) / 0.1
    assert ref[1] == pytest.approx(-math.sqrt(2 * 10.0 * 0.0156) / 0.1, rel=0.01)
    assert d._last_guarded
    q[1], qd[1] = 1.95, 2.0  # 0.094 rad short at 2 rad/s: the approach itself brakes fully
    ref = d.reference(np.zeros(7), q, qd, PAPER_QR, -_swing(0.3), 0.0, coupling)
    assert ref[1] == pytest.approx(-12.0)


@pytest.mark.parametrize(
    "kw",
    [{"exit": 0.06}, {"joints": (1, 1)}, {"joints": (7,)}, {"stroke": (1.0,)}, {"speed": 0.0}],
)
def test_bad_config(kw: dict[str, Any]) -> None:
    with pytest.raises(GainError):
        ArmSwingConfig(**kw)


def _run(arm_swing: dict[str, Any], duration: float, roll: float = 0.05) -> Any:
    from hil.config import config_from_mapping
    from hil.desk.simulate import Scenario, run_closed_loop

    cfg = config_from_mapping({"controller": {"law": "robust"}, "arm_swing": arm_swing})
    scen = Scenario(duration, 0.0, tuple(PAPER_QR), roll, roll)
    return run_closed_loop(cfg, "robust", scen)


def _amplitude(log: Any, since: float) -> np.ndarray:
    """The CoM swing amplitude per axis over the log's rows from `since` on [m]."""
    last = log.t >= since
    t, xy = log.t[last], log.stack(["xc", "yc"])[last]
    v = np.gradient(xy, t, axis=0)
    return np.asarray(np.max(np.hypot(xy, v / OMEGA), axis=0))


def test_off_the_arm_stays_on_the_law() -> None:
    off = _run({"enabled": False}, 20.0)
    assert off.diagnostics is not None and off.diagnostics.arm_swing_steps == 0
    # a swing of 0.5 m and the arm on its PD alone: it is at its target once the move is done
    log = off.log
    late = log.t >= 15.0
    assert np.max(np.abs(log.stack(["q2", "q4"])[late] - PAPER_QR[[1, 3]])) < 0.02


def test_the_mode_starts_after_the_start_s_move_within_the_limits() -> None:
    run = _run({}, 25.0)
    log, lim = run.log, SystemParams()
    d = run.diagnostics
    assert d is not None and d.arm_swing and d.arm_swing_share > 0.99
    # the start's arm move is manipulation: joint 4, whose target is where it starts, stays
    # there until the move ends (9.5 s); then the mode runs it over its stroke
    assert np.max(np.abs(log["q4"][log.t < 9.0])) < 0.05
    assert np.max(np.abs(log["q4"][log.t > 15.0])) > 1.0
    assert 10 / 0.005 < d.arm_swing_steps < 16 / 0.005
    for i in range(7):
        assert np.max(np.abs(log[f"q{i + 1}"])) < lim.arm_joint_limits[i]
        assert np.max(np.abs(log[f"u{i + 1}"])) < lim.arm_torque_limits[i]


@pytest.mark.long
def test_a_swing_is_drained_within_the_limits_and_the_arm_returns() -> None:
    run = _run({}, 120.0)
    log, lim = run.log, SystemParams()
    d = run.diagnostics
    assert d is not None and d.arm_swing_allowed
    # the start's arm move is manipulation: the mode waits for it (joint 4, whose target is
    # where it starts, stays there), then runs until the swing is under exit_m (measured:
    # 103 s of steps with a share above zero, from 9.5 s)
    assert np.max(np.abs(log["q4"][log.t < 9.0])) < 0.05
    assert 80 / 0.005 < d.arm_swing_steps < 110 / 0.005
    for i in range(7):
        assert np.max(np.abs(log[f"q{i + 1}"])) < lim.arm_joint_limits[i]
        assert np.max(np.abs(log[f"u{i + 1}"])) < lim.arm_torque_limits[i]
    assert run.plant_saturations == 0
    assert np.max(np.abs(log.stack(["qm_x", "qm_y"]))) <= 0.78
    # measured: 22 / 25 mm per axis from 90 s on; the masses alone leave 0.40 m at 90 s
    assert np.all(_amplitude(log, 90.0) < 0.05)
    # the mode has ended and the arm is back on its target (measured: 2 mrad from 112 s)
    assert not d.arm_swing and d.arm_swing_share == 0.0
    last = log.t >= 112.0
    assert np.max(np.abs(log.stack([f"q{i + 1}" for i in range(7)])[last] - PAPER_QR)) < 5e-3
