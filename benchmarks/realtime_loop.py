"""The daemon in real time: periods lost and IMU-to-command latency at 200 Hz and 1 kHz.

Run: ``.venv/bin/python benchmarks/realtime_loop.py [--repeats 3] [--seconds 8]
[--interface bench]`` (CAN on python-can's udp_multicast, the default, or the desk's bench bus).

Plant and daemon run in real time inside a private network namespace (`hil.desk.netns`), law
``proposed``, telemetry off, for `--seconds` of the paper's scenario; then the daemon gets
SIGTERM and its last log lines give its cycles over its whole run (its wait for the plant's
start-up and the plant's tail included), deadline misses (cycles that started more than a
period late), lost periods (periods of the grid that never ran, ``skipped_periods``) and the
IMU-to-command latency (an IMU sample's arrival to the send of the command computed on it,
p50/p99 over the run's last 4096 commands, ``imu_to_command_*_us``; and from the completion
of the sample set, the loop's own share, ``set_to_command_*_us``); the plant's last line
gives its own late and lost periods. Four cases: 200 Hz; 200 Hz with two busy-loop processes
beside it (started here, ended by pid), with the time-sharing scheduler and with both
processes at SCHED_FIFO (set from their config, as the deployment does); 1 kHz with the
daemon setting SCHED_FIFO 50, CPU 1 and mlockall itself (``[controller] realtime_*``,
``lock_memory``) and the plant pinned to CPU 0 (``[plant] realtime_cpus``). The daemon's
``cycle_work_p50_us`` at 200 Hz is the cycle-work figure. Prints figures only.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from bench_report import row, spread, write_rows
from chain_lockstep import INTERFACES, chain_config

from hil.desk.chain import Bench, hil_command
from hil.desk.netns import netns_available

STOPPED = re.compile(r"stopped after (\d+) cycles \((\d+) overruns, (\d+) deadline misses")
SKIPPED = re.compile(r"skipped_periods=(\d+)")
LATENCY = re.compile(r"imu_to_command_(p50|p99)_us=(\d+)")
SET_LATENCY = re.compile(r"set_to_command_(p50|p99)_us=(\d+)")
WORK = re.compile(r"cycle_work_(p50|p99)_us=(\d+)")
PLANT = re.compile(r"plant stopped at .*?(\d+) overruns, (\d+) lost periods")
REALTIME = re.compile(r"real time: .*")

#: The 1 kHz case: the daemon sets its own scheduling, the plant keeps to the other CPU.
FIFO_KEYS = {
    "[controller]\n": (
        '[controller]\nrealtime_policy = "fifo"\nrealtime_priority = 50\n'
        "realtime_cpus = [1]\nlock_memory = true\n"
    ),
    "[plant]\n": "[plant]\nrealtime_cpus = [0]\n",
}

#: The loaded cases with the deployment's scheduling: both processes SCHED_FIFO, not pinned
#: (the daemon 50 as the systemd unit, the plant 49), as tests/e2e/test_realtime_load.py.
FIFO_BOTH_KEYS = {
    "[controller]\n": '[controller]\nrealtime_policy = "fifo"\nrealtime_priority = 50\n',
    "[plant]\n": '[plant]\nrealtime_policy = "fifo"\nrealtime_priority = 49\n',
}


@dataclass
class Run:
    """What one real-time run gave."""

    cycles: int
    misses: int
    skipped: int
    latency_us: dict[str, int]
    set_latency_us: dict[str, int]
    work_us: dict[str, int]
    plant_late: int
    plant_lost: int
    settings: str


def one_run(cfg: Path, out: Path, seconds: float) -> Run:
    """The daemon's and the plant's counts of one real-time run."""
    with Bench(out, private_netns=True) as bench:
        daemon = bench.start("daemon", hil_command("run", "--config", str(cfg)))
        bench.start(
            "plant",
            hil_command(
                "plant", "--config", str(cfg), "--duration", str(seconds), "--out", str(out)
            ),
        )
        bench.wait("plant", timeout=seconds * 3 + 60)
        bench.terminate("daemon")
        text = daemon.log_text()
        plant_text = bench.processes["plant"].log_text()
    stopped = STOPPED.findall(text)
    if not stopped:
        raise RuntimeError(f"no 'stopped after' line in the daemon's log: {text[-600:]}")
    cycles, _, misses = (int(x) for x in stopped[-1])
    skipped = SKIPPED.findall(text)
    plant = PLANT.findall(plant_text)
    settings = REALTIME.findall(text)
    return Run(
        cycles,
        misses,
        int(skipped[-1]) if skipped else 0,
        {k: int(v) for k, v in LATENCY.findall(text)},
        {k: int(v) for k, v in SET_LATENCY.findall(text)},
        {k: int(v) for k, v in WORK.findall(text)},
        int(plant[-1][0]) if plant else -1,
        int(plant[-1][1]) if plant else -1,
        settings[0] if settings else "?",
    )


def hogs(n: int) -> list[subprocess.Popen[bytes]]:
    """`n` CPU-bound processes."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--interface", choices=INTERFACES, default="udp_multicast")
    parser.add_argument("--json", type=Path, help="write the table rows for make bench here")
    args = parser.parse_args()
    bus = f" ({args.interface})"
    if not netns_available():
        print("no private network namespace here: the real-time benchmark does not run")
        write_rows(args.json, [row(f"real-time loop{bus}", "not measured (no netns)")])
        return
    cases: list[tuple[str, int, int, dict[str, str]]] = [
        ("200 Hz", 200, 0, {}),
        ("200 Hz, two CPU hogs", 200, 2, {}),
        ("200 Hz, two CPU hogs, SCHED_FIFO (daemon and plant)", 200, 2, FIFO_BOTH_KEYS),
        ("1 kHz, SCHED_FIFO + pinned (set by the daemon)", 1000, 0, FIFO_KEYS),
    ]
    rows = []
    with tempfile.TemporaryDirectory(prefix="hil-rt-bench-") as tmp:
        for name, rate, n_hogs, fifo in cases:
            cfg = Path(tmp) / f"rt{rate}-{n_hogs}-{len(fifo)}.toml"
            text = chain_config("realtime", rate, args.interface)
            for key, value in fifo.items():
                text = text.replace(key, value, 1)
            cfg.write_text(text)
            late, lost, p50, p99, work, loads = [], [], [], [], [], []
            for k in range(args.repeats):
                started = hogs(n_hogs)
                try:
                    time.sleep(0.5 if started else 0.0)
                    r = one_run(cfg, Path(tmp) / f"{rate}-{n_hogs}-{k}", args.seconds)
                finally:
                    for p in started:
                        p.terminate()
                        p.wait()
                periods = r.cycles + r.skipped
                late.append(100.0 * r.misses / periods)
                lost.append(100.0 * r.skipped / periods)
                p50.append(r.latency_us.get("p50", -1) / 1e3)
                p99.append(r.latency_us.get("p99", -1) / 1e3)
                work.append(float(r.work_us.get("p50", -1)))
                loads.append(os.getloadavg()[0])
                print(
                    f"  {name}, run {k + 1}: {periods} periods, {r.misses} late, {r.skipped} "
                    f"lost; IMU-to-command p50 {p50[-1]:.2f} ms, p99 {p99[-1]:.2f} ms (from the "
                    f"complete set: p50 {r.set_latency_us.get('p50', -1) / 1e3:.2f}, p99 "
                    f"{r.set_latency_us.get('p99', -1) / 1e3:.2f} ms); plant "
                    f"{r.plant_late} late, {r.plant_lost} lost; cycle work p50 {work[-1]:.0f} us "
                    f"| load {loads[-1]:.2f}",
                    flush=True,
                )
                if k == 0 and fifo:
                    print(f"    daemon: {r.settings}")
            fmt = "{:.2f}"
            # the targets: 1 kHz misses <= 0.1 %; under two hogs at 200 Hz <= 0.1 % of periods lost
            if rate == 1000:
                target, met = "<= 0.1 % each", max(max(late), max(lost)) <= 0.1
            elif n_hogs:
                target, met = "lost <= 0.1 %", max(lost) <= 0.1
            else:
                target, met = "", None
            rows.append(
                row(
                    f"real time {name}{bus}: periods late / lost",
                    f"{spread(late, fmt)} % / {spread(lost, fmt)} %",
                    target,
                    met,
                    spread(loads, fmt),
                )
            )
            if rate == 200 and not n_hogs:
                rows.append(
                    row(
                        f"daemon cycle work p50, 200 Hz{bus} (rules, law, encode+send, telemetry)",
                        f"{spread(work, '{:.0f}')} us",
                        "<= 150 us",
                        max(work) <= 150,
                        spread(loads, fmt),
                    )
                )
            rows.append(
                row(
                    f"real time {name}{bus}: IMU-to-command latency p50 / p99",
                    f"{spread(p50, fmt)} / {spread(p99, fmt)} ms",
                    "p99 <= 1 ms" if rate == 200 and not n_hogs else "",
                    max(p99) <= 1.0 if rate == 200 and not n_hogs else None,
                    spread(loads, fmt),
                )
            )
    write_rows(args.json, rows)


if __name__ == "__main__":
    main()
