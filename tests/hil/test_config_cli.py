"""Every bad-input case of the config and the CLI: one line ``hil: error: ...``, exit 2.

The cases run in-process (``hil.cli.main``), none of them starts a daemon or a plant.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.cli import main

BIG = 5_000_000


def _file(tmp_path: Path, name: str, content: str | bytes) -> str:
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return str(path)


CASES: dict[str, tuple[str, str | bytes, list[str], str]] = {
    # name: (command, config content, extra args, expected part of the message)
    "binary": ("equilibrium", bytes(range(256)), [], "binary file"),
    "utf16": ("equilibrium", '[controller]\nlaw = "pfl"\n'.encode("utf-16"), [], "UTF-16"),
    "latin1": ("equilibrium", '[can]\nchannel = "v\xe9"\n'.encode("latin-1"), [], "not UTF-8"),
    "gains_string": ("equilibrium", 'gains = "x"\n', [], "gains must be a table"),
    "model_number": ("equilibrium", "[model]\narm_link_masses = 3\n", [], "must be a list of 7"),
    "mavlink_url": ("run", '[mavlink]\nurl = "foo:bar:baz"\n', [], "mavlink.url: unsupported"),
    "source_system_0": ("run", "[mavlink]\nsource_system = 0\n", [], "source_system must be in"),
    "imu_seed": ("plant", "[plant]\nimu_seed = -1\n", [], "plant.imu_seed must be in"),
    "can_interface": ("run", '[can]\ninterface = "nosuchbus"\n', [], "unknown python-can"),
    "timeout_1e300": ("run", "[safety]\nimu_timeout_s = 1e300\n", [], "imu_timeout_s must be in"),
    "tilt_1e9": ("run", "[safety]\nmax_tilt_rad = 1e9\n", [], "max_tilt_rad must be in"),
    "gamma_1e300": ("run", "[controller]\ngamma_des = 1e300\n", [], "gamma_des must be in"),
    "command_timeout": ("plant", "[plant]\ncommand_timeout_s = 1e-9\n", [], "command_timeout_s"),
    "rate_0.001": ("run", "[controller]\nrate_hz = 0.001\n", [], "rate_hz must be in"),
    "value_5MB": ("run", '[can]\nchannel = "' + "x" * BIG + '"\n', [], "larger than 1 MiB"),
    "value_900kB": ("run", '[can]\nchannel = "' + "x" * 900_000 + '"\n', [], "longer than 256"),
    "key_missing": ("run", '[mavlink]\nsigning_key_file = "/nonexistent/k"\n', [], "signing key"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_config_is_one_line_and_exit_2(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    command, content, extra, expected = CASES[case]
    cfg = _file(tmp_path, "c.toml", content)
    rc = main([command, "--config", cfg, *extra])
    err = capsys.readouterr().err
    assert rc == 2, err[:300]
    assert err.startswith("hil: error: ") and err.count("\n") == 1, err[:300]
    assert expected in err and len(err) < 600


def test_config_from_dev_zero_is_refused_at_once(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--config", "/dev/zero"]) == 2
    assert capsys.readouterr().err == "hil: error: /dev/zero: config larger than 1 MiB\n"


@pytest.mark.parametrize("bad_out", ["file", "uncreatable"])
@pytest.mark.parametrize("command", ["plant", "simulate", "reproduce"])
def test_an_out_that_cannot_be_a_folder(
    bad_out: str, command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = _file(tmp_path, "afile", "x") if bad_out == "file" else "/proc/nope/out"
    cfg = _file(tmp_path, "ok.toml", "")
    assert main([command, "--config", cfg, "--out", out, "--duration", "0.01"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hil: error: --out ") and err.count("\n") == 1


BAD_VALUES = {
    # each bad value: TOML line -> the whole message after the file name
    "[safety]\nimu_timeout_s = 1e300": "safety.imu_timeout_s must be in [0.005, 1] s, got 1e+300",
    "[safety]\nfeedback_timeout_s = 1e300": (
        "safety.feedback_timeout_s must be in [0.005, 1] s, got 1e+300"
    ),
    "[safety]\nhold_timeout_s = 1e300": "safety.hold_timeout_s must be in [0, 60] s, got 1e+300",
    "[safety]\nmax_tilt_rad = 1e9": (
        "safety.max_tilt_rad must be in [0.01, 0.8] rad, got 1000000000.0"
    ),
    "[controller]\ngamma_des = 1e300": (
        "controller.gamma_des must be in [-6.28319, 6.28319] rad, got 1e+300"
    ),
    "[plant]\ncommand_timeout_s = 1e-9": (
        "plant.command_timeout_s must be in [0.001, 1] s, got 1e-09"
    ),
    "[controller]\nrate_hz = 0.001": "controller.rate_hz must be in [1, 2000] Hz, got 0.001",
    "[plant]\ncommand_timeout_s = 0.01": (
        "plant.command_timeout_s = 0.01 s is under 3 control periods (0.015 s)"
    ),
    "[telemetry]\nstate_rate_hz = inf": (
        "telemetry.state_rate_hz must be in [0.1, 1000] Hz, got inf"
    ),
    "[gains.robust]\ntau_b = nan": "gains.robust.tau_b must be in (0, 10000] s, got nan",
    "[model]\nwire_length = 1e300": "model.wire_length must be in (0, 100] m, got 1e+300",
}


@pytest.mark.parametrize("line", sorted(BAD_VALUES))
def test_each_insane_value_is_one_line_naming_the_key(
    line: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = _file(tmp_path, "c.toml", line + "\n")
    assert main(["equilibrium", "--config", cfg]) == 2
    assert capsys.readouterr().err == f"hil: error: {cfg}: {BAD_VALUES[line]}\n"


def test_a_long_bad_value_is_cut_to_80_characters(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = _file(tmp_path, "c.toml", '[plant]\nmode = "' + "turbo" * 1000 + '"\n')
    assert main(["equilibrium", "--config", cfg]) == 2
    err = capsys.readouterr().err
    shown = "'" + ("turbo" * 20)[:76] + "..."
    assert (
        err == f"hil: error: {cfg}: plant.mode must be one of 'lockstep', 'realtime', got {shown}\n"
    )
