"""The paper's four outcomes on its scenario, through `hil reproduce` (offline MuJoCo plant).

Scenario (paper, section 2.2): gamma_des = 0, q_r^des = [pi/4, pi/2, 0, 0, 0, 0, 0], zero initial
state; 90 s per law. Numbers are read over the last 20 s of each run (hil.desk.analysis).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from description.state_log import REQUIRED_COLUMNS, read_state_log
from hil.desk.analysis import RunMetrics, analyse, verdict
from hil.desk.simulate import read_run_targets


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reproduce")
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "reproduce", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr
    return out


def metrics(runs: Path, law: str) -> RunMetrics:
    targets = read_run_targets(runs / law / "run.json")
    assert targets is not None
    return analyse(read_state_log(runs / law / "log.csv"), targets)


def test_outputs_of_reproduce(runs: Path) -> None:
    for law in ("pfl", "com-only", "pfl-pd", "proposed"):
        assert (runs / law / f"{law}.png").stat().st_size > 20_000
        header = (runs / law / "log.csv").read_text().splitlines()[0].split(",")
        assert tuple(header[: len(REQUIRED_COLUMNS)]) == REQUIRED_COLUMNS
    summary = (runs / "summary.md").read_text()
    assert summary.count("| yes |") == 4, summary


def test_proposed_levels_the_platform_and_settles_the_masses(runs: Path) -> None:
    m = metrics(runs, "proposed")
    targets = read_run_targets(runs / "proposed" / "run.json")
    assert targets is not None
    np.testing.assert_allclose(targets.qm_star, [-0.4269, 0.4269], atol=5e-4)
    assert m.xc_max < 1e-6  # x_c -> 0
    assert m.phi_max < 1e-6  # phi -> 0
    assert m.qm_err_max < 1e-4  # q_m -> q_m*
    assert m.gamma_err_max < 1e-5 and m.qr_err_max < 1e-5
    assert m.settling["qm"] is not None and m.settling["qm"] < 40.0
    assert m.settling["phi"] is not None and m.settling["phi"] < 25.0
    assert np.all(m.qm_peak < 0.7)  # the transient stays 10 cm off the end stops
    assert verdict("proposed", m).matches


def test_pfl_levels_the_platform_but_the_masses_keep_swinging(runs: Path) -> None:
    m = metrics(runs, "pfl")
    assert m.phi_max < 1e-4
    assert m.qm_swing > 0.05  # peak to peak [m], still in the last 20 s
    assert m.qm_swing > 0.8 * m.qm_swing_before  # not dying out
    assert m.xc_max > 5e-3  # the swinging masses drag the CoM around
    assert verdict("pfl", m).matches


def test_com_only_centres_the_com_but_tilt_and_masses_drift(runs: Path) -> None:
    m = metrics(runs, "com-only")
    assert m.xc_max < 3e-3
    assert m.phi_max > 0.01
    assert m.qm_err_max > 0.3
    assert m.gamma_err_max < 2e-3 and m.qr_err_max < 2e-3  # yaw and arm still reach targets
    assert verdict("com-only", m).matches


def test_pfl_pd_oscillates_about_the_target_without_converging(runs: Path) -> None:
    m = metrics(runs, "pfl-pd")
    assert m.qm_mean_err < 5e-3  # about the target ...
    assert m.qm_swing > 8e-3  # ... but still swinging ...
    assert m.qm_swing > 0.8 * m.qm_swing_before  # ... and not decaying
    assert m.qm_err_max > 2e-3
    assert verdict("pfl-pd", m).matches
