"""``make bench``: every benchmark in turn, one table (figure, value, target, met), a results file.

Run: ``.venv/bin/python benchmarks/bench.py [--out out/bench] [--quick]``.

Each benchmark runs as its own process with ``--json`` and hands back its rows
(`bench_report.row`); the controller step runs a second time under SCHED_FIFO (``chrt -f``)
where this user may, as the daemon is meant to run. The table goes to stdout and to
``<out>/results.md`` (with the date, the machine and the load averages) and
``<out>/results.json``. A target not met is printed as not met; the exit status is 0 either
way (benchmarks are not tests).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent

#: (script, arguments, arguments with --quick).
BENCHMARKS: tuple[tuple[str, tuple[str, ...], tuple[str, ...]], ...] = (
    ("controller_step.py", ("--repeats", "3"), ("--repeats", "1", "--steps", "1000")),
    ("identification_step.py", ("--repeats", "3"), ("--repeats", "1", "--steps", "1000")),
    ("can_codec.py", ("--repeats", "3"), ("--repeats", "1", "--periods", "300")),
    ("mavlink_codec.py", ("--repeats", "5"), ("--repeats", "1", "--samples", "500")),
    ("simulate_speed.py", ("--repeats", "3"), ("--repeats", "1", "--duration", "5")),
    ("cli_startup.py", ("--repeats", "3"), ("--repeats", "1")),
    ("chain_lockstep.py", ("--repeats", "2"), ("--repeats", "1", "--long", "8")),
    (
        "chain_lockstep.py",
        ("--repeats", "2", "--interface", "bench"),
        ("--repeats", "1", "--long", "8", "--interface", "bench"),
    ),
    ("realtime_loop.py", ("--repeats", "2"), ("--repeats", "1", "--seconds", "4")),
    (
        "realtime_loop.py",
        ("--repeats", "2", "--interface", "bench"),
        ("--repeats", "1", "--seconds", "4", "--interface", "bench"),
    ),
)

#: The targets this table names but cannot measure, each with the reason (empty: all measured).
NOT_MEASURED: tuple[tuple[str, str, str], ...] = ()


def run_one(script: str, args: tuple[str, ...], prefix: list[str], label: str) -> list[Any]:
    """Run one benchmark; its rows (a 'failed' row when it fails)."""
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as tmp:
        path = Path(tmp.name)
    argv = [*prefix, sys.executable, str(HERE / script), *args, "--json", str(path)]
    print(f"== {script}{label}", flush=True)
    t0 = time.monotonic()
    proc = subprocess.run(argv, cwd=HERE.parent, check=False)
    print(f"   ({time.monotonic() - t0:.0f} s)", flush=True)
    try:
        rows: list[Any] = json.loads(path.read_text()) if proc.returncode == 0 else []
    except (OSError, ValueError):
        rows = []
    finally:
        path.unlink(missing_ok=True)
    if not rows:
        return [
            {
                "figure": script + label,
                "value": f"failed (exit {proc.returncode})",
                "target": "",
                "met": False,
                "load": f"{os.getloadavg()[0]:.2f}",
            }
        ]
    for r in rows:
        r["figure"] += label
    return rows


def fifo_prefix() -> list[str] | None:
    """``chrt -f 10`` when this process may use SCHED_FIFO, else None."""
    chrt = shutil.which("chrt")
    if chrt is None:
        return None
    ok = subprocess.run([chrt, "-f", "10", "true"], capture_output=True, check=False)
    return [chrt, "-f", "10"] if ok.returncode == 0 else None


def table(rows: list[Any]) -> str:
    """The rows as a Markdown table."""
    lines = ["| figure | value | target | met | load |", "|---|---|---|---|---|"]
    for r in rows:
        met = "" if r["met"] is None else "yes" if r["met"] else "**no**"
        value = str(r["value"]).replace("|", "\\|")
        lines.append(f"| {r['figure']} | {value} | {r['target']} | {met} | {r['load']} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench"))
    parser.add_argument("--quick", action="store_true", help="one short repeat of each")
    args = parser.parse_args()
    load_before = os.getloadavg()
    started = time.monotonic()
    rows: list[Any] = []
    for script, full, quick in BENCHMARKS:
        bench_args = quick if args.quick else full
        rows += run_one(script, bench_args, [], "")
        if script == "controller_step.py" and (prefix := fifo_prefix()) is not None:
            rows += run_one(script, bench_args, prefix, " [SCHED_FIFO]")
    load = f"{os.getloadavg()[0]:.2f}"
    rows += [
        {"figure": f, "value": f"not measured: {why}", "target": t, "met": None, "load": load}
        for f, t, why in NOT_MEASURED
    ]
    load_after = os.getloadavg()
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    head = (
        f"`make bench` on {now}: {platform.node()}, {os.cpu_count()} CPUs, Python "
        f"{platform.python_version()}; load average (1, 5, 15 min) "
        f"{' '.join(f'{x:.2f}' for x in load_before)} before, "
        f"{' '.join(f'{x:.2f}' for x in load_after)} after; "
        f"{time.monotonic() - started:.0f} s in all. Ranges are over the repeats; "
        "`load` is the 1-min load average when the figure was taken."
    )
    text = f"{head}\n\n{table(rows)}\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.md").write_text(text)
    (args.out / "results.json").write_text(json.dumps({"header": head, "rows": rows}, indent=1))
    print()
    print(text)
    print(f"wrote {args.out / 'results.md'}")


if __name__ == "__main__":
    main()
