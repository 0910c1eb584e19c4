"""Target changes in flight, in real time: `hil command set-targets` against the running daemon.

Run: ``.venv/bin/python benchmarks/target_moves.py [--out DIR] [--gap 35]`` (about 2.5 minutes).

The settling targets' row "real time, demo plant, set-targets" (docs/control.md). Inside a
private network namespace (`hil.desk.netns`: CAN on python-can's udp_multicast, MAVLink and
zenoh on its loopback; no packet leaves it) `hil plant` plays the demo's plant and IMU
(`hil.desk.demo`) in real time and `hil run` flies the default law with signed operator
commands on. `--gap` seconds apart, three signed `hil command set-targets` go to the daemon over
zenoh: the arm to q_r = [0.3, 1.2, 0, 0.5, 0, 0, 0], back to the paper's pose, then yaw to
0.5 rad. From the plant's own log (its truth), per move, from the first sample where the moved
output leaves its old target: the overshoot of each moved output beyond its new target, when it
is within 5 mrad for good, how far each output that was not moved is pushed off (the
cross-disturbance), the largest CoM swing, and when the platform is settled again by the
settled definition (`hil.desk.analysis.settled_mask`) within the move's window, against the
move's targets. Prints one line per move; with ``--out DIR`` the logs stay in DIR beside the
table, ``DIR/target-moves.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from description.state_log import RunTargets, StateLog, read_state_log
from hil.desk.analysis import level_tilt, settled_mask, settling_time_of
from hil.desk.chain import Bench, hil_command
from hil.desk.demo import DEMO_IMU, DEMO_PLANT
from hil.desk.netns import netns_available

SECRET = "target moves benchmark"
ENDPOINT = "tcp/127.0.0.1:7447"
PAPER_QR = np.array([np.pi / 4, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0])
MOVED_QR = np.array([0.3, 1.2, 0.0, 0.5, 0.0, 0.0, 0.0])
#: (yaw target [rad], arm target (7,) [rad]) after each command, in order.
MOVES = ((0.0, MOVED_QR), (0.0, PAPER_QR), (0.5, PAPER_QR))
WITHIN = 5e-3  # [rad] "within 5 mrad"

CONFIG = """
[controller]
law = "robust"
timing = "realtime"
[can]
interface = "udp_multicast"
channel = "239.74.163.2"
[mavlink]
url = "udpin:127.0.0.1:14550"
[plant]
mode = "realtime"
mavlink_url = "udpout:127.0.0.1:14550"
imu_message = "quaternion"
{imu}
[telemetry]
enabled = true
listen = ["{endpoint}"]
commands_enabled = true
command_secret = "{secret}"
[model.plant]
{plant}
"""


def _toml(values: dict[str, object]) -> str:
    return "".join(f"{k} = {json.dumps(v)}\n" for k, v in values.items())


def _command_args(gamma: float, qr: np.ndarray, before: tuple[float, np.ndarray]) -> list[str]:
    args = []
    if not np.allclose(qr, before[1]):
        args += ["--qr-des", ",".join(f"{v:.12f}" for v in qr)]
    if gamma != before[0]:
        args += ["--gamma-des", f"{gamma:.12f}"]
    return args


def fly(out: Path, gap: float) -> tuple[StateLog, list[float]]:
    """Run the chain with the three commands `gap` seconds apart; the plant's log and the wall
    times [s, from the plant's start] at which each command was accepted."""
    cfg = out / "target_moves.toml"
    cfg.write_text(
        CONFIG.format(
            imu=_toml(dict(DEMO_IMU)),
            plant=_toml(dict(DEMO_PLANT)),
            endpoint=ENDPOINT,
            secret=SECRET,
        )
    )
    secret = out / "secret"
    secret.write_text(SECRET + "\n")
    duration = gap * (len(MOVES) + 1)
    sent = []
    with Bench(out, private_netns=True) as bench:
        bench.start_chain(cfg, duration, out)
        t0 = time.monotonic()
        before: tuple[float, np.ndarray] = (0.0, PAPER_QR)
        for k, (gamma, qr) in enumerate(MOVES):
            # a benchmark paced by the wall clock: the plant runs in real time
            while time.monotonic() - t0 < gap * (k + 1):
                time.sleep(0.05)
            args = _command_args(gamma, qr, before)
            bench.start(
                f"command{k}",
                hil_command(
                    "command",
                    "set-targets",
                    *args,
                    "--secret-file",
                    str(secret),
                    "--connect",
                    ENDPOINT,
                ),
            )
            if bench.wait(f"command{k}", timeout=30) != 0:
                raise RuntimeError(f"set-targets {args} was refused: see {out}/command{k}.log")
            sent.append(time.monotonic() - t0)
            before = (gamma, qr)
        rc = bench.wait("plant", timeout=duration + 60)
        if rc != 0:
            raise RuntimeError(f"the plant ended with {rc}: see {out}/plant.log")
    return read_state_log(out / "plant_log.csv"), sent


def judge_moves(log: StateLog, gap: float) -> list[dict[str, float | None]]:
    """Per move: overshoot [rad], within 5 mrad [s after the move's start], cross-disturbance
    [rad], CoM swing [m], settled again [s after the move's start] (None: not in its window)."""
    t = log.t
    y = np.column_stack([log["gamma"]] + [log[f"q{i}"] for i in range(1, 8)])
    start_of = [np.concatenate([[0.0], PAPER_QR])]
    start_of += [np.concatenate([[g], qr]) for g, qr in MOVES]
    results = []
    starts = []
    for k in range(len(MOVES)):
        old, new = start_of[k], start_of[k + 1]
        moved = np.abs(new - old) > 1e-9
        j = int(np.flatnonzero(moved)[0])
        after = t >= gap * (k + 1) - 2.0  # the command goes out at about gap * (k + 1)
        left = np.flatnonzero(after & (np.abs(y[:, j] - old[j]) > 2e-3))
        starts.append(float(t[left[0]]))
    for k in range(len(MOVES)):
        old, new = start_of[k], start_of[k + 1]
        moved = np.abs(new - old) > 1e-9
        ts = starts[k]
        te = starts[k + 1] if k + 1 < len(starts) else float(t[-1])
        sel = (t >= ts) & (t < te)
        tt, err = t[sel] - ts, y[sel] - new
        over, within = 0.0, 0.0
        for i in np.flatnonzero(moved):
            over = max(over, float(np.max(np.sign(new[i] - old[i]) * err[:, i])))
            bad = np.flatnonzero(np.abs(err[:, i]) > WITHIN)
            if bad.size:
                within = max(within, float(tt[min(bad[-1] + 1, tt.size - 1)]))
        cross = float(np.abs(err[:, ~moved]).max())
        swing = float(np.hypot(log["xc"], log["yc"])[sel].max())
        window = StateLog({name: column[sel] for name, column in log.columns.items()})
        targets = RunTargets(gamma_des=float(new[0]), qr_des=new[1:], qm_star=np.zeros(2))
        ok = settled_mask(window, targets, level_tilt(DEMO_IMU["imu_bias_rad"], float(new[0])))
        settled = settling_time_of(window.t, ok)
        results.append(
            {
                "start": ts,
                "overshoot": over,
                "within": within,
                "cross": cross,
                "swing": swing,
                "settled": None if settled is None else settled - ts,
                "window": te - ts,
            }
        )
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--gap", type=float, default=35.0, help="seconds between the commands")
    ap.add_argument("--out", type=Path, default=None, help="folder for the logs (a temporary one)")
    args = ap.parse_args(argv)
    if args.gap < 20.0:
        print(
            "target_moves: --gap must be at least 20 s (the settled window is 10 s)",
            file=sys.stderr,
        )
        return 2
    if not netns_available():
        print("target_moves: needs a private network namespace (root, unshare)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        print(f"target_moves: {args.gap * (len(MOVES) + 1):.0f} s in real time ...", flush=True)
        log, _ = fly(out, args.gap)
        names = ("arm to q_r = [0.3, 1.2, 0, 0.5, 0, 0, 0]", "arm back", "yaw to 0.5 rad")
        rows = [
            "| move | within 5 mrad | overshoot | cross-disturbance | CoM swing | settled again |",
            "|---|---|---|---|---|---|",
        ]
        for name, r in zip(names, judge_moves(log, args.gap), strict=True):
            settled = "not" if r["settled"] is None else f"{r['settled']:.1f} s after"
            print(
                f"{name} (from t = {r['start']:.2f} s): within 5 mrad {r['within']:.1f} s after, "
                f"overshoot {1e3 * r['overshoot']:.1f} mrad, cross-disturbance "
                f"{1e3 * r['cross']:.1f} mrad, CoM swing {1e3 * r['swing']:.1f} mm, "
                f"settled again {settled} (window {r['window']:.1f} s)"
            )
            rows.append(
                f"| {name} | {r['within']:.1f} s | {1e3 * r['overshoot']:.1f} mrad | "
                f"{1e3 * r['cross']:.1f} mrad | {1e3 * r['swing']:.1f} mm | {settled} |"
            )
        if args.out is not None:
            (out / "target-moves.md").write_text("\n".join(rows) + "\n")
            print(f"wrote {out / 'target-moves.md'} and the run's logs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
