"""The command channel: validated operator requests queued for the loop, each answered once."""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import zenoh

from hil.daemon.telemetry.command_gate import CommandGate, CommandRequest, PendingCommand, Rejection
from hil.telemetry.auth import seal
from hil.telemetry.keys import Keys
from hil.telemetry.messages import SCHEMA_VERSION, CommandReply
from hil.telemetry.session import zcall
from hil.telemetry.settings import ZenohConfig

_log = logging.getLogger("hil.telemetry.publisher")

#: Most validated commands waiting for the loop.
COMMAND_QUEUE = 64


@dataclass
class _Outstanding:
    """A command handed to the loop and the query waiting for its answer."""

    pending: PendingCommand
    query: zenoh.Query
    deadline: float


def joint_limits(config: Mapping[str, Any]) -> tuple[float, ...]:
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


def command_channel(
    cfg: ZenohConfig,
    keys: Keys,
    config: Mapping[str, Any],
    timeout_s: float,
    max_skew_s: float,
) -> CommandChannel:
    """The channel of ``[telemetry]`` `cfg`, its limits from the daemon's `config` (plain
    dicts), `timeout_s` and `max_skew_s` [s] as `CommandChannel` and `CommandGate` say."""
    gate = CommandGate(
        cfg.platform_id,
        cfg.command_secret,
        cfg.command_rate_limit_hz,
        joint_limits(config),
        max_skew_s=max_skew_s,
    )
    return CommandChannel(gate, keys, timeout_s)


class CommandChannel:
    """The ``command`` queryable's requests: checked by `gate`, queued for the loop (`take`),
    answered when the loop replies (`drain_replies`), when it does not in time (`expire`),
    or at shutdown (`shutdown`).

    The loop's side (`take`) pops from a bounded deque, the publisher thread does the rest.

    Parameters
    ----------
    gate
        Authenticates and validates each request.
    keys
        The platform's key expressions.
    timeout_s
        How long a command may wait for the loop's `PendingCommand.reply` [s]; the requester
        is then told ``timeout``.
    """

    def __init__(self, gate: CommandGate, keys: Keys, timeout_s: float) -> None:
        self.gate = gate
        self.keys = keys
        self._timeout = timeout_s
        self._commands: deque[PendingCommand] = deque(maxlen=COMMAND_QUEUE)  # the loop pops
        self._replies: deque[PendingCommand] = deque()  # the loop's replies, appended
        self._outstanding: list[_Outstanding] = []

    def take(self) -> list[PendingCommand]:
        """The validated commands that arrived since the last call (the loop's; never blocks)."""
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

    def receive(self, query: zenoh.Query, now: float) -> None:
        """One request at monotonic `now` [s]: refused at once, or queued for the loop."""
        payload = query.payload
        verdict = self.gate.check(payload.to_bytes() if payload is not None else None)
        if isinstance(verdict, Rejection):
            _log.info("telemetry: command refused (%s): %s", verdict.code, verdict.reason)
            self._reply(query, verdict.nonce, verdict.op, False, verdict.code, verdict.reason)
            return
        assert isinstance(verdict, CommandRequest)
        pending = PendingCommand(verdict, self._replies.append, now)
        self._outstanding.append(_Outstanding(pending, query, now + self._timeout))
        self._commands.append(pending)

    def drain_replies(self, now: float) -> None:
        """Answer the requests the loop has replied to."""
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

    def expire(self, now: float) -> None:
        """Answer ``timeout`` to the requests the loop left unanswered past their deadline."""
        keep: list[_Outstanding] = []
        for o in self._outstanding:
            if now < o.deadline or o.pending.outcome is not None:
                keep.append(o)
                continue
            if o.pending.claim():
                reason = (
                    f"timeout: the control loop did not take the command within "
                    f"{self._timeout:g} s (not applied)"
                )
            else:
                reason = (
                    f"timeout: the control loop took the command but did not answer "
                    f"within {self._timeout:g} s (outcome unknown)"
                )
            self._reply(o.query, o.pending.nonce, o.pending.op, False, "timeout", reason)
        self._outstanding = keep

    def shutdown(self) -> None:
        """Answer ``unavailable`` to every request still outstanding."""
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

    def _reply(
        self, query: zenoh.Query, nonce: str, op: str, accepted: bool, code: str, reason: str
    ) -> None:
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
                seal(self.gate.secret, answer),
                encoding=zenoh.Encoding(CommandReply.zenoh_encoding()),
            )
        finally:
            zcall(query.drop)
