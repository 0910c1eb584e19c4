"""The client side of the telemetry: subscribe to a platform, query it, send it commands."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import zenoh
from msgspec import UNSET

from hil.telemetry.auth import new_nonce, seal, unseal
from hil.telemetry.errors import SchemaError, TelemetryError
from hil.telemetry.keys import Keys
from hil.telemetry.messages import SCHEMA_VERSION, Command, CommandReply, Message, Signed
from hil.telemetry.schema import decode

M = TypeVar("M", bound=Message)

#: What a subscription hands on: key expression, payload bytes, receive time [ns, UNIX].
Sink = Callable[[str, bytes, int], None]
#: Pause before asking again when no queryable answered (the session still connecting) [s].
_RETRY_S = 0.1


def subscribe(session: zenoh.Session, keys: Keys, sink: Sink) -> zenoh.Subscriber[None]:
    """Subscribe to every published topic of a platform (``hil/<platform_id>/*``).

    Parameters
    ----------
    session
        An open session.
    keys
        The platform's key expressions.
    sink
        Called on a zenoh thread for every sample, with (key, payload, receive time [ns]);
        it should only queue the sample.
    """

    def callback(sample: zenoh.Sample) -> None:
        sink(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())

    return session.declare_subscriber(keys.streams, callback)


def query(session: zenoh.Session, key: str, expected: type[M], timeout_s: float = 2.0) -> M | None:
    """Ask a queryable once; the first valid answer, or None when nothing valid came.

    Parameters
    ----------
    session
        An open session.
    key
        E.g. ``Keys(pid).status`` or ``Keys(pid).config``.
    expected
        The message type of the answer (`Status`, `Config`).
    timeout_s
        How long to wait [s].
    """
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        for reply in session.get(key, timeout=max(remaining, 0.05)):
            sample = reply.ok
            if sample is None:
                continue
            try:
                return decode(sample.payload.to_bytes(), expected)
            except SchemaError:
                continue
        if deadline - time.monotonic() < _RETRY_S:
            return None
        time.sleep(_RETRY_S)  # no route to the queryable yet (still connecting)


@dataclass(frozen=True)
class CommandOutcome:
    """The daemon's answer to a command.

    Attributes
    ----------
    accepted
        True when the control loop applied it.
    code
        accepted, malformed, unauthorised, replayed, rate_limited, invalid, rejected, timeout
        or unavailable.
    reason
        One line.
    authenticated
        Whether the answer carried a valid HMAC for this request's nonce (a daemon answers
        requests signed with a wrong secret with a reply the requester cannot verify).
    """

    accepted: bool
    code: str
    reason: str
    authenticated: bool


def command_message(
    platform_id: str,
    op: str,
    *,
    qr_des: Sequence[float] | None = None,
    gamma_des: float | None = None,
    timestamp: float | None = None,
    nonce: str | None = None,
) -> Command:
    """A ``hil.command`` request body.

    Parameters
    ----------
    platform_id
        The platform it is for.
    op
        ``set_targets``, ``stop`` or ``resume``.
    qr_des : (7,), optional
        Arm targets [rad].
    gamma_des
        Yaw target [rad].
    timestamp
        UNIX time [s] (now by default).
    nonce
        Unique string (a fresh random one by default).
    """
    return Command(
        version=SCHEMA_VERSION,
        platform=platform_id,
        op=op,
        timestamp=time.time() if timestamp is None else float(timestamp),
        nonce=new_nonce() if nonce is None else nonce,
        qr_des=UNSET if qr_des is None else [float(v) for v in qr_des],
        gamma_des=UNSET if gamma_des is None else float(gamma_des),
    )


def command_payload(secret: str | None, request: Command) -> bytes:
    """The signed ``hil.signed`` envelope of a request (unsigned when `secret` is None)."""
    return seal(secret.encode("utf-8") if secret else None, request)


def send_command(
    session: zenoh.Session,
    keys: Keys,
    payload: bytes,
    secret: str | None,
    nonce: str,
    timeout_s: float = 3.0,
) -> CommandOutcome:
    """Send one signed request to ``hil/<platform_id>/command`` and wait for the answer.

    Parameters
    ----------
    session
        An open session.
    keys
        The platform's key expressions.
    payload
        From `command_payload` (or crafted, in tests).
    secret
        The shared secret, to authenticate the answer.
    nonce
        The request's nonce, which the answer must echo.
    timeout_s
        How long to wait [s]; longer than the daemon's command timeout (1 s).

    Raises
    ------
    TelemetryError
        Nothing answered (daemon not reachable, or its command channel disabled).
    """
    key = secret.encode("utf-8") if secret else None
    first: CommandOutcome | None = None
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        replies = session.get(
            keys.command,
            payload=payload,
            timeout=max(remaining, 0.05),
            encoding=zenoh.Encoding(Signed.zenoh_encoding()),
        )
        answered = False
        for reply in replies:
            answered = True
            sample = reply.ok
            if sample is None:
                continue
            try:
                body, mac_ok = unseal(sample.payload.to_bytes(), key, CommandReply)
            except SchemaError:
                continue
            outcome = CommandOutcome(
                accepted=body.accepted,
                code=body.code,
                reason=body.reason,
                authenticated=mac_ok and body.nonce == nonce,
            )
            if outcome.authenticated:
                return outcome
            first = first or outcome
        if first is not None:
            return first
        # No queryable answered at all: there was no route to it (still connecting). Sending
        # the same bytes again is safe: a daemon that did see them refuses the nonce.
        if answered or deadline - time.monotonic() < _RETRY_S:
            break
        time.sleep(_RETRY_S)
    raise TelemetryError(
        f"no answer from {keys.command} within {timeout_s:g} s (daemon not reachable, or "
        "its command channel disabled: telemetry.commands_enabled)"
    )


class CommandClient:
    """Sends ``set_targets``, ``stop``, ``resume`` to one platform, signed with the secret.

    Parameters
    ----------
    session
        An open session.
    platform_id
        Which platform.
    secret
        The shared secret (``telemetry.command_secret`` of the daemon).
    timeout_s
        How long each request waits for its answer [s].
    """

    def __init__(
        self, session: zenoh.Session, platform_id: str, secret: str, timeout_s: float = 3.0
    ) -> None:
        self.session = session
        self.keys = Keys(platform_id)
        self.secret = secret
        self.timeout_s = timeout_s

    def send(
        self, op: str, qr_des: Sequence[float] | None = None, gamma_des: float | None = None
    ) -> CommandOutcome:
        """Sign and send one request; the daemon's answer."""
        request = command_message(self.keys.platform_id, op, qr_des=qr_des, gamma_des=gamma_des)
        return send_command(
            self.session,
            self.keys,
            command_payload(self.secret, request),
            self.secret,
            request.nonce,
            self.timeout_s,
        )

    def set_targets(
        self, qr_des: Sequence[float] | None = None, gamma_des: float | None = None
    ) -> CommandOutcome:
        """Ask for new arm targets [rad] and/or yaw target [rad]."""
        return self.send("set_targets", qr_des, gamma_des)

    def stop(self) -> CommandOutcome:
        """Ask the loop to stop actuating (it sends an ESTOP and holds zero commands)."""
        return self.send("stop")

    def resume(self) -> CommandOutcome:
        """Clear an operator stop."""
        return self.send("resume")
