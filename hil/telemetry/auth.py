"""Authentication of the command channel: HMAC-SHA256 envelopes and the replay guard.

A request travels as a ``hil.signed`` envelope: ``body`` is the MessagePack encoding of the
request, ``hmac`` is HMAC-SHA256(secret, body). The body is signed exactly as sent, so there is
no canonical re-encoding to agree on: the verifier MACs the bytes it received and compares in
constant time (`hmac.compare_digest`). Replays are refused by the body's ``timestamp`` (within
`ReplayGuard.max_skew_s` of the daemon's clock) and ``nonce`` (never seen within that window).

The secret never leaves the daemon: `redact` is the one place that hides it (and any other
``*secret*`` entry) in a configuration handed out, e.g. the ``config`` queryable's answer.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import secrets
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any, TypeVar

from hil.telemetry.messages import SCHEMA_VERSION, Message, Signed
from hil.telemetry.schema import decode, encode

M = TypeVar("M", bound=Message)

MAC_BYTES = 32
NONCE_MIN, NONCE_MAX = 16, 64
#: Entries whose key contains this word are secrets (`redact`).
SECRET_WORD = "secret"
#: What a non-empty secret is shown as.
REDACTED = "<redacted>"


def redact(config: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of `config` with every non-empty ``*secret*`` string replaced by `REDACTED`.

    Parameters
    ----------
    config
        Section name -> table (nested tables allowed). An empty secret stays empty (it says
        "none set"); a key is never removed, so the answer keeps every entry of the file.
    """
    out: dict[str, Any] = {}
    for k, v in config.items():
        key = str(k)
        if SECRET_WORD in key.lower() and isinstance(v, str):
            out[key] = REDACTED if v else ""
        elif isinstance(v, Mapping):
            out[key] = redact(v)
        else:
            out[key] = v
    return out


def mac(secret: bytes, body: bytes) -> bytes:
    """HMAC-SHA256 of `body` with `secret` (32 bytes)."""
    return hmac.new(secret, body, hashlib.sha256).digest()


def seal(secret: bytes | None, msg: Message) -> bytes:
    """Encode `msg` and wrap it in a signed ``hil.signed`` envelope.

    Parameters
    ----------
    secret
        The shared secret; None or empty signs nothing (``hmac`` empty), which a verifier
        refuses.
    msg
        The body (a `Command` or a `CommandReply`).
    """
    body = encode(msg)
    tag = mac(secret, body) if secret else b""
    return encode(Signed(version=SCHEMA_VERSION, body=body, hmac=tag))


def unseal(data: bytes, secret: bytes | None, expected: type[M]) -> tuple[M, bool]:
    """Open a ``hil.signed`` envelope.

    Parameters
    ----------
    data
        The envelope bytes.
    secret
        The shared secret (None: cannot authenticate).
    expected
        The message type the body must be.

    Returns
    -------
    body, authentic
        The validated body, and whether its HMAC matched (constant-time comparison).

    Raises
    ------
    hil.telemetry.errors.SchemaError
        The envelope or the body does not match the schema.
    """
    env = decode(data, Signed)
    authentic = bool(secret) and verify(secret, env.body, env.hmac)
    return decode(env.body, expected), authentic


def verify(secret: bytes | None, body: bytes, tag: bytes) -> bool:
    """Whether `tag` is the HMAC of `body` under `secret` (constant time)."""
    if not secret or len(tag) != MAC_BYTES:
        return False
    return hmac.compare_digest(mac(secret, body), tag)


def authentic_body(data: bytes, secret: bytes | None) -> bytes | None:
    """The envelope's body bytes if their HMAC matches `secret`, else None.

    Raises
    ------
    hil.telemetry.errors.SchemaError
        The payload is not a ``hil.signed`` envelope.
    """
    env = decode(data, Signed)
    return env.body if verify(secret, env.body, env.hmac) else None


def new_nonce() -> str:
    """A fresh nonce: 32 hex digits of a random 128-bit number."""
    return secrets.token_hex(16)


class ReplayGuard:
    """Refuses stale timestamps and nonces seen before.

    Parameters
    ----------
    max_skew_s
        Largest accepted difference between a request's timestamp and the daemon's clock [s].
        A nonce is remembered for twice that long (longer than it could be accepted again).
    capacity
        Most nonces remembered; the oldest are forgotten first.
    """

    def __init__(self, max_skew_s: float = 5.0, capacity: int = 4096) -> None:
        if not max_skew_s > 0:
            raise ValueError("max_skew_s must be positive")
        self.max_skew_s = max_skew_s
        self._capacity = capacity
        self._seen: OrderedDict[str, float] = OrderedDict()

    def check(self, nonce: str, timestamp: float, now: float) -> str | None:
        """Record `nonce` and return None if the request is fresh, else the reason it is not.

        Parameters
        ----------
        nonce
            The request's nonce.
        timestamp
            The request's UNIX time [s].
        now
            The daemon's UNIX time [s].
        """
        self._forget(now)
        if not NONCE_MIN <= len(nonce) <= NONCE_MAX:
            return f"nonce must have {NONCE_MIN} to {NONCE_MAX} characters, got {len(nonce)}"
        if not math.isfinite(timestamp) or abs(now - timestamp) > self.max_skew_s:
            return (
                f"timestamp {timestamp:.3f} is {timestamp - now:+.3f} s from the daemon's "
                f"clock (allowed +-{self.max_skew_s:g} s; clocks in sync?)"
            )
        if nonce in self._seen:
            return "nonce seen before: a replayed request"
        self._seen[nonce] = now
        while len(self._seen) > self._capacity:
            self._seen.popitem(last=False)
        return None

    def _forget(self, now: float) -> None:
        horizon = now - 2 * self.max_skew_s
        while self._seen:
            nonce, seen_at = next(iter(self._seen.items()))
            if seen_at >= horizon:
                break
            del self._seen[nonce]
