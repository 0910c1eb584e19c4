"""The command channel's checks, without zenoh: signature, replay, rate, schema, limits."""

from __future__ import annotations

import math
from typing import Any

import msgpack
import msgspec
import pytest

from description.params import SystemParams
from hil.daemon.telemetry.command_gate import CommandGate, CommandRequest, PendingCommand, Rejection
from hil.operator.client import command_message, command_payload
from hil.telemetry.auth import ReplayGuard, mac, seal, unseal
from hil.telemetry.messages import COMMAND, SCHEMA_VERSION, Command, CommandReply, Signed
from hil.telemetry.schema import encode

pytestmark = pytest.mark.timeout(30)
SECRET = "gate-test-secret-0123456789"
LIMITS = SystemParams().arm_joint_limits


class Clock:
    """A settable clock [s]."""

    def __init__(self, now: float) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clocks() -> tuple[Clock, Clock]:
    return Clock(1.8e9), Clock(100.0)


@pytest.fixture
def gate(clocks: tuple[Clock, Clock]) -> CommandGate:
    wall, mono = clocks
    return CommandGate("p1", SECRET, 5.0, LIMITS, max_skew_s=5.0, wall_clock=wall, monotonic=mono)


def _req(wall: Clock, **kw: Any) -> Command:
    platform = kw.pop("platform", "p1")
    op = kw.pop("op", "set_targets")
    return command_message(platform, op, timestamp=kw.pop("timestamp", wall.now), **kw)


def _envelope(body: bytes, tag: bytes) -> bytes:
    return encode(Signed(version=SCHEMA_VERSION, body=body, hmac=tag))


def _raw(req: Command, **changes: Any) -> bytes:
    """`req` as a plain msgpack dict, with `changes` (values the struct would not take)."""
    fields = {"schema": COMMAND, **msgspec.structs.asdict(req), **changes}
    fields = {k: v for k, v in fields.items() if v is not msgspec.UNSET}
    out: bytes = msgpack.packb(fields)
    return out


def _check(gate: CommandGate, mono: Clock, payload: bytes) -> CommandRequest | Rejection:
    mono.now += 1.0  # well past the rate limit unless a test says otherwise
    return gate.check(payload)


def test_good_requests_pass(gate: CommandGate, clocks: tuple[Clock, Clock]) -> None:
    wall, mono = clocks
    qr = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7]
    out = _check(gate, mono, command_payload(SECRET, _req(wall, qr_des=qr, gamma_des=-0.5)))
    assert isinstance(out, CommandRequest)
    assert out.op == "set_targets" and out.qr_des == tuple(qr) and out.gamma_des == -0.5
    out = _check(gate, mono, command_payload(SECRET, _req(wall, gamma_des=math.pi)))
    assert isinstance(out, CommandRequest) and out.qr_des is None and out.gamma_des == math.pi
    out = _check(gate, mono, command_payload(SECRET, _req(wall, op="stop")))
    assert isinstance(out, CommandRequest) and out.op == "stop"
    for op in ("forbid_arm_swing", "allow_arm_swing"):
        out = _check(gate, mono, command_payload(SECRET, _req(wall, op=op)))
        assert isinstance(out, CommandRequest) and out.op == op
    edge = [lim for lim in LIMITS]
    out = _check(gate, mono, command_payload(SECRET, _req(wall, qr_des=edge)))
    assert isinstance(out, CommandRequest), out


def _code(out: CommandRequest | Rejection) -> str:
    assert isinstance(out, Rejection), out
    return out.code


def test_unauthorised(gate: CommandGate, clocks: tuple[Clock, Clock]) -> None:
    wall, mono = clocks
    fields = _req(wall, gamma_des=0.1)
    assert _code(_check(gate, mono, command_payload(None, fields))) == "unauthorised"
    assert (
        _code(_check(gate, mono, command_payload("wrong-secret-0123456789", fields)))
        == "unauthorised"
    )
    # a valid signature over other bytes: the body was changed on the way
    body = encode(fields)
    tampered = encode(msgspec.structs.replace(fields, gamma_des=0.9))
    env = _envelope(tampered, mac(SECRET.encode(), body))
    out = _check(gate, mono, env)
    assert _code(out) == "unauthorised" and "HMAC" in out.reason  # type: ignore[union-attr]
    # a truncated MAC is refused, not compared
    env = _envelope(body, mac(SECRET.encode(), body)[:16])
    assert _code(_check(gate, mono, env)) == "unauthorised"


def test_malformed(gate: CommandGate, clocks: tuple[Clock, Clock]) -> None:
    wall, mono = clocks
    key = SECRET.encode()
    assert _code(_check(gate, mono, b"")) == "malformed"
    assert _code(_check(gate, mono, b"not msgpack \xc1")) == "malformed"
    assert _code(_check(gate, mono, msgpack.packb({"op": "stop"}))) == "malformed"
    # signed, but the body is not a command
    body = msgpack.packb({"schema": COMMAND, "version": 1, "op": "stop"})
    env = _envelope(body, mac(key, body))
    out = _check(gate, mono, env)
    assert _code(out) == "malformed" and "hil.command.platform: missing" in out.reason  # type: ignore[union-attr]
    body = _raw(_req(wall, gamma_des=0.1), qr_des=[0.0] * 6)
    out = _check(gate, mono, _envelope(body, mac(key, body)))
    assert _code(out) == "malformed"
    assert "hil.command.qr_des: expected `array` of length >= 7" in out.reason  # type: ignore[union-attr]
    body = _raw(_req(wall), gamma_des="0.1")
    out = _check(gate, mono, _envelope(body, mac(key, body)))
    assert _code(out) == "malformed" and "hil.command.gamma_des" in out.reason  # type: ignore[union-attr]
    # the same request written as a plain msgpack dict (another encoder) passes
    body = _raw(_req(wall, gamma_des=0.1))
    assert isinstance(_check(gate, mono, _envelope(body, mac(key, body))), CommandRequest)


def test_invalid_values(gate: CommandGate, clocks: tuple[Clock, Clock]) -> None:
    wall, mono = clocks
    cases: list[tuple[Command, str]] = [
        (_req(wall, gamma_des=math.nan), "gamma_des = nan is not finite"),
        (_req(wall, gamma_des=math.inf), "not finite"),
        (_req(wall, gamma_des=3.2), r"outside \[-pi, pi\]"),
        (_req(wall, qr_des=[0.0, 0.0, math.nan, 0, 0, 0, 0]), "qr_des[2] = nan is not finite"),
        (
            _req(wall, qr_des=[0.0, 0.0, 0.0, LIMITS[3] + 1e-6, 0, 0, 0]),
            "qr_des[3] = 2.0944 rad is outside the joint limit",
        ),
        (_req(wall, qr_des=[-LIMITS[0] - 0.1, 0, 0, 0, 0, 0, 0]), "qr_des[0]"),
        (_req(wall), "set_targets needs qr_des and/or gamma_des"),
        (_req(wall, op="stop", gamma_des=0.0), "stop takes no targets"),
        (_req(wall, op="forbid_arm_swing", gamma_des=0.0), "forbid_arm_swing takes no targets"),
        (_req(wall, op="reboot"), "unknown op 'reboot'"),
        (_req(wall, platform="p2", gamma_des=0.0), "request is for platform 'p2'"),
    ]
    for fields, reason in cases:
        out = _check(gate, mono, command_payload(SECRET, fields))
        assert isinstance(out, Rejection) and out.code == "invalid", (fields, out)
        assert reason.replace("\\", "") in out.reason or reason in out.reason, out.reason
        assert out.nonce == fields.nonce


def test_replays_and_stale_requests(gate: CommandGate, clocks: tuple[Clock, Clock]) -> None:
    wall, mono = clocks
    payload = command_payload(SECRET, _req(wall, gamma_des=0.2))
    assert isinstance(_check(gate, mono, payload), CommandRequest)
    out = _check(gate, mono, payload)
    assert _code(out) == "replayed" and "seen before" in out.reason  # type: ignore[union-attr]
    old = command_payload(SECRET, _req(wall, gamma_des=0.2, timestamp=wall.now - 5.5))
    out = _check(gate, mono, old)
    assert _code(out) == "replayed"
    # the offset is the request's time minus the daemon's: a late request is behind (-)
    assert " is -5.500 s from the daemon's clock" in out.reason  # type: ignore[union-attr]
    future = command_payload(SECRET, _req(wall, gamma_des=0.2, timestamp=wall.now + 6.0))
    out = _check(gate, mono, future)
    assert _code(out) == "replayed"
    assert " is +6.000 s from the daemon's clock" in out.reason  # type: ignore[union-attr]
    short = command_payload(SECRET, _req(wall, gamma_des=0.2, nonce="abc"))
    assert _code(_check(gate, mono, short)) == "replayed"
    # within the skew: fine
    ok = command_payload(SECRET, _req(wall, gamma_des=0.2, timestamp=wall.now - 4.9))
    assert isinstance(_check(gate, mono, ok), CommandRequest)


def test_rate_limit(gate: CommandGate, clocks: tuple[Clock, Clock]) -> None:
    wall, mono = clocks
    assert isinstance(
        gate.check(command_payload(SECRET, _req(wall, gamma_des=0.0))), CommandRequest
    )
    mono.now += 0.19  # limit 5 Hz: 0.2 s between requests
    out = gate.check(command_payload(SECRET, _req(wall, gamma_des=0.0)))
    assert _code(out) == "rate_limited" and "0.2 s" in out.reason  # type: ignore[union-attr]
    mono.now += 0.02  # 0.21 s after the admitted one (the refused one does not count)
    assert isinstance(
        gate.check(command_payload(SECRET, _req(wall, gamma_des=0.0))), CommandRequest
    )
    # unauthenticated requests do not use up the rate
    mono.now += 0.25
    gate.check(command_payload("bad-secret-0123456789", _req(wall, gamma_des=0.0)))
    assert isinstance(
        gate.check(command_payload(SECRET, _req(wall, gamma_des=0.0))), CommandRequest
    )


def test_no_secret_refuses_everything(clocks: tuple[Clock, Clock]) -> None:
    wall, mono = clocks
    gate = CommandGate("p1", "", 5.0, LIMITS, wall_clock=wall, monotonic=mono)
    assert _code(gate.check(command_payload(None, _req(wall, gamma_des=0.0)))) == "unauthorised"
    assert _code(gate.check(command_payload("", _req(wall, gamma_des=0.0)))) == "unauthorised"


def test_replay_guard_forgets_after_twice_the_skew() -> None:
    g = ReplayGuard(max_skew_s=1.0, capacity=3)
    assert g.check("n" * 16, 100.0, 100.0) is None
    assert g.check("n" * 16, 100.0, 100.5) is not None
    assert g.check("m" * 16, 102.4, 102.5) is None  # 100.0 forgotten at 102.5
    assert len(g._seen) == 1
    for i in range(5):
        assert g.check(f"{i:016d}", 102.5, 102.5) is None
    assert len(g._seen) == 3


def test_unseal_reports_authenticity() -> None:
    key = SECRET.encode()
    reply = CommandReply(
        version=SCHEMA_VERSION,
        platform="p1",
        wall_time=1.0,
        nonce="n" * 32,
        op="stop",
        accepted=True,
        code="accepted",
        reason="ok",
    )
    body, ok = unseal(seal(key, reply), key, CommandReply)
    assert ok and body == reply
    body, ok = unseal(seal(key, reply), b"other", CommandReply)
    assert not ok and body.code == "accepted"


def test_pending_command_replies_once_and_is_claimed_once() -> None:
    got: list[PendingCommand] = []
    p = PendingCommand(CommandRequest("set_targets", "n" * 32, None, 0.5), got.append, 0.0)
    assert p.claim() and not p.claim()
    assert p.outcome is None
    p.reply(False, "mass outside the rails")
    p.reply(True, "second answer ignored")
    assert p.outcome == (False, "mass outside the rails") and got == [p]
    assert p.gamma_des == 0.5 and p.qr_des is None and p.op == "set_targets"
