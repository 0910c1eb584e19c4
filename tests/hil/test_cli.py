"""The `hil` command line: what users type, and the one-line errors of bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hil.cli import parse_angle


def hil(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hil.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def assert_one_line_error(proc: subprocess.CompletedProcess[str], fragment: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("hil: error: ")
    assert fragment in lines[0]
    assert "Traceback" not in proc.stderr


def test_equilibrium_prints_qm_star() -> None:
    proc = hil("equilibrium", "--qr-des", "pi/4,pi/2,0,0,0,0,0")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "q_m* = [-0.426933, 0.426933] m"


def test_simulate_writes_the_log_and_figure(tmp_path: Path) -> None:
    proc = hil(
        "simulate",
        "--law",
        "proposed",
        "--duration",
        "2",
        "--initial-roll",
        "0.02",
        "--gamma-des",
        "0.1",
        "--out",
        str(tmp_path),
    )
    assert proc.returncode == 0, proc.stderr
    lines = (tmp_path / "log.csv").read_text().splitlines()
    assert lines[0].startswith("t,alpha,beta,gamma,qm_x,qm_y,q1,q2,q3,q4,q5,q6,q7,xc,yc,")
    assert len(lines) == 1 + 401  # 2 s at 200 Hz, both ends
    first = [float(v) for v in lines[1].split(",")]
    assert first[0] == 0.0 and first[1] == pytest.approx(0.02)
    assert (tmp_path / "proposed.png").stat().st_size > 10_000
    assert "progress" not in proc.stdout
    assert "simulate proposed" in proc.stderr  # progress goes to stderr


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (("simulate", "--law", "lqr", "--out", "x"), "unknown law 'lqr'; choose one of pfl"),
        (
            ("simulate", "--qr-des", "0,1,2", "--out", "x"),
            "--qr-des needs 7 comma-separated numbers",
        ),
        (
            ("simulate", "--qr-des", "0,a,0,0,0,0,0", "--out", "x"),
            "--qr-des[2]: 'a' is not a number",
        ),
        (
            ("simulate", "--qr-des", "0,3,0,0,0,0,0", "--out", "x"),
            "qr_des[2] = 3.0000 rad is outside the joint limit",
        ),
        (("simulate", "--duration", "-1", "--out", "x"), "--duration must be positive"),
        (("simulate", "--duration", "soon", "--out", "x"), "invalid float value: 'soon'"),
        (("simulate", "--initial-roll", "2", "--out", "x"), "--initial-roll = 2 rad"),
        (("simulate",), "the following arguments are required: --out"),
        (
            ("equilibrium", "--qr-des", "0,pi/2,0,0,0,0,0", "--config", "missing.toml"),
            "cannot read config",
        ),
        (("fly",), "invalid choice: 'fly'"),
    ],
)
def test_bad_arguments_give_one_line_and_status_2(args: tuple[str, ...], fragment: str) -> None:
    assert_one_line_error(hil(*args), fragment)


def test_equilibrium_outside_the_rails(tmp_path: Path) -> None:
    cfg = tmp_path / "short_rails.toml"
    cfg.write_text("[model]\nrail_travel = 0.3\n")
    proc = hil("equilibrium", "--qr-des", "pi/4,pi/2,0,0,0,0,0", "--config", str(cfg))
    assert_one_line_error(proc, "lies outside the rails (+-0.3 m)")


def test_malformed_config(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[gains.proposed]\nK_c = 'big'\n")
    assert_one_line_error(hil("equilibrium", "--config", str(cfg)), "gains.proposed.K_c must be")
    cfg.write_text("[controller]\nlaw = \n")
    assert_one_line_error(hil("equilibrium", "--config", str(cfg)), "not valid TOML")


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("0.5", 0.5),
        ("pi", 3.141592653589793),
        ("-pi/2", -1.5707963267948966),
        ("3*pi/4", 2.356194490192345),
        ("2pi", 6.283185307179586),
    ],
)
def test_angles_accept_multiples_of_pi(text: str, value: float) -> None:
    assert parse_angle(text, "x") == pytest.approx(value)
