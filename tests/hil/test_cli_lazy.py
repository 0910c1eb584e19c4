"""`hil` imports only what its subcommand needs; the listing of the others stays true."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from hil.cli import OTHER_COMMANDS, build_parser

HEAVY = ("numpy", "mujoco", "pinocchio", "matplotlib", "zenoh", "can", "cantools", "pymavlink")

PROBE = """
import json, sys
from hil.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in {heavy})))
"""


def _helps(parser: argparse.ArgumentParser) -> dict[str, str | None]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a.help for a in sub._choices_actions}


def test_listing_lines_equal_the_modules_own() -> None:
    full = _helps(build_parser())
    listed = _helps(build_parser(""))
    assert list(listed) == list(full)
    for name, (_, help_line) in OTHER_COMMANDS.items():
        assert full[name] == help_line, name
    assert listed == full


@pytest.mark.parametrize(
    "args", [["--help"], ["simulate", "--help"], ["tune", "--help"], ["analyze", "--help"]]
)
def test_help_imports_none_of_the_physics(args: list[str]) -> None:
    code = PROBE.format(heavy=repr(set(HEAVY)))
    proc = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == []


def test_each_subcommand_gets_its_full_parser() -> None:
    for name in OTHER_COMMANDS:
        parser = build_parser(name)
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        assert sub.choices[name].add_help, name  # the real parser, not the listing stub
