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
`hil.daemon.telemetry.endpoints.EVENT_HISTORY` of them: a subscriber that comes later (a recorder
still dialling when the daemon starts) and asks for history (zenoh-ext's advanced subscriber,
as ``hil record`` does) gets the events it missed; plain subscribers see ordinary
publications.
"""

from __future__ import annotations

import atexit
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any, Self

import zenoh
import zenoh.ext

from drivers.closing import Closing
from hil.daemon.telemetry.command_channel import command_channel
from hil.daemon.telemetry.command_gate import PendingCommand
from hil.daemon.telemetry.decimation import StateDecimation
from hil.daemon.telemetry.endpoints import Endpoints
from hil.daemon.telemetry.snapshot import (
    CycleSnapshot,
    LifecycleEvent,
    lifecycle_message,
    state_message,
)
from hil.daemon.telemetry.status_report import status_message
from hil.daemon.telemetry.timing_report import TimingReport
from hil.telemetry.auth import redact
from hil.telemetry.keys import Keys
from hil.telemetry.messages import (
    SCHEMA_VERSION,
    Config,
    Message,
    Status,
)
from hil.telemetry.schema import encode
from hil.telemetry.session import zcall
from hil.telemetry.settings import ZenohConfig

_log = logging.getLogger("hil.telemetry.publisher")  # the logger's name is output: kept stable

#: Most lifecycle events queued (they are rare; a burst beyond this drops the oldest).
_MIN_EVENT_QUEUE = 64


def _nominal_period(config: Mapping[str, Any]) -> float:
    """1/controller.rate_hz [s], NaN when the configuration does not say."""
    ctrl = config.get("controller")
    rate = ctrl.get("rate_hz") if isinstance(ctrl, Mapping) else None
    if isinstance(rate, int | float) and not isinstance(rate, bool) and rate > 0:
        return 1.0 / float(rate)
    return math.nan


def _reply(query: zenoh.Query, key: str, msg: Status | Config) -> None:
    """Answer `query` on `key` with `msg`, encoded as its type says."""
    query.reply(key, encode(msg), encoding=zenoh.Encoding(type(msg).zenoh_encoding()))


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
        self._timing = TimingReport(_nominal_period(config))
        self._decimation = StateDecimation(cfg.state_rate_hz)
        self._poll = poll_interval_s
        self._channel = (
            command_channel(cfg, self.keys, config, command_timeout_s, command_max_skew_s)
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
        # ---- shared with zenoh's callback threads (appends only) ----
        self._incoming: deque[tuple[str, zenoh.Query]] = deque(maxlen=1024)
        # ---- the publisher thread's own ----
        self._endpoints: Endpoints | None = None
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
        return [] if self._channel is None else self._channel.take()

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
        served = ("status", "config", "command") if self._channel else ("status", "config")
        self._endpoints = Endpoints(self.cfg, self.keys, served, self._incoming)
        self._started_at = time.monotonic()
        self._timing.start(self._started_at)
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
        endpoints, self._endpoints = self._endpoints, None
        if endpoints is not None:
            endpoints.close()

    def __enter__(self) -> Self:
        self.start()
        return self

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
        if self._channel is not None:
            self._channel.shutdown()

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
        if self._channel is not None:
            self._guard(self._channel.drain_replies, now)
            self._guard(self._channel.expire, now)

    def _put(self, topic: str, msg: Message) -> None:
        """Publish `msg` (built with ``seq = self._published[topic]``) and count it."""
        endpoints = self._endpoints
        assert endpoints is not None, "telemetry is closed"
        endpoints.put(topic, encode(msg))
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
        while cycles:
            seq, wall, snap = cycles.popleft()
            self._drops += max(0, seq - self._last_cycle_seq - 1)
            self._last_cycle_seq = seq
            try:
                self._timing.add(snap)
                latest, self._latest = self._latest, snap
                if self._decimation.due(snap.t, None if latest is None else latest.t):
                    pub_seq = self._published["state"]
                    msg = state_message(snap, self.keys.platform_id, pub_seq, wall)
                    self._put("state", msg)
            finally:  # handled, even when publishing failed (the guard logs and counts it)
                self._done_cycle_seq = seq

    def _publish_timing(self, now: float) -> None:
        msg = self._timing.message(
            now,
            self._latest,
            self.keys.platform_id,
            self._published["timing"],
            self._drops,
            self._event_drops,
        )
        self._put("timing", msg)

    def _status(self) -> Status:
        """The ``hil.status`` message now (calls ``status_fn``)."""
        try:
            st = dict(self._status_fn())
        except Exception as exc:
            st = {"status_error": f"{type(exc).__name__}: {exc}"}
        return status_message(
            st,
            self._latest,
            platform=self.keys.platform_id,
            seq=self._published["status"],
            uptime=time.monotonic() - self._started_at,
            drops=self._drops,
            event_drops=self._event_drops,
            published=dict(self._published),
            commands_enabled=self._channel is not None,
        )

    def _publish_status(self, now: float) -> None:
        self._put("status", self._status())

    def _serve_queries(self, now: float) -> None:
        incoming = self._incoming
        while incoming:
            kind, query = incoming.popleft()
            try:
                if kind == "status":
                    _reply(query, self.keys.status, self._status())
                elif kind == "config":
                    answer = Config(
                        version=SCHEMA_VERSION,
                        platform=self.keys.platform_id,
                        seq=0,
                        wall_time=time.time(),
                        config=self._config,
                    )
                    _reply(query, self.keys.config, answer)
                elif self._channel is not None:
                    self._channel.receive(query, now)
                    continue  # the command's query is answered later (or already dropped)
            finally:
                if kind != "command":
                    zcall(query.drop)
