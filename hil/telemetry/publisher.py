"""The telemetry service: the control loop hands it cycles and events, a thread publishes them.

The loop's side (`TelemetryService.on_cycle`, `on_event`, `take_commands`) never blocks and
never touches zenoh: each call is an append to, or a pop from, a bounded `collections.deque`
(atomic under CPython's GIL, no lock). ``on_cycle`` costs about a microsecond. When the queue is
full the oldest entry is dropped; every entry carries the loop's own sequence number, so the
publisher thread counts exactly what it never saw (``drops`` in ``hil.timing`` and
``hil.status``).

The publisher thread wakes every `poll_interval_s` and does all the rest: decimation, statistics,
encoding, publishing, the status and config queryables, and the command channel. It also calls
``status_fn``, so that is only ever called from one thread (keep it cheap: it runs while the
loop may want the GIL).

Congestion: state, timing and status are published with ``CongestionControl.DROP`` (a slow
subscriber loses samples, visible as ``seq`` gaps on its side, and slows nobody);
lifecycle events with ``BLOCK`` and a higher priority (they are rare and must arrive). A blocked
publisher thread only makes the queue drop, never the loop wait.

Lifecycle events are published by a zenoh-ext advanced publisher that keeps the last
`EVENT_HISTORY` of them: a subscriber that comes later (a recorder still dialling when the daemon
starts) and asks for history (zenoh-ext's advanced subscriber, as ``hil record`` does) gets the
events it missed; plain subscribers see ordinary publications.
"""

from __future__ import annotations

import atexit
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Self

import zenoh
import zenoh.ext
from msgspec import UNSET

from drivers.closing import Closing
from hil.telemetry.auth import redact, seal
from hil.telemetry.commands import CommandGate, CommandRequest, PendingCommand, Rejection
from hil.telemetry.keys import Keys
from hil.telemetry.messages import (
    SCHEMA_VERSION,
    CommandReply,
    Config,
    Lifecycle,
    Message,
    State,
    Status,
    Timing,
)
from hil.telemetry.schema import encode
from hil.telemetry.session import open_session
from hil.telemetry.settings import ZenohConfig
from hil.telemetry.snapshot import (
    CycleSnapshot,
    LifecycleEvent,
    lifecycle_message,
    state_message,
)
from hil.telemetry.timing import PeriodStats

_log = logging.getLogger(__name__)

#: Lifecycle events kept for subscribers that come later (zenoh-ext publication cache).
EVENT_HISTORY = 64
#: Most lifecycle events queued (they are rare; a burst beyond this drops the oldest).
_MIN_EVENT_QUEUE = 64
#: Most validated commands waiting for the loop.
_COMMAND_QUEUE = 64
#: Controller-time slack of the state decimation [s].
_DECIMATION_SLACK = 1e-6


def _joint_limits(config: Mapping[str, Any]) -> tuple[float, ...]:
    """Arm joint limits [rad] of the active model, else of the default `SystemParams`."""
    model = config.get("model")
    limits = model.get("arm_joint_limits") if isinstance(model, Mapping) else None
    if isinstance(limits, list | tuple) and len(limits) == 7:
        try:
            return tuple(float(v) for v in limits)
        except (TypeError, ValueError):
            pass
    from description.params import SystemParams

    return tuple(SystemParams().arm_joint_limits)


def _nominal_period(config: Mapping[str, Any]) -> float:
    """1/controller.rate_hz [s], NaN when the configuration does not say."""
    ctrl = config.get("controller")
    rate = ctrl.get("rate_hz") if isinstance(ctrl, Mapping) else None
    if isinstance(rate, int | float) and not isinstance(rate, bool) and rate > 0:
        return 1.0 / float(rate)
    return math.nan


def zcall(fn: Any) -> None:
    """Call a zenoh method the stubs leave untyped (``close``, ``undeclare``, ``drop``)."""
    fn()


def _counters(value: Any) -> dict[str, int]:
    out: dict[str, int] = {}
    if isinstance(value, Mapping):
        for k, v in value.items():
            try:
                out[str(k)] = int(v)
            except (TypeError, ValueError):
                continue
    return out


def _close_at_exit(service: TelemetryService) -> None:
    """Close `service` when the main thread ends, before Python waits for other threads.

    zenoh-python runs threads that are not daemon threads; a process whose main thread ends
    with a session still open waits for them forever (``threading._shutdown``, before any
    `atexit` handler). ``threading._register_atexit`` (what `concurrent.futures` uses) runs
    before that wait; `atexit` is the fallback where it does not exist. Closing twice is a
    no-op.
    """
    register = getattr(threading, "_register_atexit", None)
    try:
        if callable(register):
            register(service.close)
        else:  # pragma: no cover - CPython has had it since 3.9
            atexit.register(service.close)
    except RuntimeError:  # already shutting down
        pass


@dataclass
class _Outstanding:
    """A command handed to the loop and the query waiting for its answer."""

    pending: PendingCommand
    query: zenoh.Query
    deadline: float


class TelemetryService(Closing):
    """Publishes the loop's telemetry over zenoh and serves status, config and commands.

    Parameters
    ----------
    cfg
        The ``[telemetry]`` section. When ``cfg.enabled`` is false, `start` opens nothing and
        the loop-side methods do nothing.
    status_fn
        Returns the daemon's current status: a mapping that may hold ``state``, ``law``,
        ``faults``, ``counters``, ``uptime`` [s] (taken from the latest cycle, or the time
        since `start`, when absent) and any other plain entries (published under ``detail``).
        Called from the publisher thread only; must be quick and thread-safe.
    config
        The active configuration as plain dicts (``hil.config.as_dict(cfg)``); answered by the
        ``config`` queryable with secrets redacted; ``controller.rate_hz`` gives the nominal
        period and ``model.arm_joint_limits`` the command limits.
    poll_interval_s
        How often the publisher thread wakes [s].
    command_timeout_s
        How long a command may wait for the loop's `PendingCommand.reply` [s]; the requester
        is then told ``timeout``.
    command_max_skew_s
        Largest accepted difference between a command's timestamp and this clock [s].
    """

    def __init__(
        self,
        cfg: ZenohConfig,
        status_fn: Callable[[], Mapping[str, Any]],
        config: Mapping[str, Any],
        *,
        poll_interval_s: float = 0.005,
        command_timeout_s: float = 1.0,
        command_max_skew_s: float = 5.0,
    ) -> None:
        if not poll_interval_s > 0 or not command_timeout_s > 0:
            raise ValueError("poll_interval_s and command_timeout_s must be positive")
        self.cfg = cfg
        self.keys = Keys(cfg.platform_id)
        self._status_fn = status_fn
        self._config = redact(config)
        self._nominal_period = _nominal_period(config)
        self._poll = poll_interval_s
        self._command_timeout = command_timeout_s
        self._gate = (
            CommandGate(
                cfg.platform_id,
                cfg.command_secret,
                cfg.command_rate_limit_hz,
                _joint_limits(config),
                max_skew_s=command_max_skew_s,
            )
            if cfg.commands_enabled
            else None
        )
        # ---- shared with the loop (appends and pops only) ----
        self._active = False
        self._cycle_seq = 0
        self._event_seq = 0
        self._cycles: deque[tuple[int, float, CycleSnapshot]] = deque(maxlen=cfg.queue_size)
        self._events: deque[tuple[int, float, LifecycleEvent]] = deque(
            maxlen=max(cfg.queue_size, _MIN_EVENT_QUEUE)
        )
        self._commands: deque[PendingCommand] = deque(maxlen=_COMMAND_QUEUE)
        self._replies: deque[PendingCommand] = deque()
        # ---- shared with zenoh's callback threads (appends only) ----
        self._incoming: deque[tuple[str, zenoh.Query]] = deque(maxlen=1024)
        # ---- the publisher thread's own ----
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, zenoh.Publisher | zenoh.ext.AdvancedPublisher] = {}
        self._queryables: list[zenoh.Queryable[None]] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._started_at = time.monotonic()
        self._published = {"state": 0, "timing": 0, "lifecycle": 0, "status": 0}
        self._last_cycle_seq = 0
        self._last_event_seq = 0
        self._done_cycle_seq = 0  # the last cycle (event) fully handled: published or decimated
        self._done_event_seq = 0
        self._drops = 0
        self._event_drops = 0
        self._latest: CycleSnapshot | None = None
        self._next_state_t: float | None = None
        self._stats = PeriodStats()
        self._timing_mark = (0, 0, 0)  # overruns, deadline misses, drops at the last report
        self._timing_since = 0.0
        self._outstanding: list[_Outstanding] = []
        self._errors = 0

    # ---- the loop's side -------------------------------------------------------------

    def on_cycle(self, snap: CycleSnapshot) -> None:
        """Hand over one cycle (every cycle); never blocks.

        Parameters
        ----------
        snap
            The cycle; the service keeps a reference, so it must not be modified afterwards
            (it is frozen and owns its arrays).
        """
        if self._active:
            self._cycle_seq += 1
            self._cycles.append((self._cycle_seq, time.time(), snap))

    def on_event(self, ev: LifecycleEvent) -> None:
        """Hand over a lifecycle state or fault change; published in full; never blocks."""
        if self._active:
            self._event_seq += 1
            self._events.append((self._event_seq, time.time(), ev))

    def take_commands(self) -> list[PendingCommand]:
        """The validated commands that arrived since the last call (usually none); never blocks.

        The loop must call `PendingCommand.reply` on each, once it has applied or refused it.
        """
        cmds = self._commands
        if not cmds:
            return []
        out: list[PendingCommand] = []
        while cmds:
            try:
                p = cmds.popleft()
            except IndexError:
                break
            if p.claim():
                out.append(p)
        return out

    # ---- lifecycle ---------------------------------------------------------------------

    @property
    def drops(self) -> int:
        """Cycles the queue dropped so far (as counted by the publisher thread)."""
        return self._drops

    @property
    def event_drops(self) -> int:
        """Lifecycle events the queue dropped so far."""
        return self._event_drops

    @property
    def published(self) -> dict[str, int]:
        """Messages published so far, per topic."""
        return dict(self._published)

    @property
    def drained(self) -> bool:
        """Whether the publisher thread has handled every cycle and event handed over so far
        (published, decimated or counted as dropped)."""
        return self._done_cycle_seq == self._cycle_seq and self._done_event_seq == self._event_seq

    def start(self) -> None:
        """Open the zenoh session, declare publishers and queryables, start the thread.

        Raises
        ------
        hil.telemetry.errors.TelemetryError
            The session cannot be opened (e.g. the listen port is taken); one line.
        """
        if not self.cfg.enabled or self._thread is not None:
            return
        session = open_session(self.cfg)
        try:
            self._declare(session)
        except Exception:
            zcall(session.close)
            raise
        self._session = session
        self._started_at = time.monotonic()
        self._timing_since = self._started_at
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="hil-telemetry", daemon=True)
        self._active = True
        self._thread.start()
        _close_at_exit(self)

    def close(self, timeout_s: float = 2.0) -> None:
        """Publish what is still queued (events first), answer pending commands, close zenoh.

        Parameters
        ----------
        timeout_s
            How long to wait for the publisher thread [s].
        """
        self._active = False
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            thread.join(timeout_s)
        session, self._session = self._session, None
        if session is not None:
            for q in self._queryables:
                zcall(q.undeclare)
            for p in self._publishers.values():
                zcall(p.undeclare)
            self._queryables.clear()
            self._publishers.clear()
            zcall(session.close)

    def __enter__(self) -> Self:
        self.start()
        return self

    def _declare(self, session: zenoh.Session) -> None:
        cc, prio = zenoh.CongestionControl, zenoh.Priority
        kinds: tuple[type[Message], ...] = (State, Timing, Status)
        for cls in kinds:
            topic = str(cls.KEY)
            self._publishers[topic] = session.declare_publisher(
                self.keys.key(topic),
                encoding=zenoh.Encoding(cls.zenoh_encoding()),
                congestion_control=cc.DROP,
                priority=prio.DATA,
            )
        self._publishers["lifecycle"] = zenoh.ext.declare_advanced_publisher(
            session,
            self.keys.lifecycle,
            encoding=zenoh.Encoding(Lifecycle.zenoh_encoding()),
            congestion_control=cc.BLOCK,
            priority=prio.INTERACTIVE_HIGH,
            cache=zenoh.ext.CacheConfig(max_samples=EVENT_HISTORY),
            # numbered samples (rather than timestamped ones, which would need timestamping
            # on in the session): a subscriber then tells history from live, and sees gaps
            sample_miss_detection=zenoh.ext.MissDetectionConfig(
                heartbeat=None, sporadic_heartbeat=None
            ),
            publisher_detection=True,  # a subscriber that asks for history finds it later
        )
        served = [("status", self.keys.status), ("config", self.keys.config)]
        if self._gate is not None:
            served.append(("command", self.keys.command))
        for kind, key in served:
            self._queryables.append(session.declare_queryable(key, self._enqueue(kind)))

    def _enqueue(self, kind: str) -> Callable[[zenoh.Query], None]:
        """The queryable callback (a zenoh thread): queue the query for the publisher thread."""
        incoming = self._incoming

        def callback(query: zenoh.Query) -> None:
            incoming.append((kind, query))

        return callback

    # ---- the publisher thread ----------------------------------------------------------

    def _run(self) -> None:
        now = time.monotonic()
        next_timing = now + 1.0 / self.cfg.timing_rate_hz
        next_status = now
        while not self._stop.wait(self._poll):
            now = time.monotonic()
            self._pump(now)
            if now >= next_timing:
                self._guard(self._publish_timing, now)
                next_timing = max(next_timing + 1.0 / self.cfg.timing_rate_hz, now)
            if now >= next_status:
                self._guard(self._publish_status, now)
                next_status = max(next_status + 1.0 / self.cfg.status_rate_hz, now)
        now = time.monotonic()
        self._pump(now)
        self._guard(self._publish_timing, now)
        self._guard(self._publish_status, now)
        for o in self._outstanding:
            reason = (
                "the daemon is shutting down (not applied)"
                if o.pending.claim()
                else "the daemon is shutting down before the loop answered (outcome unknown)"
            )
            try:
                self._reply(o.query, o.pending.nonce, o.pending.op, False, "unavailable", reason)
            except Exception:
                _log.exception("telemetry: answering a command at shutdown failed")
        self._outstanding.clear()

    def _guard(self, fn: Callable[[float], None], now: float) -> None:
        """Run one step; a failure is logged and counted, and the thread goes on."""
        try:
            fn(now)
        except Exception:
            self._errors += 1
            if self._errors <= 10:
                _log.exception("telemetry: %s failed", getattr(fn, "__name__", fn))

    def _pump(self, now: float) -> None:
        self._guard(self._drain_events, now)
        self._guard(self._drain_cycles, now)
        self._guard(self._serve_queries, now)
        self._guard(self._drain_replies, now)
        self._guard(self._expire_commands, now)

    def _put(self, topic: str, msg: Message) -> None:
        """Publish `msg` (built with ``seq = self._published[topic]``) and count it."""
        self._publishers[topic].put(encode(msg))
        self._published[topic] += 1

    def _drain_events(self, now: float) -> None:
        events = self._events
        while events:
            seq, wall, ev = events.popleft()
            self._event_drops += max(0, seq - self._last_event_seq - 1)
            self._last_event_seq = seq
            try:
                pub_seq = self._published["lifecycle"]
                self._put("lifecycle", lifecycle_message(ev, self.keys.platform_id, pub_seq, wall))
            finally:  # handled, even when publishing failed (the guard logs and counts it)
                self._done_event_seq = seq

    def _drain_cycles(self, now: float) -> None:
        cycles = self._cycles
        dt = 1.0 / self.cfg.state_rate_hz
        while cycles:
            seq, wall, snap = cycles.popleft()
            self._drops += max(0, seq - self._last_cycle_seq - 1)
            self._last_cycle_seq = seq
            try:
                self._stats.add(snap.period, snap.compute_time)
                latest, self._latest = self._latest, snap
                nxt = self._next_state_t
                # Controller time going backwards (a restarted plant) restarts the decimation.
                restart = nxt is None or (latest is not None and snap.t < latest.t)
                if restart or snap.t + _DECIMATION_SLACK >= nxt:  # type: ignore[operator]
                    nxt = (snap.t if restart else nxt) + dt  # type: ignore[operator]
                    self._next_state_t = nxt if nxt > snap.t else snap.t + dt
                    pub_seq = self._published["state"]
                    msg = state_message(snap, self.keys.platform_id, pub_seq, wall)
                    self._put("state", msg)
            finally:  # handled, even when publishing failed (the guard logs and counts it)
                self._done_cycle_seq = seq

    def _publish_timing(self, now: float) -> None:
        snap = self._latest
        overruns = snap.overruns if snap else 0
        misses = snap.deadline_misses if snap else 0
        o0, m0, d0 = self._timing_mark
        self._timing_mark = (overruns, misses, self._drops)
        stats = self._stats.take()
        msg = Timing(
            version=SCHEMA_VERSION,
            platform=self.keys.platform_id,
            seq=self._published["timing"],
            wall_time=time.time(),
            t=float(snap.t) if snap else math.nan,
            cycle=int(snap.cycle) if snap else -1,
            interval=now - self._timing_since,
            period_nominal=self._nominal_period,
            cycles=stats.cycles,
            period_min=stats.period_min,
            period_mean=stats.period_mean,
            period_max=stats.period_max,
            period_std=stats.period_std,
            compute_mean=stats.compute_mean,
            compute_max=stats.compute_max,
            overruns=int(overruns),
            overruns_new=int(overruns - o0),
            deadline_misses=int(misses),
            deadline_misses_new=int(misses - m0),
            drops=self._drops,
            drops_new=self._drops - d0,
            event_drops=self._event_drops,
        )
        self._timing_since = now
        self._put("timing", msg)

    def _status(self) -> Status:
        """The ``hil.status`` message now (calls ``status_fn``)."""
        try:
            st = dict(self._status_fn())
        except Exception as exc:
            st = {"status_error": f"{type(exc).__name__}: {exc}"}
        snap = self._latest
        faults = st.pop("faults", snap.faults if snap else ())
        state = str(st.pop("state", snap.state if snap else "unknown"))
        law = str(st.pop("law", snap.law if snap else ""))
        counters = _counters(st.pop("counters", snap.counters if snap else {}))
        uptime = float(st.pop("uptime", time.monotonic() - self._started_at))
        return Status(
            version=SCHEMA_VERSION,
            platform=self.keys.platform_id,
            seq=self._published["status"],
            wall_time=time.time(),
            state=state,
            law=law,
            faults=[str(f) for f in faults] if isinstance(faults, list | tuple) else [],
            counters=counters,
            uptime=uptime,
            t=float(snap.t) if snap else math.nan,
            cycle=int(snap.cycle) if snap else -1,
            drops=self._drops,
            event_drops=self._event_drops,
            published=dict(self._published),
            commands_enabled=self._gate is not None,
            detail={str(k): v for k, v in st.items()} if st else UNSET,
        )

    def _publish_status(self, now: float) -> None:
        self._put("status", self._status())

    def _serve_queries(self, now: float) -> None:
        incoming = self._incoming
        while incoming:
            kind, query = incoming.popleft()
            try:
                if kind == "status":
                    query.reply(
                        self.keys.status,
                        encode(self._status()),
                        encoding=zenoh.Encoding(Status.zenoh_encoding()),
                    )
                elif kind == "config":
                    answer = Config(
                        version=SCHEMA_VERSION,
                        platform=self.keys.platform_id,
                        seq=0,
                        wall_time=time.time(),
                        config=self._config,
                    )
                    query.reply(
                        self.keys.config,
                        encode(answer),
                        encoding=zenoh.Encoding(Config.zenoh_encoding()),
                    )
                else:
                    self._command(query, now)
                    continue  # the command's query is answered later (or already dropped)
            finally:
                if kind != "command":
                    zcall(query.drop)

    def _command(self, query: zenoh.Query, now: float) -> None:
        assert self._gate is not None
        payload = query.payload
        verdict = self._gate.check(payload.to_bytes() if payload is not None else None)
        if isinstance(verdict, Rejection):
            _log.info("telemetry: command refused (%s): %s", verdict.code, verdict.reason)
            self._reply(query, verdict.nonce, verdict.op, False, verdict.code, verdict.reason)
            return
        assert isinstance(verdict, CommandRequest)
        pending = PendingCommand(verdict, self._replies.append, now)
        self._outstanding.append(_Outstanding(pending, query, now + self._command_timeout))
        self._commands.append(pending)

    def _reply(
        self, query: zenoh.Query, nonce: str, op: str, accepted: bool, code: str, reason: str
    ) -> None:
        assert self._gate is not None
        try:
            answer = CommandReply(
                version=SCHEMA_VERSION,
                platform=self.keys.platform_id,
                wall_time=time.time(),
                nonce=nonce,
                op=op,
                accepted=accepted,
                code=code,
                reason=reason,
            )
            query.reply(
                self.keys.command,
                seal(self._gate.secret, answer),
                encoding=zenoh.Encoding(CommandReply.zenoh_encoding()),
            )
        finally:
            zcall(query.drop)

    def _drain_replies(self, now: float) -> None:
        replies = self._replies
        while replies:
            pending = replies.popleft()
            for i, o in enumerate(self._outstanding):
                if o.pending is pending:
                    del self._outstanding[i]
                    accepted, reason = pending.outcome or (False, "")
                    self._reply(
                        o.query,
                        pending.nonce,
                        pending.op,
                        accepted,
                        "accepted" if accepted else "rejected",
                        reason,
                    )
                    break

    def _expire_commands(self, now: float) -> None:
        keep: list[_Outstanding] = []
        for o in self._outstanding:
            if now < o.deadline or o.pending.outcome is not None:
                keep.append(o)
                continue
            if o.pending.claim():
                reason = (
                    f"timeout: the control loop did not take the command within "
                    f"{self._command_timeout:g} s (not applied)"
                )
            else:
                reason = (
                    f"timeout: the control loop took the command but did not answer "
                    f"within {self._command_timeout:g} s (outcome unknown)"
                )
            self._reply(o.query, o.pending.nonce, o.pending.op, False, "timeout", reason)
        self._outstanding = keep
