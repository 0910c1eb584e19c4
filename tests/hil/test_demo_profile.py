"""`hil demo --profile`: the demo's configuration on each drive profile, and the one bus the
CiA 402 demo cannot run on (the chain itself: tests/e2e/test_demo.py)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from hil.config import load_config
from hil.desk.chain import hil_command
from hil.desk.demo import BusChoice, demo_config

BUS = BusChoice("bench", "239.74.163.2", True, False, "a test")


def test_the_demo_config_names_the_profile_and_keeps_the_dbc_the_default(tmp_path: Path) -> None:
    cfg = tmp_path / "demo.toml"
    cfg.write_text(demo_config(BUS, "lockstep", 7447, 14550))
    assert load_config(cfg).can.profile == "pendulum-hil"
    assert "profile" not in cfg.read_text()
    cfg.write_text(demo_config(BUS, "lockstep", 7447, 14550, "cia402"))
    loaded = load_config(cfg)
    assert loaded.can.profile == "cia402" and loaded.can.interface == "bench"
    assert loaded.can.cia402.node_ids.arm_j7 == 11  # the defaults of [can.cia402]


def test_the_cia402_demo_refuses_the_in_process_bus_in_one_line(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.run(
        hil_command("demo", "--profile", "cia402", "--bus", "virtual", "--out", str(out)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "hil: error: --profile cia402 needs a bus between processes: a vcan0, or a private "
        "network namespace for the bench bus (here: no vcan0 and no network namespace; "
        "python-can's in-process virtual bus)"
    ]
    assert not out.exists() or not any(out.iterdir())  # refused before anything was written


def test_the_demo_can_start_from_a_swing(tmp_path: Path) -> None:
    cfg = tmp_path / "demo.toml"
    cfg.write_text(demo_config(BUS, "lockstep", 7447, 14550, initial=(0.05, -0.03)))
    plant = load_config(cfg).plant
    assert (plant.initial_roll, plant.initial_pitch) == (0.05, -0.03)
    cfg.write_text(demo_config(BUS, "lockstep", 7447, 14550))
    assert "initial_roll" not in cfg.read_text()


def test_a_swing_beyond_the_model_is_refused_in_one_line(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.run(
        hil_command("demo", "--initial-roll", "0.6", "--bus", "virtual", "--out", str(out)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "hil: error: --initial-roll = 0.6 rad: more than 0.5 rad is outside the model's range"
    ]
    assert not out.exists() or not any(out.iterdir())


def test_the_figure_marks_where_the_arm_swing_mode_ran() -> None:
    from dataclasses import dataclass

    from msgspec import UNSET

    from hil.operator.figures import mode_marks

    @dataclass
    class St:
        t: float
        law_arm_swing: object

    states = [St(0.0, UNSET), St(1.0, False), St(9.5, True), St(10.0, True), St(96.0, False)]
    marks = mode_marks(states)
    assert [(m.t, m.kind, m.label) for m in marks] == [
        (9.5, "mode", "arm swing on"),
        (96.0, "mode", "arm swing off"),
    ]
    assert mode_marks([St(0.0, UNSET), St(1.0, UNSET)]) == []
