"""The loop's timing does not depend on who listens: no subscriber, a slow one, a stalled publisher.

The fake loop (200 Hz, publishing every cycle) measures its own ``on_cycle`` + ``take_commands``
call cost and how late each cycle starts. The bounds are about the loop's own behaviour and
hold on a 2-core machine whose virtual CPUs pause now and then for tens of milliseconds (seen
here with no telemetry at all), so they compare medians and shares rather than maxima:

- the telemetry calls cost under 50 us at the median and 500 us at the 99th percentile (a call
  that waited for a subscriber or the publisher thread would cost the 20 ms or 300 ms they
  sleep);
- the median lateness of a cycle grows by at most 0.5 ms over the run without subscriber, and
  the share of cycles more than 1 ms late by at most 15 percentage points;
- the mean period stays within 2 % of 5 ms;
- every cycle is accounted for: published + dropped (and counted) = cycles.

Pure speed figures are in ``benchmarks/telemetry_loop.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from telemetry_helpers import FAKE_LOOP, Procs, finish, read_json, stop, wait_line

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]
RUN_S = "4"


def _run(
    procs: Procs,
    port: int,
    tmp: Path,
    name: str,
    loop_args: list[str],
    probe_args: list[str] | None,
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """One measured run of the fake loop; with a probe process connected first if asked."""
    stats, go = tmp / f"{name}.json", tmp / f"{name}.go"
    loop = procs.start(
        [
            str(FAKE_LOOP),
            "--port",
            str(port),
            "--duration",
            RUN_S,
            "--stats",
            str(stats),
            "--state-rate",
            "200",
            "--wait-for",
            str(go),
            *loop_args,
        ]
    )
    wait_line(loop, "READY", 20.0)
    probe = None
    if probe_args is not None:
        # READY: connected to the loop, so it hears the measured run from its first cycle
        probe = procs.probe(port, tmp / f"{name}-probe.json", "--duration", "60", *probe_args)
    go.touch()
    rc, _, err = finish(loop, timeout=60)
    assert rc == 0, err
    seen = None
    if probe is not None:
        rc, _, err = stop(probe, timeout=60)
        assert rc == 0, err
        seen = read_json(tmp / f"{name}-probe.json")
    return read_json(stats), seen


def _check_loop(name: str, s: dict[str, Any], base: dict[str, Any] | None) -> None:
    """The run's own bounds, and (against `base`, the run without subscriber) its lateness."""
    print(
        f"{name:8s} late p50 {s['late_p50'] * 1e3:.3f} ms, >1ms {s['late_over_1ms']:.3f}, "
        f"call p50 {s['call_ns_p50'] / 1e3:.1f} us p99 {s['call_ns_p99'] / 1e3:.1f} us, "
        f"drops {s['drops']}, published {s['published']}"
    )
    assert s["call_ns_p50"] < 50e3, (name, s)
    assert s["call_ns_p99"] < 500e3, (name, s)
    if base is not None:
        assert s["late_p50"] <= base["late_p50"] + 0.5e-3, (name, s, base)
        assert s["late_over_1ms"] <= base["late_over_1ms"] + 0.15, (name, s, base)
    assert s["period_mean"] == pytest.approx(0.005, rel=0.02), (name, s)
    assert s["published"]["state"] + s["drops"] == s["cycles"], (name, s)


def test_loop_timing_with_no_slow_and_stalled_listeners(
    procs: Procs, port: int, tmp_path: Path
) -> None:
    absent, _ = _run(procs, port, tmp_path, "absent", [], None)
    assert absent["cycles"] == 801 and absent["drops"] == 0
    _check_loop("absent", absent, None)

    # (b) a subscriber that sleeps 20 ms in its callback: it can take 50 of the 200 samples/s
    slow, seen = _run(procs, port, tmp_path, "slow", ["--fault-every", "1.0"], ["--sleep", "0.02"])
    _check_loop("slow", slow, absent)
    assert seen is not None and seen["invalid"] == []
    got = seen["counts"]["state"]
    assert got < 0.6 * slow["published"]["state"], (got, slow["published"])
    seqs = [m["seq"] for m in seen["state"]]
    assert seqs == sorted(seqs)  # late (queued or dropped by zenoh), never out of order

    # (c) a publisher thread that stalls 0.3 s at every status (2 Hz) with a 16-entry queue
    stalled, seen = _run(
        procs,
        port,
        tmp_path,
        "stalled",
        ["--status-delay", "0.3", "--status-rate", "2", "--queue-size", "16"],
        [],
    )
    _check_loop("stalled", stalled, absent)
    assert stalled["drops"] > 200, stalled  # >= 3 stalls of 60 cycles minus the 16 kept
    assert seen is not None
    reported = [m["drops"] for m in seen["timing"]]
    assert reported == sorted(reported) and reported[-1] > 0, reported
    assert reported[-1] <= stalled["drops"]
    assert any(m["drops"] > 0 for m in seen["status"])
