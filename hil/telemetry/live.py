"""The live terminal view of ``hil telemetry``: what the latest messages say, as text."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any, TypeVar

from hil.telemetry.messages import (
    LIFECYCLE,
    STATE,
    STATUS,
    TIMING,
    Lifecycle,
    Message,
    State,
    Status,
    Timing,
)

M = TypeVar("M", bound=Message)


def _num(v: Any, fmt: str = "+.5f") -> str:
    if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
        return format(v, fmt)
    return "-"


def _vec(values: Sequence[Any], fmt: str = "+.4f") -> str:
    return " ".join(_num(v, fmt) for v in values)


def _ms(v: Any) -> str:
    return _num(v * 1e3 if isinstance(v, int | float) else v, ".3f")


def event_line(ev: Lifecycle) -> str:
    """One line for a ``hil.lifecycle`` payload (a transition, a command or new targets)."""
    if ev.kind in ("command", "targets"):
        outcome = "accepted" if ev.accepted else "refused"
        return f"t={ev.t:.3f} s  {ev.kind} {ev.op or '-'}: {outcome}  ({ev.reason})"
    faults = ", ".join(ev.faults) or "none"
    return f"t={ev.t:.3f} s  {ev.previous} -> {ev.state}  faults: {faults}  ({ev.reason})"


class LiveView:
    """Keeps the latest message of each topic and renders them.

    Parameters
    ----------
    platform_id
        The platform watched.
    source
        Where from (the endpoints), for the title.
    """

    def __init__(self, platform_id: str, source: str) -> None:
        self.platform_id = platform_id
        self.source = source
        self.latest: dict[str, Message] = {}
        self.received: dict[str, int] = {STATE: 0, TIMING: 0, LIFECYCLE: 0, STATUS: 0}
        self.events: deque[Lifecycle] = deque(maxlen=5)
        self.last_receive = math.nan
        self.gaps = 0
        self._last_seq: dict[str, int] = {}

    def update(self, msg: Message, now: float) -> None:
        """Take one validated payload received at monotonic time `now` [s]."""
        name = msg.schema
        seq = getattr(msg, "seq", None)
        if isinstance(seq, int):
            last = self._last_seq.get(name)
            if last is not None and seq > last + 1:
                self.gaps += seq - last - 1
            self._last_seq[name] = seq
        self.latest[name] = msg
        self.received[name] = self.received.get(name, 0) + 1
        self.last_receive = now
        if isinstance(msg, Lifecycle):
            self.events.append(msg)

    def _get(self, cls: type[M]) -> M | None:
        """The latest message of type `cls`, if any."""
        msg = self.latest.get(cls.schema_name())
        return msg if isinstance(msg, cls) else None

    @property
    def any(self) -> bool:
        """Whether anything was received."""
        return any(self.received.values())

    def summary(self) -> str:
        """One line: state, faults, time, tilt, x_c, timing."""
        parts = [f"{self.platform_id}:"]
        st = self._get(State)
        status = self._get(Status)
        head = st or status
        if head is not None:
            faults = ", ".join(head.faults) or "none"
            parts.append(f"{head.state} law={head.law or '-'} faults={faults}")
        if st is not None:
            parts.append(
                f"t={st.t:.3f}s cycle={st.cycle} phi=[{_vec(st.phi)}] rad xc=[{_vec(st.xc)}] m"
            )
        tm = self._get(Timing)
        if tm is not None:
            parts.append(
                f"period={_ms(tm.period_mean)}ms(max {_ms(tm.period_max)}) "
                f"overruns={tm.overruns} misses={tm.deadline_misses} drops={tm.drops}"
            )
        return " ".join(parts)

    def render(self, now: float, stale_after_s: float = 2.0) -> list[str]:
        """The full view, one string per line, at monotonic time `now` [s]."""
        age = now - self.last_receive
        fresh = (
            "no data yet"
            if math.isnan(age)
            else (f"last message {age:.1f} s ago" + ("  (STALE)" if age > stale_after_s else ""))
        )
        lines = [f"hil telemetry: {self.platform_id} via {self.source}   {fresh}", ""]
        st = self._get(State)
        status = self._get(Status)
        head = st or status
        if head is not None:
            faults = ", ".join(head.faults) or "none"
            lines.append(f"state   {head.state:<20} law {head.law or '-':<10} faults: {faults}")
        if st is not None:
            q, qd, u = st.q, st.qdot, st.u
            lines += [
                f"time    t {st.t:.3f} s   cycle {st.cycle}",
                f"q_p     alpha {_num(q[0])}  beta {_num(q[1])}  gamma {_num(q[2])} rad"
                f"   (gamma_des {_num(st.gamma_des)})",
                f"q_p dot {_vec(qd[0:3])} rad/s",
                f"q_m     {_vec(q[3:5])} m   q_m* {_vec(st.qm_star)} m   rates {_vec(qd[3:5])} m/s",
                f"q_r     {_vec(q[5:12], '+.3f')} rad",
                f"q_r des {_vec(st.qr_des, '+.3f')} rad",
                f"x_c     {_vec(st.xc, '+.2e')} m   x_c dot {_vec(st.xc_dot, '+.2e')} m/s",
                f"u       yaw {_num(u[0], '+.2f')} N m   masses "
                f"{_vec(u[1:3], '+.2f')} N   arm {_vec(u[3:10], '+.2f')} N m",
            ]
        tm = self._get(Timing)
        if tm is not None:
            lines += [
                f"timing  period min/mean/max {_ms(tm.period_min)}/{_ms(tm.period_mean)}/"
                f"{_ms(tm.period_max)} ms (nominal {_ms(tm.period_nominal)})  "
                f"compute mean/max {_ms(tm.compute_mean)}/{_ms(tm.compute_max)} ms",
                f"        overruns {tm.overruns}  deadline misses {tm.deadline_misses}  "
                f"telemetry drops {tm.drops} (events {tm.event_drops})",
            ]
        if status is not None:
            counters = ", ".join(f"{k}={v}" for k, v in sorted(status.counters.items()))
            lines.append(
                f"status  uptime {status.uptime:.0f} s  commands "
                f"{'on' if status.commands_enabled else 'off'}  "
                f"counters: {counters or '-'}"
            )
        lines.append(
            f"stream  {self.received[STATE]} state, {self.received[TIMING]} timing, "
            f"{self.received[STATUS]} status, {self.received[LIFECYCLE]} lifecycle "
            f"messages; {self.gaps} lost on the way"
        )
        if self.events:
            lines.append("events")
            lines += [f"  {event_line(ev)}" for ev in self.events]
        return lines
