"""Start-up time of the ``hil`` command: ``hil --help`` and ``hil <command> --help`` for each.

Run: ``.venv/bin/python benchmarks/cli_startup.py [--repeats 3]``.

Each command (every subcommand of ``hil --help``) runs as a fresh process (the venv's ``hil``
entry point), `--repeats` times, in turn; the figure is the wall time from start to exit, how
many modules it imported and whether MuJoCo, pinocchio or matplotlib was among them
(``python -X importtime``). Prints figures only.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from bench_report import row, spread, write_rows

TARGET_S = 0.3
PHYSICS = ("mujoco", "pinocchio", "matplotlib")


def commands() -> list[str]:
    """``""`` (plain ``hil --help``) and every subcommand that ``hil --help`` lists."""
    proc = subprocess.run(
        [sys.executable, "-c", LIST_COMMANDS], capture_output=True, text=True, check=True
    )
    return ["", *proc.stdout.split()]


LIST_COMMANDS = """
import argparse
from hil.cli.app import build_parser
sub = next(a for a in build_parser("")._actions if isinstance(a, argparse._SubParsersAction))
print(" ".join(sub.choices))
"""


def wall(argv: list[str]) -> float:
    """Seconds from start to exit of `argv` (output discarded)."""
    t0 = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    return time.perf_counter() - t0


def modules(args: list[str]) -> tuple[int, list[str]]:
    """How many modules ``hil ARGS`` imports, and which of `PHYSICS` among them."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "hil.cli", *args],
        capture_output=True,
        text=True,
        check=True,
    )
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("import time:")][1:]
    names = {ln.rsplit("|", 1)[-1].strip() for ln in lines}
    return len(lines), sorted(p for p in PHYSICS if p in names)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, help="write the table rows for make bench here")
    args = parser.parse_args()
    hil = str(Path(sys.executable).with_name("hil"))
    names = commands()
    times: dict[str, list[float]] = {c: [] for c in names}
    for _ in range(args.repeats):
        for c in names:
            times[c].append(wall([hil, *([c] if c else []), "--help"]))
    wall([sys.executable, "-c", "pass"])
    bare = min(wall([sys.executable, "-c", "pass"]) for _ in range(args.repeats))
    print(f"hil <command> --help, {args.repeats} runs each (python -c pass: {bare:.3f} s)")
    rows = []
    for c in names:
        name = f"hil {c} --help" if c else "hil --help"
        n, physics = modules([*([c] if c else []), "--help"])
        worst = max(times[c])
        heavy = f", imports {', '.join(physics)}" if physics else ""
        print(f"  {name:26s} {spread(times[c], '{:.2f}')} s, {n} modules{heavy}")
        rows.append(
            row(
                f"start-up, `{name}`",
                f"{spread(times[c], '{:.2f}')} s ({n} modules{heavy})",
                f"< {TARGET_S} s, no MuJoCo/pinocchio/matplotlib",
                worst < TARGET_S and not physics,
            )
        )
    print(f"  load average {os.getloadavg()[0]:.2f}")
    write_rows(args.json, rows)


if __name__ == "__main__":
    main()
