"""The command channel's daemon side: request checks, and the commands handed to the loop.

A query on ``hil/<platform_id>/command`` passes `CommandGate.check` in this order, and the
first failure is the answer (``code``: reason):

1. ``malformed``: no payload, not a ``hil.signed`` envelope;
2. ``unauthorised``: the HMAC is missing or does not match the shared secret;
3. ``malformed``: the signed body is not a ``hil.command``;
4. ``invalid``: the request names another platform;
5. ``replayed``: its timestamp is off the daemon's clock by more than the allowed skew, or its
   nonce was seen before;
6. ``rate_limited``: it came less than 1/``command_rate_limit_hz`` after the previous
   authenticated request that passed this step;
7. ``invalid``: unknown op, missing/extra targets, a non-finite number, a joint target outside
   the joint limits, a yaw target outside [-pi, pi].

A request that passes becomes a `PendingCommand` for the loop (``TelemetryService.take_commands``),
which applies it or not and says so with `PendingCommand.reply`.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

from msgspec import UnsetType

from hil.telemetry.auth import ReplayGuard, authentic_body
from hil.telemetry.errors import SchemaError
from hil.telemetry.messages import Command
from hil.telemetry.schema import decode

OPS: tuple[str, ...] = ("set_targets", "stop", "resume", "forbid_arm_swing", "allow_arm_swing")
N_ARM = 7
T = TypeVar("T")


def _given(value: T | UnsetType) -> T | None:
    """`value`, or None when the request left the field out."""
    return None if isinstance(value, UnsetType) else value


@dataclass(frozen=True)
class CommandRequest:
    """A request that passed every check.

    Attributes
    ----------
    op
        ``set_targets``, ``stop`` or ``resume``.
    nonce
        The request's nonce.
    qr_des : (7,) or None
        New arm targets [rad] (set_targets; None: keep the current ones).
    gamma_des
        New yaw target [rad] (set_targets; None: keep the current one).
    """

    op: str
    nonce: str
    qr_des: tuple[float, ...] | None = None
    gamma_des: float | None = None


@dataclass(frozen=True)
class Rejection:
    """Why a request was refused before reaching the loop.

    Attributes
    ----------
    code
        ``malformed``, ``unauthorised``, ``replayed``, ``rate_limited`` or ``invalid``.
    reason
        One line.
    nonce, op
        Echoed from the request when they could be read (else empty).
    """

    code: str
    reason: str
    nonce: str = ""
    op: str = ""


class PendingCommand:
    """A validated command waiting for the control loop's verdict.

    The loop reads `op`, `qr_des`, `gamma_des`, applies the command (or refuses it, e.g. when
    the balancing mass position would fall outside the rails) and calls `reply` exactly once;
    the requester receives that answer. `reply` never blocks.

    Attributes
    ----------
    op
        ``set_targets``, ``stop`` or ``resume``.
    qr_des : (7,) or None
        New arm targets [rad], or None to keep the current ones.
    gamma_des
        New yaw target [rad], or None to keep the current one.
    nonce
        The request's nonce (for logs).
    received
        Monotonic time when the request arrived [s].
    """

    __slots__ = ("_claim", "_outcome", "_sink", "gamma_des", "nonce", "op", "qr_des", "received")

    def __init__(
        self,
        request: CommandRequest,
        sink: Callable[[PendingCommand], None],
        received: float,
    ) -> None:
        self.op = request.op
        self.qr_des = request.qr_des
        self.gamma_des = request.gamma_des
        self.nonce = request.nonce
        self.received = received
        self._sink = sink
        self._outcome: tuple[bool, str] | None = None
        # One token: whoever pops it first (the loop taking the command, or the publisher
        # timing it out) owns the command. deque.popleft is atomic, so neither side locks.
        self._claim: deque[bool] = deque([True])

    def reply(self, accepted: bool, reason: str) -> None:
        """Give the loop's verdict; only the first call counts; never blocks.

        Parameters
        ----------
        accepted
            True when the command was applied.
        reason
            One line for the requester (e.g. ``"targets set"`` or why not).
        """
        if self._outcome is not None:
            return
        self._outcome = (bool(accepted), str(reason))
        self._sink(self)

    @property
    def outcome(self) -> tuple[bool, str] | None:
        """``(accepted, reason)`` once the loop replied, else None."""
        return self._outcome

    def claim(self) -> bool:
        """Take ownership; True for the first caller only."""
        try:
            self._claim.popleft()
        except IndexError:
            return False
        return True

    def __repr__(self) -> str:
        return (
            f"PendingCommand(op={self.op!r}, qr_des={self.qr_des!r}, "
            f"gamma_des={self.gamma_des!r}, nonce={self.nonce!r})"
        )


class CommandGate:
    """Checks command requests (authentication, replay, rate, schema, limits).

    Parameters
    ----------
    platform_id
        This daemon's platform id.
    secret
        The shared secret (``telemetry.command_secret``); empty refuses every request.
    rate_limit_hz
        Most authenticated requests per second (``telemetry.command_rate_limit_hz``) [Hz].
    joint_limits : (7,)
        Largest |q_i| of each arm joint target [rad].
    max_skew_s
        Largest accepted difference between a request's timestamp and the clock [s].
    wall_clock, monotonic
        Clocks (UNIX time, and monotonic time for the rate limit) [s].
    """

    def __init__(
        self,
        platform_id: str,
        secret: str,
        rate_limit_hz: float,
        joint_limits: Sequence[float],
        *,
        max_skew_s: float = 5.0,
        wall_clock: Callable[[], float] = time.time,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        if len(joint_limits) != N_ARM:
            raise ValueError(f"joint_limits needs {N_ARM} entries, got {len(joint_limits)}")
        if not rate_limit_hz > 0:
            raise ValueError("rate_limit_hz must be positive")
        self.platform_id = platform_id
        self._secret = secret.encode("utf-8") if secret else None
        self.min_interval_s = 1.0 / rate_limit_hz
        self.joint_limits = tuple(float(v) for v in joint_limits)
        self.replay = ReplayGuard(max_skew_s)
        self._wall = wall_clock
        self._mono = monotonic
        self._last_admitted = -math.inf

    @property
    def secret(self) -> bytes | None:
        """The secret's bytes (None when there is none); signs the replies."""
        return self._secret

    def check(self, payload: bytes | None) -> CommandRequest | Rejection:
        """The request in `payload` if it passes every check, else the first `Rejection`."""
        if not payload:
            return Rejection("malformed", "no payload: expected a hil.signed envelope")
        try:
            body_bytes = authentic_body(payload, self._secret)
        except SchemaError as exc:
            return Rejection("malformed", f"not a signed request: {exc}")
        if body_bytes is None:
            return Rejection("unauthorised", "missing or wrong HMAC signature")
        try:
            body = decode(body_bytes, Command)
        except SchemaError as exc:
            return Rejection("malformed", str(exc))
        nonce, op = body.nonce, body.op
        if body.platform != self.platform_id:
            return Rejection(
                "invalid",
                f"request is for platform {body.platform!r}, this is {self.platform_id!r}",
                nonce,
                op,
            )
        stale = self.replay.check(nonce, body.timestamp, self._wall())
        if stale is not None:
            return Rejection("replayed", stale, nonce, op)
        now = self._mono()
        if now - self._last_admitted < self.min_interval_s:
            return Rejection(
                "rate_limited",
                f"too fast: at most one command every {self.min_interval_s:g} s",
                nonce,
                op,
            )
        self._last_admitted = now
        problem = self._check_op(body)
        if problem is not None:
            return Rejection("invalid", problem, nonce, op)
        qr, gamma = _given(body.qr_des), _given(body.gamma_des)
        return CommandRequest(
            op=op,
            nonce=nonce,
            qr_des=None if qr is None else tuple(qr),
            gamma_des=gamma,
        )

    def _check_op(self, body: Command) -> str | None:
        op = body.op
        qr, gamma = _given(body.qr_des), _given(body.gamma_des)
        if op not in OPS:
            return f"unknown op {op!r}; choose one of {', '.join(OPS)}"
        if op != "set_targets":
            if qr is not None or gamma is not None:
                return f"{op} takes no targets"
            return None
        if qr is None and gamma is None:
            return "set_targets needs qr_des and/or gamma_des"
        if qr is not None:
            for i, (v, lim) in enumerate(zip(qr, self.joint_limits, strict=True)):
                if not math.isfinite(v):
                    return f"qr_des[{i}] = {v} is not finite"
                if abs(v) > lim:
                    return f"qr_des[{i}] = {v:g} rad is outside the joint limit +-{lim:.4f} rad"
        if gamma is not None:
            if not math.isfinite(gamma):
                return f"gamma_des = {gamma} is not finite"
            if abs(gamma) > math.pi:
                return f"gamma_des = {gamma:g} rad is outside [-pi, pi]"
        return None
