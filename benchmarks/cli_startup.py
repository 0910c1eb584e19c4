"""Start-up time of the ``hil`` command: ``hil --help`` and ``hil <command> --help``.

Run: ``.venv/bin/python benchmarks/cli_startup.py [--repeats 3]``.

Each command runs as a fresh process (the venv's ``hil`` entry point), `--repeats` times, in
turn; the figure is the wall time from start to exit, and how many modules it imported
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

COMMANDS = ("", "simulate", "tune", "telemetry", "campaign", "analyze", "run", "plant", "demo")
TARGET_S = 0.3


def wall(argv: list[str]) -> float:
    """Seconds from start to exit of `argv` (output discarded)."""
    t0 = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    return time.perf_counter() - t0


def module_count(args: list[str]) -> int:
    """Modules imported by ``hil ARGS``."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "hil.cli", *args],
        capture_output=True,
        text=True,
        check=True,
    )
    return proc.stderr.count("import time:") - 1  # the header line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, help="write the table rows for make bench here")
    args = parser.parse_args()
    hil = str(Path(sys.executable).with_name("hil"))
    times: dict[str, list[float]] = {c: [] for c in COMMANDS}
    for _ in range(args.repeats):
        for c in COMMANDS:
            times[c].append(wall([hil, *([c] if c else []), "--help"]))
    wall([sys.executable, "-c", "pass"])
    bare = min(wall([sys.executable, "-c", "pass"]) for _ in range(args.repeats))
    print(f"hil <command> --help, {args.repeats} runs each (python -c pass: {bare:.3f} s)")
    rows = []
    for c in COMMANDS:
        name = f"hil {c} --help" if c else "hil --help"
        n = module_count([*([c] if c else []), "--help"])
        worst = max(times[c])
        print(f"  {name:22s} {spread(times[c], '{:.2f}')} s, {n} modules")
        rows.append(
            row(
                f"start-up, `{name}`",
                f"{spread(times[c], '{:.2f}')} s ({n} modules)",
                f"< {TARGET_S} s",
                worst < TARGET_S,
            )
        )
    print(f"  load average {os.getloadavg()[0]:.2f}")
    write_rows(args.json, rows)


if __name__ == "__main__":
    main()
