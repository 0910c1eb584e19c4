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
    """The paper's gains (the proposed law's, designed on the exact model) claimed as an entry
    for the whole box: the combined+ corner is not stable (-1.71 1/s), the row says so and the
    exit status is 1."""
    cfg = tmp_path / "wide.toml"
    cfg.write_text(
        "[[schedule.entries]]\nwire = [-0.1, 0.1]\nD = 1.9\nD_c = [130.0, 130.0]\n"
        "K_c = 5500.0\nD_m = 6.4\nK_m = 1.4\n",
        encoding="utf-8",
    )
    assert main(["analyze", "--law", "robust", "--schedule", "--config", str(cfg)]) == 1
    out = capsys.readouterr().out
    assert "| 0 | -10 % to +10 % | 20 | combined+ | -1." in out and "NOT STABLE" in out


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
