"""`hil identify`: the estimator on a recording, printed as a [model] TOML table."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from hil.cli import main
from hil.config import config_from_mapping
from hil.desk.simulate import Scenario, run_closed_loop, write_state_log

PAPER_QR = (math.pi / 4, math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def plant_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 60 s plant log (the truth) of the paper's scenario on a 10 % longer wire."""
    cfg = config_from_mapping(
        {
            "controller": {"law": "robust"},
            "plant": {"imu_noise_rad": 1e-3, "imu_rate_noise_rad_s": 2e-3},
            "model": {"plant": {"wire_length": 11.0}},
        }
    )
    run = run_closed_loop(cfg, "robust", Scenario(60.0, 0.0, PAPER_QR))
    path = tmp_path_factory.mktemp("identify") / "log.csv"
    write_state_log(run.log, path)
    return path


def test_prints_a_model_table_with_the_wire_length(
    plant_log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["identify", str(plant_log)]) == 0
    out = capsys.readouterr().out
    table = tomllib.loads(out)["model"]
    assert set(table) == {"wire_length", "mass_x", "mass_y"}
    assert abs(table["wire_length"] - 11.0) < 0.3
    assert table["mass_x"] == pytest.approx(10.0, abs=0.5)
    assert "1-sigma" in out and "CoM offset" in out


def test_a_window(plant_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", str(plant_log), "--from", "0", "--to", "30"]) == 0
    out = capsys.readouterr().out
    assert "t = 0.00 .. 30.00 s" in out
    assert abs(tomllib.loads(out)["model"]["wire_length"] - 11.0) < 0.4


def _error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("hil: error: ") and err.count("\n") == 1, err
    return err


def test_bad_input_is_one_line(
    plant_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert "no such file" in _error(["identify", str(tmp_path / "none.csv")], capsys)
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 4)
    assert "neither" in _error(["identify", str(junk)], capsys)
    text = tmp_path / "notes.txt"
    text.write_text("hello\n1,2\n", encoding="utf-8")
    assert "not a state log" in _error(["identify", str(text)], capsys)
    assert "too short" in _error(["identify", str(plant_log), "--to", "3"], capsys)
    assert "--to" in _error(["identify", str(plant_log), "--from", "5", "--to", "2"], capsys)
    assert "--rate-noise" in _error(["identify", str(plant_log), "--rate-noise", "0"], capsys)
