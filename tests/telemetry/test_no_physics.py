"""The telemetry's wire contract and the operator tools load none of the physics.

An operator's laptop that only watches, records, plots or commands must not need MuJoCo or
pinocchio. The import-linter contract in pyproject.toml keeps the static graph clean; these
tests check what an interpreter really loads (package ``__init__`` files and lazy imports
included), each in a fresh subprocess.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: Top-level packages (or modules) an operator tool must never load.
PHYSICS = ("mujoco", "pinocchio", "controller", "hil.config", "hil.daemon")

#: The log.csv state-log format the tools export and plot is `description.state_log` (numpy, no
#: MuJoCo): no part of sim_bridge is allowed.
SIM_BRIDGE_ALLOWED: set[str] = set()

PROBE = """
import importlib, json, pkgutil, sys
import hil.operator, hil.telemetry
from hil.cli import main
for pkg in (hil.telemetry, hil.operator):
    for m in pkgutil.iter_modules(pkg.__path__, pkg.__name__ + "."):
        importlib.import_module(m.name)
for m in {extra!r}:  # what the tools import inside their functions
    importlib.import_module(m)
if sys.argv[1:]:
    try:
        main(sys.argv[1:])
    except SystemExit as exc:
        assert exc.code in (0, None), exc.code
print(json.dumps(sorted(sys.modules)))
"""

#: Modules the operator tools import lazily (``hil plot`` draws with `hil.operator.figures`).
LAZY = ("hil.cli_args", "hil.operator.figures", "hil.operator.recording", "description.state_log")


def _loaded(*args: str) -> list[str]:
    proc = subprocess.run(
        [sys.executable, "-c", PROBE.format(extra=LAZY), *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    loaded: list[str] = json.loads(proc.stdout.strip().splitlines()[-1])
    return loaded


def _physics(loaded: list[str]) -> list[str]:
    bad = [m for m in loaded if any(m == p or m.startswith(p + ".") for p in PHYSICS)]
    bad += [m for m in loaded if m.split(".")[0] == "sim_bridge" and m not in SIM_BRIDGE_ALLOWED]
    return bad


def test_every_telemetry_and_operator_module_imports_none_of_the_physics() -> None:
    loaded = _loaded()
    assert "hil.telemetry.session" in loaded and "hil.operator.foxglove_bridge" in loaded
    assert _physics(loaded) == []


@pytest.mark.parametrize("tool", ["telemetry", "record", "plot", "command", "foxglove"])
def test_operator_tool_help_imports_none_of_the_physics(tool: str) -> None:
    assert _physics(_loaded(tool, "--help")) == []


#: What ``hil.operator.cli`` imports inside its commands, never at import (``--help`` is quick).
HEAVY = ("zenoh", "mcap", "matplotlib", "numpy", "msgspec", "msgpack")

ALONE = """
import json, sys
import hil.operator.cli
print(json.dumps(sorted(sys.modules)))
"""


def test_the_operator_cli_alone_is_light_and_does_not_import_the_main_cli() -> None:
    proc = subprocess.run([sys.executable, "-c", ALONE], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    loaded: list[str] = json.loads(proc.stdout.strip().splitlines()[-1])
    assert _physics(loaded) == []
    assert "hil.cli" not in loaded  # no hil.cli <-> hil.operator.cli cycle
    assert [m for m in loaded if m.split(".")[0] in HEAVY] == []
    assert [m for m in loaded if m.startswith("hil.")] == [
        "hil.errors",
        "hil.operator",
        "hil.operator.cli",
        "hil.telemetry",
        "hil.telemetry.errors",
        "hil.telemetry.keys",
    ]
