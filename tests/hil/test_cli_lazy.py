"""`hil` imports only what its subcommand needs; the listing of the others stays true."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

from hil.cli.app import OTHER_COMMANDS, build_parser

HEAVY = (
    "numpy",
    "scipy",
    "mujoco",
    "pinocchio",
    "matplotlib",
    "zenoh",
    "can",
    "cantools",
    "pymavlink",
    "numba",
)

# One interpreter runs ``hil --help`` and then every ``hil <command> --help`` in turn; after
# each it notes the heavy modules loaded so far, so the first command to load one is named.
PROBE = """
import json, sys
from hil.cli import main
seen = []
for argv in json.loads(sys.argv[1]):
    try:
        main(argv)
    except SystemExit as exc:
        assert exc.code == 0, (argv, exc.code)
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in {heavy})
    seen.append([" ".join(argv), loaded])
print(json.dumps(seen))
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


def test_every_help_imports_none_of_the_physics() -> None:
    commands = list(_helps(build_parser("")))
    assert len(commands) >= 13
    assert {"simulate", "run", "plant", "demo", "plot", "identify"} <= set(commands)
    argvs = [["--help"], *([name, "--help"] for name in commands)]
    code = PROBE.format(heavy=repr(set(HEAVY)))
    proc = subprocess.run(
        [sys.executable, "-c", code, json.dumps(argvs)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    assert [argv for argv, _ in seen] == [" ".join(a) for a in argvs]
    assert [(argv, loaded) for argv, loaded in seen if loaded] == []


def test_each_subcommand_gets_its_full_parser() -> None:
    for name in OTHER_COMMANDS:
        parser = build_parser(name)
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        assert sub.choices[name].add_help, name  # the real parser, not the listing stub
