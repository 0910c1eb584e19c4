"""The `hil` command line: what users type, and the one-line errors of bad input.

The cases run in-process (``hil.cli.main`` returns the exit status); two start a process: the
console script itself, and an install without MuJoCo (`test_a_missing_extra_is_one_line`).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.cli.app import build_parser, main, parse_angle
from hil.config import load_config
from hil.daemon.factory import build_controller
from hil.extras import missing_extra

TILTED_ARM = "-0.6,1.2,0.3,-0.8,0.2,0.5,0"


def run_hil(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """``hil ARGS`` in this process: (exit status, stdout, stderr)."""
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc: int, err: str, fragment: str) -> None:
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hil: error: ")
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in err


def test_equilibrium_prints_qm_star(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, err = run_hil(capsys, "equilibrium", "--qr-des", "pi/4,pi/2,0,0,0,0,0")
    assert rc == 0, err
    assert out.strip() == "q_m* = [-0.426933, 0.426933] m"


def test_a_list_that_starts_with_a_minus_is_a_value(capsys: pytest.CaptureFixture[str]) -> None:
    # argparse alone reads "-0.6,..." as an unknown option and says "expected one argument"
    args = build_parser("").parse_args(
        ["simulate", "--qr-des", TILTED_ARM, "--gamma-des", "-pi/4", "--wire", "--out", "x"]
    )
    assert (args.qr_des, args.gamma_des, args.wire, args.out) == (TILTED_ARM, "-pi/4", True, "x")
    rc, spaced, err = run_hil(capsys, "equilibrium", "--qr-des", TILTED_ARM)
    assert rc == 0, err
    rc, joined, err = run_hil(capsys, "equilibrium", f"--qr-des={TILTED_ARM}")
    assert rc == 0, err
    assert spaced == joined
    # the very targets given: q_m* of the arm at q1 = -0.6 rad, q4 = -0.8 rad
    qr = np.array([float(v) for v in TILTED_ARM.split(",")])
    qm = build_controller(load_config(None), qr_des=qr, gamma_des=0.0).targets.qm_star
    assert spaced.strip() == f"q_m* = [{qm[0]:.6f}, {qm[1]:.6f}] m"


def test_an_option_is_never_taken_for_a_value(capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = run_hil(capsys, "simulate", "--qr-des", "--out", "x")
    assert_one_line_error(rc, err, "--qr-des: expected one argument")
    assert "written --qr-des=VALUE" in err


def test_simulate_writes_the_log_and_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, out, err = run_hil(
        capsys,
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
    assert rc == 0, err
    lines = (tmp_path / "log.csv").read_text().splitlines()
    assert lines[0].startswith("t,alpha,beta,gamma,qm_x,qm_y,q1,q2,q3,q4,q5,q6,q7,xc,yc,")
    assert len(lines) == 1 + 401  # 2 s at 200 Hz, both ends
    first = [float(v) for v in lines[1].split(",")]
    assert first[0] == 0.0 and first[1] == pytest.approx(0.02)
    assert (tmp_path / "proposed.png").stat().st_size > 10_000
    assert "progress" not in out
    assert "simulate proposed" in err  # progress goes to stderr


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
        (
            ("simulate", "--qr-des", "-x,0,0,0,0,0,0", "--out", "x"),
            "--qr-des[1]: '-x' is not a number",
        ),
        (("simulate", "--gamma-des", "-pi/0", "--out", "x"), "division by zero in '-pi/0'"),
        (
            ("simulate", "--duration", "-1", "--out", "x"),
            "argument --duration: must be > 0 and <= 3600, got -1",
        ),
        (("simulate", "--duration", "soon", "--out", "x"), "--duration: 'soon' is not a number"),
        (("simulate", "--duration", "inf", "--out", "x"), "--duration: must be > 0 and <= 3600"),
        (("reproduce", "--duration", "nan", "--out", "x"), "--duration: must be > 0 and <= 3600"),
        (("demo", "--duration", "1e9", "--out", "x"), "--duration: must be > 0 and <= 3600"),
        (("tune", "--evaluations", "0"), "argument --evaluations: must be 1..100000, got 0"),
        (("tune", "--zeta-phi", "-1"), "argument --zeta-phi: must be > 0 and <= 10, got -1"),
        (("simulate", "--initial-roll", "2", "--out", "x"), "--initial-roll = 2 rad"),
        (("simulate", "--initial-roll", "-0.6", "--out", "x"), "--initial-roll = -0.6 rad"),
        (("simulate",), "the following arguments are required: --out"),
        (
            ("equilibrium", "--qr-des", "0,pi/2,0,0,0,0,0", "--config", "missing.toml"),
            "cannot read config",
        ),
        (("fly",), "invalid choice: 'fly'"),
    ],
)
def test_bad_arguments_give_one_line_and_status_2(
    args: tuple[str, ...], fragment: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = tuple(str(tmp_path / "x") if a == "x" else a for a in args)
    rc, out, err = run_hil(capsys, *args)
    assert_one_line_error(rc, err, fragment)
    assert out == ""


def test_equilibrium_outside_the_rails(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "short_rails.toml"
    cfg.write_text("[model]\nrail_travel = 0.3\n")
    rc, _, err = run_hil(
        capsys, "equilibrium", "--qr-des", "pi/4,pi/2,0,0,0,0,0", "--config", str(cfg)
    )
    assert_one_line_error(rc, err, "lies outside the rails (+-0.3 m)")


def test_malformed_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[gains.proposed]\nK_c = 'big'\n")
    rc, _, err = run_hil(capsys, "equilibrium", "--config", str(cfg))
    assert_one_line_error(rc, err, "gains.proposed.K_c must be")
    cfg.write_text("[controller]\nlaw = \n")
    rc, _, err = run_hil(capsys, "equilibrium", "--config", str(cfg))
    assert_one_line_error(rc, err, "not valid TOML")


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


@pytest.mark.parametrize(
    ("command", "module", "line"),
    [
        ("simulate", "mujoco", "simulate needs the 'desk' extra (mujoco is missing; pip install"),
        # the desk includes the platform: a desk command asks for the desk
        ("simulate", "pinocchio", "simulate needs the 'desk' extra (pinocchio is missing;"),
        (
            "run",
            "pinocchio.utils",
            "run needs the 'platform' extra (pinocchio is missing; "
            "pip install 'pendulum-hil[platform]')",
        ),
        ("run", "can", "run needs the 'platform' extra (can is missing;"),
        ("campaign", "distributed", "campaign needs the 'campaign' extra"),
        ("plot", "matplotlib", "plot needs matplotlib, a dependency of the core install"),
    ],
)
def test_each_missing_dependency_names_its_extra(command: str, module: str, line: str) -> None:
    message = missing_extra(command, module)
    assert message is not None and message.startswith(line)


def test_a_module_no_extra_installs_keeps_its_traceback() -> None:
    assert missing_extra("simulate", "hil.no_such_module") is None


BLOCKED = """
import sys
sys.modules["mujoco"] = None  # an install without the 'desk' extra
from hil.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_a_missing_extra_is_one_line(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", BLOCKED, "simulate", "--duration", "1", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert_one_line_error(
        proc.returncode,
        proc.stderr,
        "simulate needs the 'desk' extra (mujoco is missing; pip install 'pendulum-hil[desk]')",
    )
    assert not (tmp_path / "log.csv").exists()


def test_the_console_script() -> None:
    hil = Path(sys.executable).with_name("hil")
    listing = subprocess.run([hil, "--help"], capture_output=True, text=True, timeout=60)
    assert listing.returncode == 0, listing.stderr
    for name in ("simulate", "run", "plant", "demo", "telemetry", "record", "plot", "campaign"):
        assert f"    {name} " in listing.stdout, name
    bad = subprocess.run([hil, "fly"], capture_output=True, text=True, timeout=60)
    assert_one_line_error(bad.returncode, bad.stderr, "invalid choice: 'fly'")
