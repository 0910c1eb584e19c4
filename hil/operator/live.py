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

#: A stream whose newest state is older than this is stale (the daemon stopped or the link
#: broke) [s].
STALE_AFTER_S = 2.0
#: The status counters shown by default (when the daemon has them); all on request.
KEY_COUNTERS = (
    "fault_episodes",
    "hold_episodes",
    "saturations",
    "rail_guard_steps",
    "deadline_misses",
    "commands_sent",
    "robust_swing_steps",
    "robust_arm_swing_steps",
)


def _num(v: Any, fmt: str = "+.5f") -> str:
    if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
        return format(v, fmt)
    return "-"


def _vec(values: Sequence[Any], fmt: str = "+.4f") -> str:
    return " ".join(_num(v, fmt) for v in values)


def _ms(v: Any) -> str:
    return _num(v * 1e3 if isinstance(v, int | float) else v, ".3f")


def _phase(phase: object, progress: object, time_left: object) -> str:
    """``moving 42% 7.1 s left``, ``arrived``, ``settled``, or ``-`` when unknown."""
    if not isinstance(phase, str) or not phase:
        return "-"
    if phase != "moving" or not isinstance(progress, float) or not math.isfinite(progress):
        return phase
    return f"moving {100 * progress:.0f}% {_num(time_left, '.1f')} s left"


def _safe(flag: object) -> str:
    """yes, no, or ``-`` when unknown."""
    return {True: "yes", False: "no"}[flag] if isinstance(flag, bool) else "-"


def _estimates(st: State) -> list[str]:
    """The law's estimates beside the model's figures (none for a law without them)."""
    if not isinstance(st.law_balancing_point, list):
        return []
    b = st.law_balance_offset if isinstance(st.law_balance_offset, list) else [math.nan] * 2
    amp = st.law_swing_amplitude if isinstance(st.law_swing_amplitude, float) else math.nan
    on = {True: "on", False: "off"}
    damping = on.get(st.law_damping, "-") if isinstance(st.law_damping, bool) else "-"
    swing = on.get(st.law_swing_mode, "-") if isinstance(st.law_swing_mode, bool) else "-"
    arm = on.get(st.law_arm_swing, "-") if isinstance(st.law_arm_swing, bool) else "-"
    if st.law_arm_swing_allowed is False:
        arm = "forbidden"
    carried = st.law_carried_mass if isinstance(st.law_carried_mass, float) else math.nan
    return [
        f"law     balancing point {_vec(st.law_balancing_point)} m (model q_m* "
        f"{_vec(st.qm_star)} m)   balance offset b {_vec(b)} m",
        f"        CoM swing {_num(amp * 1e3, '.2f')} mm   coupling term {damping}   "
        f"swing mode {swing}   arm swing {arm}   carried {_num(carried, '.2f')} kg",
    ]


def _identified(st: State) -> list[str]:
    """The identifier's estimates with their 1-sigma beside the model's (none without them)."""
    if not isinstance(st.ident_wire_length, float):
        return []
    sig = st.ident_wire_length_sigma
    share = st.ident_mass_share if isinstance(st.ident_mass_share, list) else [math.nan] * 2
    s_sig = st.ident_mass_share_sigma
    s_sig = s_sig if isinstance(s_sig, list) else [math.nan] * 2
    model_share = st.model_mass_share if isinstance(st.model_mass_share, list) else [math.nan] * 2
    c = st.ident_offset if isinstance(st.ident_offset, list) else [math.nan] * 2
    return [
        f"ident   wire {_num(st.ident_wire_length, '.3f')} +- {_num(sig, '.3f')} m (model "
        f"{_num(st.model_wire_length, '.3f')} m)   mass share "
        + " ".join(
            f"{_num(v, '.4f')} +- {_num(e, '.4f')}" for v, e in zip(share, s_sig, strict=True)
        )
        + f" (model {_vec(model_share, '.4f')})",
        f"        CoM offset {_vec([v * 1e3 for v in c], '+.2f')} mm   samples "
        f"{_num(st.ident_samples, 'd')}",
    ]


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
    all_counters
        Show every status counter (else `KEY_COUNTERS`).
    """

    def __init__(self, platform_id: str, source: str, all_counters: bool = False) -> None:
        self.platform_id = platform_id
        self.source = source
        self.all_counters = all_counters
        self.last_state = math.nan  # monotonic time of the newest state [s]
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
        if isinstance(msg, State):
            self.last_state = now

    def stale(self, now: float, after_s: float = STALE_AFTER_S) -> str:
        """``"STALE: no state for 3.2 s"`` when the newest state is older than `after_s`
        [s] at monotonic time `now` [s] (or none came for that long), else empty."""
        since = self.last_state if not math.isnan(self.last_state) else self.last_receive
        age = now - since
        if math.isnan(age) or age <= after_s:
            return ""
        what = "state" if not math.isnan(self.last_state) else "state yet; last message"
        return f"STALE: no {what} for {age:.1f} s"

    def _get(self, cls: type[M]) -> M | None:
        """The latest message of type `cls`, if any."""
        msg = self.latest.get(cls.schema_name())
        return msg if isinstance(msg, cls) else None

    @property
    def any(self) -> bool:
        """Whether anything was received."""
        return any(self.received.values())

    def summary(self, now: float | None = None) -> str:
        """One line: state, faults, time, tilt, x_c, the targets and their motion phases,
        timing; it begins with the stale mark (`stale`) when `now` (monotonic [s]) is given
        and the stream stopped."""
        parts = [f"{self.platform_id}:"]
        mark = self.stale(now) if now is not None else ""
        if mark:
            parts.append(f"{mark};")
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
            parts.append(
                f"gamma_des={_num(st.gamma_des, '+.4f')} qr_des=[{_vec(st.qr_des, '+.3f')}] rad "
                f"yaw={_phase(st.yaw_phase, st.yaw_progress, st.yaw_time_left)} "
                f"arm={_phase(st.arm_phase, st.arm_progress, st.arm_time_left)} "
                f"safe={_safe(st.safe_to_manipulate)}"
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
        mark = self.stale(now, stale_after_s)
        fresh = (
            "no data yet"
            if math.isnan(age)
            else (f"last message {age:.1f} s ago" + (f"  ({mark})" if mark else ""))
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
                f"moves   yaw {_phase(st.yaw_phase, st.yaw_progress, st.yaw_time_left)}   arm "
                f"{_phase(st.arm_phase, st.arm_progress, st.arm_time_left)}   safe to "
                f"manipulate: {_safe(st.safe_to_manipulate)}",
            ]
            lines += _estimates(st) + _identified(st)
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
            shown = (
                sorted(status.counters.items())
                if self.all_counters
                else [(k, status.counters[k]) for k in KEY_COUNTERS if k in status.counters]
            )
            counters = ", ".join(f"{k}={v}" for k, v in shown)
            more = len(status.counters) - len(shown)
            lines.append(
                f"status  uptime {status.uptime:.0f} s  commands "
                f"{'on' if status.commands_enabled else 'off'}  "
                f"counters: {counters or '-'}" + (f"  (+{more}: --counters)" if more else "")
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
