"""The ``hil.status`` message: the daemon's status, completed from the newest cycle."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

from msgspec import UNSET

from hil.daemon.telemetry.snapshot import CycleSnapshot
from hil.telemetry.messages import SCHEMA_VERSION, Status


def counters_of(value: Any) -> dict[str, int]:
    """The integer entries of `value` (a mapping; anything else gives none)."""
    out: dict[str, int] = {}
    if isinstance(value, Mapping):
        for k, v in value.items():
            try:
                out[str(k)] = int(v)
            except (TypeError, ValueError):
                continue
    return out


def status_message(
    status: dict[str, Any],
    snap: CycleSnapshot | None,
    *,
    platform: str,
    seq: int,
    uptime: float,
    drops: int,
    event_drops: int,
    published: dict[str, int],
    commands_enabled: bool,
) -> Status:
    """The status message from the daemon's `status` (its entries ``faults``, ``state``,
    ``law``, ``counters`` and ``uptime`` are taken out of it; the rest goes to ``detail``),
    where it lacks them from the newest cycle `snap`, and `uptime` [s] since the start."""
    st = status
    faults = st.pop("faults", snap.faults if snap else ())
    state = str(st.pop("state", snap.state if snap else "unknown"))
    law = str(st.pop("law", snap.law if snap else ""))
    counters = counters_of(st.pop("counters", snap.counters if snap else {}))
    uptime = float(st.pop("uptime", uptime))
    return Status(
        version=SCHEMA_VERSION,
        platform=platform,
        seq=seq,
        wall_time=time.time(),
        state=state,
        law=law,
        faults=[str(f) for f in faults] if isinstance(faults, list | tuple) else [],
        counters=counters,
        uptime=uptime,
        t=float(snap.t) if snap else math.nan,
        cycle=int(snap.cycle) if snap else -1,
        drops=drops,
        event_drops=event_drops,
        published=published,
        commands_enabled=commands_enabled,
        detail={str(k): v for k, v in st.items()} if st else UNSET,
    )
