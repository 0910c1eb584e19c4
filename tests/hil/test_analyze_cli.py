"""`hil analyze --schedule` and `--wire`: each entry of the gain schedule on its own box."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.cli import main


def test_the_shipped_schedule_is_stable_entry_by_entry(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "--law", "robust", "--schedule"]) == 0
    rows = [r for r in capsys.readouterr().out.splitlines() if r.startswith("| ") and "%" in r]
    assert [r.split(" | ")[1] for r in rows] == ["-10 % to +0 %", "-5 % to +5 %", "+0 % to +10 %"]
    rates = [float(r.split(" | ")[5].split()[0]) for r in rows]
    assert min(rates) > 0.01, rows  # 0.0118-0.0135 1/s worst (a combined corner)


def test_an_entry_claimed_for_more_than_its_gains_hold_is_found(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The long-wire entry's gains claimed for the whole box: the short-wire corner is not
    stable, the row says so and the exit status is 1."""
    cfg = tmp_path / "wide.toml"
    cfg.write_text(
        "[[schedule.entries]]\nwire = [-0.1, 0.1]\nD = 0.9973\nD_c = [10.38, 10.36]\n"
        "K_c = 76.25\nD_m = 1.0\nK_m = 0.4475\n",
        encoding="utf-8",
    )
    assert main(["analyze", "--law", "robust", "--schedule", "--config", str(cfg)]) == 1
    out = capsys.readouterr().out
    assert "| 0 | -10 % to +10 % | 20 | combined+ | -0.04" in out and "NOT STABLE" in out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--wire", "0.2", "0.1"], "--wire 0.2 0.1: want -0.5 < LO <= HI < 0.5"),
        (["--wire", "-0.6", "0.1"], "--wire -0.6 0.1: want -0.5 < LO <= HI < 0.5"),
        (["--law", "proposed", "--schedule"], "--schedule: the gain schedule is the robust"),
    ],
)
def test_bad_box_options_are_one_line_and_status_2(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["analyze", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
