"""A stand-in for ``hil run`` in tests: a fixed-rate loop feeding synthetic cycles to telemetry.

Run as a script (it prints ``READY`` once its zenoh session listens, and writes its own timing
statistics as JSON at exit). The synthetic state is a known function of controller time
(`synthetic`), so a subscriber or a recording can be checked value by value.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from hil.config import Config, ZenohConfig, as_dict
from hil.daemon.telemetry.publisher import TelemetryService
from hil.daemon.telemetry.snapshot import CycleSnapshot, LifecycleEvent

# q_k(t) = A_k sin(W_k t + P_k): platform angles [rad], masses [m], arm joints [rad].
_A = np.array([0.05, 0.04, 0.1, 0.2, 0.1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
_W = np.array([3.1, 3.1, 0.5, 0.3, 0.3, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5])
_P = np.arange(12) * 0.3
FAKE_LIMIT_GAMMA = 1.0  # [rad] the fake loop refuses yaw targets beyond this ("rails")


def synthetic(t: float) -> dict[str, np.ndarray]:
    """The fake plant's state at controller time `t` [s]."""
    ph = _W * t + _P
    q = _A * np.sin(ph)
    qdot = _A * _W * np.cos(ph)
    xc = np.array([0.01 * math.sin(3.1 * t), 0.02 * math.cos(3.1 * t)])
    xc_dot = np.array([0.031 * math.cos(3.1 * t), -0.062 * math.sin(3.1 * t)])
    k = np.arange(10)
    u = 5.0 * np.sin(0.7 * t + k)
    y_ddot_ref = 0.1 * np.cos(0.9 * t + k)
    return {"q": q, "qdot": qdot, "xc": xc, "xc_dot": xc_dot, "u": u, "y_ddot_ref": y_ddot_ref}


def fake_snapshot(t: float, k: int, **changes: Any) -> CycleSnapshot:
    """Cycle `k` at time `t` [s] of a running loop on the fake plant; `changes` replace fields."""
    s = synthetic(t)
    fields: dict[str, Any] = {
        "t": t,
        "cycle": k,
        "state": "running",
        "law": "proposed",
        "q": s["q"],
        "qdot": s["qdot"],
        "xc": s["xc"],
        "xc_dot": s["xc_dot"],
        "y_ddot_ref": s["y_ddot_ref"],
        "u": s["u"],
        "gamma_des": 0.0,
        "qr_des": np.zeros(7),
        "qm_star": np.zeros(2),
        "period": 0.005,
        "compute_time": 1e-4,
        "overruns": 0,
        "deadline_misses": 0,
    }
    fields.update(changes)
    return CycleSnapshot(**fields)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--id", default="platform1")
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--state-rate", type=float, default=20.0)
    ap.add_argument("--timing-rate", type=float, default=2.0)
    ap.add_argument("--status-rate", type=float, default=1.0)
    ap.add_argument("--queue-size", type=int, default=256)
    ap.add_argument("--secret", default="")
    ap.add_argument("--rate-limit", type=float, default=5.0)
    ap.add_argument("--commands", choices=("apply", "ignore", "hold"), default="apply")
    ap.add_argument(
        "--status-delay",
        type=float,
        default=0.0,
        help="status_fn sleeps this long [s] (a stalled publisher thread)",
    )
    ap.add_argument(
        "--fault-every",
        type=float,
        default=0.0,
        help="toggle a fault every this many seconds (lifecycle events)",
    )
    ap.add_argument("--no-telemetry", action="store_true")
    ap.add_argument("--stats", type=Path)
    ap.add_argument(
        "--wait-for", type=Path, help="after READY, start the loop only once this file exists"
    )
    args = ap.parse_args(argv)

    cfg = Config()
    zcfg = ZenohConfig(
        platform_id=args.id,
        listen=(f"tcp/127.0.0.1:{args.port}",),
        state_rate_hz=args.state_rate,
        timing_rate_hz=args.timing_rate,
        status_rate_hz=args.status_rate,
        queue_size=args.queue_size,
        commands_enabled=bool(args.secret),
        command_secret=args.secret,
        command_rate_limit_hz=args.rate_limit,
    )
    active = as_dict(cfg)
    active["controller"]["rate_hz"] = args.rate
    active["telemetry"] = as_dict(zcfg)
    live: dict[str, Any] = {"state": "starting", "faults": (), "cycle": 0}
    started = time.monotonic()

    def status_fn() -> dict[str, Any]:
        if args.status_delay:
            time.sleep(args.status_delay)
        return {
            "state": live["state"],
            "faults": list(live["faults"]),
            "law": "proposed",
            "counters": {"cycles": live["cycle"], "saturations": 0},
            "uptime": time.monotonic() - started,
            "loop": "fake",
        }

    svc = None if args.no_telemetry else TelemetryService(zcfg, status_fn, active)
    if svc is not None:
        svc.start()
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda s, f: stop.update(now=True))
    signal.signal(signal.SIGINT, lambda s, f: stop.update(now=True))
    print("READY", flush=True)
    if args.wait_for is not None:
        give_up = time.monotonic() + 60.0
        while not args.wait_for.exists() and time.monotonic() < give_up and not stop["now"]:
            time.sleep(0.01)

    period = 1.0 / args.rate
    n_max = int(args.duration * args.rate) + 1
    periods = np.zeros(n_max)
    late = np.zeros(n_max)
    call_ns = np.zeros(n_max, dtype=np.int64)
    gamma_des, qr_des = 0.0, np.array(cfg.controller.qr_des, dtype=float)
    overruns = misses = 0
    commands: list[dict[str, Any]] = []
    gc.collect()
    gc.freeze()
    t0 = time.perf_counter()
    prev = math.nan
    k = 0
    state = "running"
    faults: tuple[str, ...] = ()
    if svc is not None:
        svc.on_event(LifecycleEvent(0.0, "running", "starting", (), "fake loop started"))
    live["state"] = state
    next_fault = args.fault_every if args.fault_every > 0 else math.inf
    while k < n_max and not stop["now"]:
        deadline = t0 + k * period
        now = time.perf_counter()
        if deadline > now:
            time.sleep(deadline - now)
        start = time.perf_counter()
        t = k * period
        if start - deadline > period:
            misses += 1
        if t >= next_fault:
            next_fault += args.fault_every
            old = state
            faults = () if faults else ("imu_timeout",)
            state = "fault" if faults else "running"
            live["state"], live["faults"] = state, faults
            if svc is not None:
                svc.on_event(LifecycleEvent(t, state, old, faults, "fake fault toggle"))
        qm_star = np.array([0.01 * float(qr_des.sum()), -0.02 * gamma_des])
        snap = fake_snapshot(
            t,
            k,
            state=state,
            gamma_des=gamma_des,
            qr_des=qr_des.copy(),
            qm_star=qm_star,
            period=start - prev,
            compute_time=time.perf_counter() - start,
            overruns=overruns,
            deadline_misses=misses,
            faults=faults,
            counters={"cycles": k},
        )
        c0 = time.perf_counter_ns()
        pending = []
        if svc is not None:
            svc.on_cycle(snap)
            if args.commands != "ignore":
                pending = svc.take_commands()
        c1 = time.perf_counter_ns()
        for p in pending:
            commands.append({"op": p.op, "qr_des": p.qr_des, "gamma_des": p.gamma_des, "t": t})
            if args.commands == "hold":
                continue
            if p.op == "stop":
                p.reply(True, "stopping")
                stop["now"] = True
            elif p.gamma_des is not None and abs(p.gamma_des) > FAKE_LIMIT_GAMMA:
                p.reply(
                    False,
                    f"balancing mass position would leave the rails at gamma_des "
                    f"{p.gamma_des:g} rad",
                )
            else:
                if p.gamma_des is not None:
                    gamma_des = p.gamma_des
                if p.qr_des is not None:
                    qr_des = np.array(p.qr_des)
                p.reply(True, "targets set")
        if time.perf_counter() - start > period:
            overruns += 1
        periods[k] = start - prev
        late[k] = start - deadline
        call_ns[k] = c1 - c0
        prev = start
        live["cycle"] = k
        k += 1

    if svc is not None:
        svc.on_event(LifecycleEvent(k * period, "stopping", state, faults, "fake loop stopped"))
        svc.close()
    if args.stats is not None:
        per = periods[1:k]
        stats = {
            "cycles": k,
            "period_mean": float(per.mean()) if per.size else math.nan,
            "period_p99_dev": float(np.percentile(np.abs(per - period), 99)) if per.size else 0,
            "late_p50": float(np.percentile(late[:k], 50)),
            "late_p90": float(np.percentile(late[:k], 90)),
            "late_p95": float(np.percentile(late[:k], 95)),
            "late_p99": float(np.percentile(late[:k], 99)),
            "late_over_1ms": float(np.mean(late[:k] > 1e-3)),
            "late_max": float(late[:k].max()),
            "call_ns_p50": float(np.percentile(call_ns[:k], 50)),
            "call_ns_p99": float(np.percentile(call_ns[:k], 99)),
            "call_ns_max": int(call_ns[:k].max()),
            "overruns": overruns,
            "deadline_misses": misses,
            "drops": svc.drops if svc else 0,
            "event_drops": svc.event_drops if svc else 0,
            "published": svc.published if svc else {},
            "commands": commands,
            "final_gamma_des": gamma_des,
            "final_qr_des": qr_des.tolist(),
        }
        args.stats.write_text(json.dumps(stats), encoding="utf-8")
    print("DONE", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
