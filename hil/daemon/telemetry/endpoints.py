"""The telemetry service's zenoh endpoints: its publishers and queryables on one session."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import zenoh
import zenoh.ext

from hil.telemetry.keys import Keys
from hil.telemetry.messages import Lifecycle, Message, State, Status, Timing
from hil.telemetry.session import open_session, zcall
from hil.telemetry.settings import ZenohConfig

#: Lifecycle events kept for subscribers that come later (zenoh-ext publication cache).
EVENT_HISTORY = 64


class Endpoints:
    """One session with the service's publishers (`put`) and queryables, closed by `close`.

    State, timing and status are published with ``CongestionControl.DROP``; lifecycle events
    by a zenoh-ext advanced publisher with ``BLOCK``, a higher priority and a cache of the
    last `EVENT_HISTORY`. Each query of a queryable is appended to `incoming` as
    ``(kind, query)`` (from a zenoh thread), for the publisher thread.

    Parameters
    ----------
    cfg
        The ``[telemetry]`` section.
    keys
        The platform's key expressions.
    served
        The queryables: ``status``, ``config``, and ``command`` where commands are on.
    incoming
        Where the queries go.

    Raises
    ------
    hil.telemetry.errors.TelemetryError
        The session cannot be opened (e.g. the listen port is taken); one line.
    """

    def __init__(
        self,
        cfg: ZenohConfig,
        keys: Keys,
        served: tuple[str, ...],
        incoming: deque[tuple[str, zenoh.Query]],
    ) -> None:
        self._publishers: dict[str, zenoh.Publisher | zenoh.ext.AdvancedPublisher] = {}
        self._queryables: list[zenoh.Queryable[None]] = []
        self._session: zenoh.Session | None = None
        session = open_session(cfg)
        try:
            self._declare(session, keys, served, incoming)
        except Exception:
            zcall(session.close)
            raise
        self._session = session

    def put(self, topic: str, payload: bytes) -> None:
        """Publish `payload` on `topic` (``state``, ``timing``, ``status``, ``lifecycle``)."""
        self._publishers[topic].put(payload)

    def close(self) -> None:
        """Undeclare everything and close the session (once)."""
        session, self._session = self._session, None
        if session is None:
            return
        for q in self._queryables:
            zcall(q.undeclare)
        for p in self._publishers.values():
            zcall(p.undeclare)
        self._queryables.clear()
        self._publishers.clear()
        zcall(session.close)

    def _declare(
        self,
        session: zenoh.Session,
        keys: Keys,
        served: tuple[str, ...],
        incoming: deque[tuple[str, zenoh.Query]],
    ) -> None:
        cc, prio = zenoh.CongestionControl, zenoh.Priority
        kinds: tuple[type[Message], ...] = (State, Timing, Status)
        for cls in kinds:
            topic = str(cls.KEY)
            self._publishers[topic] = session.declare_publisher(
                keys.key(topic),
                encoding=zenoh.Encoding(cls.zenoh_encoding()),
                congestion_control=cc.DROP,
                priority=prio.DATA,
            )
        self._publishers["lifecycle"] = zenoh.ext.declare_advanced_publisher(
            session,
            keys.lifecycle,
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
        where = {"status": keys.status, "config": keys.config, "command": keys.command}
        for kind in served:
            self._queryables.append(
                session.declare_queryable(where[kind], _enqueue(kind, incoming))
            )


def _enqueue(kind: str, incoming: deque[tuple[str, zenoh.Query]]) -> Callable[[zenoh.Query], None]:
    """The queryable callback (a zenoh thread): queue the query for the publisher thread."""

    def callback(query: zenoh.Query) -> None:
        incoming.append((kind, query))

    return callback
