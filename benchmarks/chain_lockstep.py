"""Speed of the lockstep HIL chain: `hil plant` and `hil run` as processes over CAN and MAVLink.

Run: ``.venv/bin/python benchmarks/chain_lockstep.py [--repeats 3] [--interface bench]``.

Inside a private network namespace (`hil.desk.netns`, CAN on python-can's udp_multicast or on the
desk's bench bus (``--interface bench``, `drivers.can.benchbus`), MAVLink on its loopback; no
packet leaves it), each repeat runs the chain twice, for a short and a long stretch of the
paper's scenario (law ``proposed``, telemetry off). The differences between the two runs take
the processes' start-up out: simulated seconds per wall second (the real-time factor), the
daemon's CPU time (user + system, every thread, from ``/proc/<pid>/stat``) per control period,
and the plant's (user + system of the reaped plant process, from ``getrusage(RUSAGE_CHILDREN)``
around its wait: it has ended by then, so ``/proc`` no longer has it). Prints figures only.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

from bench_report import row, spread, write_rows

from hil.desk.chain import Bench, hil_command
from hil.desk.netns import netns_available

CONFIG = """
[controller]
law = "proposed"
timing = "{mode}"
rate_hz = {rate}
[can]
interface = "{interface}"
channel = "239.74.163.2"
[mavlink]
url = "udpin:127.0.0.1:14550"
[plant]
mode = "{mode}"
mavlink_url = "udpout:127.0.0.1:14550"
imu_message = "quaternion"
imu_rate_hz = {rate}
feedback_rate_hz = {rate}
[telemetry]
enabled = false
"""


#: The CAN interfaces the benchmarks know how to run in a private namespace.
INTERFACES = ("udp_multicast", "bench")


def chain_config(mode: str, rate: float, interface: str = "udp_multicast") -> str:
    """The bench's configuration: `mode` lockstep or realtime, control and sensor `rate` [Hz],
    CAN `interface` (one of :data:`INTERFACES`, on the group 239.74.163.2)."""
    return CONFIG.format(mode=mode, rate=rate, interface=interface)


RATE_HZ = 200.0  # the configuration's default control rate


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process `pid` so far, all its threads [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def children_cpu_seconds() -> float:
    """User + system CPU time of this process's ended and reaped children so far [s]."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def one_run(cfg: Path, out: Path, duration: float) -> tuple[float, float, float]:
    """(wall seconds of the plant process, daemon CPU seconds, plant CPU seconds) for
    `duration` simulated."""
    with Bench(out, private_netns=True) as bench:
        daemon = bench.start("daemon", hil_command("run", "--config", str(cfg)))
        reaped = children_cpu_seconds()  # the plant is the only child that ends meanwhile
        t0 = time.perf_counter()
        bench.start(
            "plant",
            hil_command(
                "plant", "--config", str(cfg), "--duration", str(duration), "--out", str(out)
            ),
        )
        rc = bench.wait("plant", timeout=duration * 20 + 120)
        wall = time.perf_counter() - t0
        plant_cpu = children_cpu_seconds() - reaped
        cpu = cpu_seconds(daemon.pid)
        if rc != 0:
            raise RuntimeError(
                f"plant ended with {rc}: {bench.processes['plant'].log_text()[-800:]}"
            )
    return wall, cpu, plant_cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--short", type=float, default=4.0, help="simulated seconds")
    parser.add_argument("--long", type=float, default=16.0, help="simulated seconds")
    parser.add_argument("--interface", choices=INTERFACES, default="udp_multicast")
    parser.add_argument("--json", type=Path, help="write the table rows for make bench here")
    args = parser.parse_args()
    bus = f" ({args.interface})"
    if not netns_available():
        print("no private network namespace here: the chain benchmark does not run")
        write_rows(args.json, [row(f"lockstep HIL chain{bus}", "not measured (no netns)", ">= 5x")])
        return
    speeds, cpus, plant_cpus, loads = [], [], [], []
    with tempfile.TemporaryDirectory(prefix="hil-chain-bench-") as tmp:
        cfg = Path(tmp) / "chain.toml"
        cfg.write_text(chain_config("lockstep", RATE_HZ, args.interface))
        for k in range(args.repeats):
            w1, c1, p1 = one_run(cfg, Path(tmp) / f"short{k}", args.short)
            w2, c2, p2 = one_run(cfg, Path(tmp) / f"long{k}", args.long)
            span = args.long - args.short
            speeds.append(span / (w2 - w1))
            cpus.append((c2 - c1) / (span * RATE_HZ) * 1e6)
            plant_cpus.append((p2 - p1) / (span * RATE_HZ) * 1e6)
            loads.append(os.getloadavg()[0])
            print(
                f"  run {k + 1}: {speeds[-1]:.2f}x real time, daemon CPU {cpus[-1]:.0f} us per "
                f"period, plant CPU {plant_cpus[-1]:.0f} us per period | load {loads[-1]:.2f}"
            )
    write_rows(
        args.json,
        [
            row(
                f"lockstep HIL chain{bus}, real-time factor",
                f"{spread(speeds, '{:.2f}')}x",
                ">= 5x",
                min(speeds) >= 5.0,
                spread(loads, "{:.2f}"),
            ),
            row(
                f"daemon CPU per lockstep period (all threads){bus}",
                f"{spread(cpus, '{:.0f}')} us",
                "<= 400 us",
                max(cpus) <= 400.0,
                spread(loads, "{:.2f}"),
            ),
            row(
                f"plant CPU per lockstep period{bus}",
                f"{spread(plant_cpus, '{:.0f}')} us",
                "<= 400 us",
                max(plant_cpus) <= 400.0,
                spread(loads, "{:.2f}"),
            ),
        ],
    )


if __name__ == "__main__":
    main()
