"""``hil simulate``'s log: written once at the end, byte for byte the row writer's text, and
decimated with ``--log-every N`` while the figure and metrics keep every period."""

from __future__ import annotations

import json
from contextlib import closing
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from description.state_log import LOG_COLUMNS, StateLogWriter, read_state_log, write_state_rows
from hil.cli import main
from hil.config import Config
from hil.desk.simulate import Scenario, simulate

SHORT = Scenario(
    duration=0.5,
    gamma_des=0.0,
    qr_des=(np.pi / 4, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0),
    initial_roll=0.02,
)


def awkward_rows(n: int) -> np.ndarray:
    """Rows with values over 30 decades, signs, -0, NaN, inf and a subnormal."""
    rng = np.random.default_rng(4)
    rows = rng.normal(size=(n, len(LOG_COLUMNS))) * 10.0 ** rng.integers(-15, 6, (n, 37))
    rows[:, 0] = np.arange(n) * 0.005
    rows[1, 3], rows[2, 4], rows[3, 5], rows[4, 6], rows[5, 7] = (
        -0.0,
        np.nan,
        -np.inf,
        1e300,
        5e-324,
    )
    return rows


@pytest.mark.parametrize("every", [1, 3])
def test_whole_log_write_is_the_row_writers_text(tmp_path: Path, every: int) -> None:
    rows = awkward_rows(50)
    writer = StateLogWriter(tmp_path / "rows.csv", decimation=every)
    with closing(writer):
        for r in rows:
            writer.write(float(r[0]), r[1:13], r[15:27], r[13:15], r[27:37])
    n = write_state_rows(tmp_path / "whole.csv", rows, every)
    assert n == writer.rows == len(range(0, 50, every))
    assert (tmp_path / "whole.csv").read_bytes() == (tmp_path / "rows.csv").read_bytes()


def test_whole_log_write_refuses_a_bad_shape_or_decimation(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"log rows must be \(N, 37\), got \(4, 36\)"):
        write_state_rows(tmp_path / "x.csv", np.zeros((4, 36)))
    with pytest.raises(ValueError, match="positive number of rows, got 0"):
        write_state_rows(tmp_path / "x.csv", np.zeros((4, 37)), every=0)


def test_log_every_keeps_every_nth_period_and_the_metrics(tmp_path: Path) -> None:
    cfg = Config()
    full = simulate(cfg, "proposed", SHORT, tmp_path / "full")
    thin = simulate(cfg, "proposed", SHORT, tmp_path / "thin", log_every=4)
    a, b = read_state_log(full.log_path), read_state_log(thin.log_path)
    assert len(a) == 101 and len(b) == 26  # 0.5 s at 200 Hz, and every 4th from t = 0
    np.testing.assert_array_equal(b.t, np.arange(0.0, 0.5 + 1e-9, 0.02).round(6))
    for name in LOG_COLUMNS:
        np.testing.assert_array_equal(b[name], a[name][::4], err_msg=name)
    np.testing.assert_equal(asdict(thin.metrics), asdict(full.metrics))  # on every period
    assert json.loads((tmp_path / "thin" / "run.json").read_text())["log_every"] == 4


def test_simulate_refuses_a_bad_log_every(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="log_every must be a positive whole number"):
        simulate(Config(), "proposed", SHORT, tmp_path, log_every=0)


def test_cli_log_every_zero_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["simulate", "--duration", "0.1", "--log-every", "0", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err == ["hil: error: --log-every must be a positive whole number, got 0"]
    assert not (tmp_path / "log.csv").exists()


def test_no_figure_writes_the_log_and_run_json_but_no_png(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["simulate", "--law", "proposed", "--duration", "0.1", "--initial-roll", "0.02"]
    assert main([*args, "--no-figure", "--out", str(tmp_path / "batch")]) == 0
    batch_out = capsys.readouterr().out
    assert main([*args, "--out", str(tmp_path / "drawn")]) == 0
    drawn_out = capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "batch").iterdir()) == ["log.csv", "run.json"]
    assert sorted(p.name for p in (tmp_path / "drawn").iterdir()) == [
        "log.csv",
        "proposed.png",
        "run.json",
    ]
    assert (tmp_path / "drawn" / "proposed.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"wrote {tmp_path / 'batch' / 'log.csv'}\n" in batch_out
    assert "proposed.png" in drawn_out
    # the same run either way: the figure is drawn from the log, after it
    a = (tmp_path / "batch" / "log.csv").read_bytes()
    assert a == (tmp_path / "drawn" / "log.csv").read_bytes()
