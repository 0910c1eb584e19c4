"""The daemon in real time: periods missed and lost at 200 Hz (idle, two CPU hogs) and 1 kHz.

Run: ``.venv/bin/python benchmarks/realtime_loop.py [--repeats 3] [--seconds 8]``.

Plant and daemon run in real time inside a private network namespace (`hil.netns`), law
``proposed``, telemetry off, for `--seconds` of the paper's scenario; then the daemon gets
SIGTERM and its last log lines give its cycles over its whole run (its wait for the plant's
start-up and the plant's tail included), deadline misses (cycles that started more than
a period late) and skipped periods (periods of the grid that never ran). Three cases: 200 Hz;
200 Hz with two busy-loop processes beside it (started here, ended by pid); 1 kHz with the
daemon under ``chrt -f 50 taskset -c 1`` (SCHED_FIFO and pinned, set from outside: the daemon
does not set them itself yet). Prints figures only.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_report import row, spread, write_rows
from chain_lockstep import chain_config

from hil.chain import Bench, hil_command
from hil.netns import netns_available

STOPPED = re.compile(r"stopped after (\d+) cycles \((\d+) overruns, (\d+) deadline misses")
SKIPPED = re.compile(r"skipped_periods=(\d+)")


def one_run(cfg: Path, out: Path, seconds: float, prefix: list[str]) -> tuple[int, int, int]:
    """(cycles, deadline misses, skipped periods) of one real-time run."""
    with Bench(out, private_netns=True) as bench:
        daemon = bench.start("daemon", [*prefix, *hil_command("run", "--config", str(cfg))])
        bench.start(
            "plant",
            hil_command(
                "plant", "--config", str(cfg), "--duration", str(seconds), "--out", str(out)
            ),
        )
        bench.wait("plant", timeout=seconds * 3 + 60)
        bench.terminate("daemon")
        text = daemon.log_text()
    stopped = STOPPED.findall(text)
    if not stopped:
        raise RuntimeError(f"no 'stopped after' line in the daemon's log: {text[-600:]}")
    cycles, _, misses = (int(x) for x in stopped[-1])
    skipped = SKIPPED.findall(text)
    return cycles, misses, int(skipped[-1]) if skipped else 0


def hogs(n: int) -> list[subprocess.Popen[bytes]]:
    """`n` CPU-bound processes."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--json", type=Path, help="write the table rows for make bench here")
    args = parser.parse_args()
    if not netns_available():
        print("no private network namespace here: the real-time benchmark does not run")
        write_rows(args.json, [row("real-time loop", "not measured (no netns)")])
        return
    fifo: list[str] = []
    tools = shutil.which("chrt") and shutil.which("taskset")
    if tools and subprocess.run(["chrt", "-f", "50", "true"], capture_output=True).returncode == 0:
        fifo = ["chrt", "-f", "50", "taskset", "-c", "1"]
    cases: list[tuple[str, int, int, list[str]]] = [
        ("200 Hz", 200, 0, []),
        ("200 Hz, two CPU hogs", 200, 2, []),
    ]
    if fifo:
        cases.append(("1 kHz, SCHED_FIFO + pinned", 1000, 0, fifo))
    rows = []
    with tempfile.TemporaryDirectory(prefix="hil-rt-bench-") as tmp:
        for name, rate, n_hogs, prefix in cases:
            cfg = Path(tmp) / f"rt{rate}.toml"
            cfg.write_text(chain_config("realtime", rate))
            late, lost, loads = [], [], []
            for k in range(args.repeats):
                started = hogs(n_hogs)
                try:
                    time.sleep(0.5 if started else 0.0)
                    cycles, misses, skipped = one_run(
                        cfg, Path(tmp) / f"{rate}-{n_hogs}-{k}", args.seconds, prefix
                    )
                finally:
                    for p in started:
                        p.terminate()
                        p.wait()
                periods = cycles + skipped
                late.append(100.0 * misses / periods)
                lost.append(100.0 * skipped / periods)
                loads.append(os.getloadavg()[0])
                print(
                    f"  {name}, run {k + 1}: {periods} periods, {misses} late, {skipped} never "
                    f"ran | load {loads[-1]:.2f}",
                    flush=True,
                )
            fmt = "{:.2f}"
            rows.append(
                row(
                    f"real time {name}: periods late / never ran",
                    f"{spread(late, fmt)} % / {spread(lost, fmt)} %",
                    "<= 0.1 % each" if n_hogs or rate == 1000 else "",
                    max(max(late), max(lost)) <= 0.1 if n_hogs or rate == 1000 else None,
                    spread(loads, fmt),
                )
            )
    write_rows(args.json, rows)


if __name__ == "__main__":
    main()
