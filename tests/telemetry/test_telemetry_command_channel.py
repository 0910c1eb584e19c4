"""End to end: commands from this process to a fake loop process, through the zenoh queryable."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from telemetry_helpers import SECRET, Procs, finish, read_json

from description.params import SystemParams
from hil.operator.client import (
    CommandClient,
    CommandOutcome,
    command_message,
    command_payload,
    query,
    send_command,
)
from hil.telemetry.errors import TelemetryError
from hil.telemetry.keys import Keys
from hil.telemetry.messages import Command, Status
from hil.telemetry.session import open_session, tool_settings

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]
KEYS = Keys("platform1")
#: Requests per second the fake loops allow: one per millisecond, more than back-to-back
#: requests can reach (each waits for its answer, which takes at least one 5 ms publisher
#: poll), so only the rate-limit test meets the limit (it starts its loop with 1 per second).
FAST = "1000"


@pytest.fixture
def session(port: int) -> Iterator[zenoh.Session]:
    s = open_session(tool_settings([f"tcp/127.0.0.1:{port}"]))
    yield s
    close: Any = s.close
    close()


def _connected(session: zenoh.Session) -> None:
    """Wait until `session` reaches the loop's queryables: a status query gets its answer."""
    assert query(session, KEYS.status, Status, timeout_s=15.0) is not None, "no status answer"


def _loop(
    procs: Procs, port: int, tmp: Path, session: zenoh.Session | None, *extra: str
) -> tuple[Any, Path]:
    stats = tmp / "loop.json"
    extra = ("--rate-limit", FAST, *extra) if "--rate-limit" not in extra else extra
    p = procs.fake_loop(port, "--secret", SECRET, "--stats", str(stats), *extra)
    if session is not None:
        _connected(session)
    return p, stats


def _send(
    session: zenoh.Session,
    request: Command,
    secret: str | None = SECRET,
    payload: bytes | None = None,
) -> CommandOutcome:
    data = command_payload(secret, request) if payload is None else payload
    return send_command(session, KEYS, data, SECRET, request.nonce, timeout_s=4.0)


def test_good_commands_reach_the_loop_and_its_answer_comes_back(
    procs: Procs, port: int, tmp_path: Path, session: zenoh.Session
) -> None:
    loop, stats = _loop(procs, port, tmp_path, session)
    client = CommandClient(session, "platform1", SECRET)
    qr = [0.5, 1.0, -0.5, 0.2, 0.0, -0.3, 0.1]
    out = client.set_targets(gamma_des=0.4)
    assert out == CommandOutcome(True, "accepted", "targets set", True)
    out = client.set_targets(qr_des=qr)
    assert out.accepted and out.authenticated
    out = client.set_targets(gamma_des=1.5)  # within [-pi, pi], but the fake loop refuses
    assert (out.accepted, out.code, out.authenticated) == (False, "rejected", True)
    assert out.reason == "balancing mass position would leave the rails at gamma_des 1.5 rad"
    assert client.stop() == CommandOutcome(True, "accepted", "stopping", True)
    rc, _, err = finish(loop)
    assert rc == 0, err
    s = read_json(stats)
    assert [c["op"] for c in s["commands"]] == ["set_targets"] * 3 + ["stop"]
    assert s["final_gamma_des"] == 0.4 and s["final_qr_des"] == qr


def test_bad_and_unauthorised_requests_are_refused(
    procs: Procs, port: int, tmp_path: Path, session: zenoh.Session
) -> None:
    loop, stats = _loop(procs, port, tmp_path, session)
    limits = SystemParams().arm_joint_limits

    def f(**kw: Any) -> Command:
        return command_message("platform1", kw.pop("op", "set_targets"), **kw)

    out = _send(session, f(gamma_des=math.nan))
    assert (out.code, out.reason) == ("invalid", "gamma_des = nan is not finite")
    out = _send(session, f(qr_des=[0, 0, 0, 0, 0, limits[5] + 0.01, 0]))
    assert out.code == "invalid" and out.reason.startswith("qr_des[5] = 2.1044 rad is outside")
    out = _send(session, f(qr_des=[0, math.inf, 0, 0, 0, 0, 0]))
    assert out.code == "invalid" and "qr_des[1] = inf is not finite" in out.reason
    out = _send(session, f(), payload=b"\x93\x01\x02")
    assert out.code == "malformed" and not out.authenticated
    out = _send(session, f(), payload=b"")
    assert out.code == "malformed"
    out = _send(session, f(gamma_des=0.1), secret=None)
    assert (out.code, out.reason) == ("unauthorised", "missing or wrong HMAC signature")
    out = _send(session, f(gamma_des=0.1), secret="not-the-secret-0123456789")
    assert out.code == "unauthorised" and not out.authenticated  # no nonce echoed: unverified
    out = _send(session, f(gamma_des=0.1, timestamp=time.time() - 30))
    assert out.code == "replayed" and "clocks in sync" in out.reason

    fields = f(gamma_des=0.2)
    payload = command_payload(SECRET, fields)
    out = _send(session, fields, payload=payload)
    assert out.accepted and out.reason == "targets set"
    out = _send(session, fields, payload=payload)  # the same bytes again
    assert (out.code, out.reason) == ("replayed", "nonce seen before: a replayed request")

    loop.terminate()
    rc, _, err = finish(loop)
    assert rc == 0, err
    s = read_json(stats)
    # only the good request reached the loop
    assert [c["gamma_des"] for c in s["commands"]] == [0.2]
    assert s["final_gamma_des"] == 0.2


def test_requests_beyond_the_rate_limit_are_refused(
    procs: Procs, port: int, tmp_path: Path, session: zenoh.Session
) -> None:
    loop, stats = _loop(procs, port, tmp_path, session, "--rate-limit", "1")
    client = CommandClient(session, "platform1", SECRET)
    first = client.set_targets(gamma_des=0.3)
    second = client.set_targets(gamma_des=0.35)  # right after: well within 1 s
    assert first.accepted and (second.code, second.authenticated) == ("rate_limited", True)
    assert second.reason == "too fast: at most one command every 1 s"
    loop.terminate()
    rc, _, err = finish(loop)
    assert rc == 0, err
    assert [c["gamma_des"] for c in read_json(stats)["commands"]] == [0.3]


@pytest.mark.parametrize(
    ("mode", "reason"),
    [
        ("ignore", "timeout: the control loop did not take the command within 1 s (not applied)"),
        (
            "hold",
            "timeout: the control loop took the command but did not answer within 1 s "
            "(outcome unknown)",
        ),
    ],
)
def test_a_loop_that_does_not_answer_times_out(
    procs: Procs, port: int, tmp_path: Path, session: zenoh.Session, mode: str, reason: str
) -> None:
    _loop(procs, port, tmp_path, session, "--commands", mode)
    t0 = time.monotonic()
    out = CommandClient(session, "platform1", SECRET).set_targets(gamma_des=0.1)
    assert (out.accepted, out.code, out.reason, out.authenticated) == (
        False,
        "timeout",
        reason,
        True,
    )
    assert time.monotonic() - t0 > 0.9  # it was answered once the daemon gave up, not before


def test_no_command_channel_unless_enabled(procs: Procs, port: int, session: zenoh.Session) -> None:
    procs.fake_loop(port)  # no secret: commands disabled
    _connected(session)  # the session reaches the loop's queryables: status answers
    with pytest.raises(TelemetryError, match="no answer from hil/platform1/command"):
        CommandClient(session, "platform1", SECRET, timeout_s=1.0).stop()


def test_hil_command(procs: Procs, port: int, tmp_path: Path) -> None:
    loop, stats = _loop(procs, port, tmp_path, None)  # the tool retries until it has a route
    ep = ["--connect", f"tcp/127.0.0.1:{port}"]
    env_secret = {**os.environ, "HIL_COMMAND_SECRET": SECRET}
    p = procs.start(
        [
            "-m",
            "hil.cli",
            "command",
            "set-targets",
            "--gamma-des",
            "pi/8",
            "--qr-des",
            "pi/4,pi/2,0,0,0,0,-pi/4",
            *ep,
        ],
        env=env_secret,
    )
    rc, out, err = finish(p)
    assert rc == 0, err
    assert out == "set_targets: accepted: targets set\n"
    wrong = tmp_path / "wrong.secret"
    wrong.write_text("a-wrong-secret-0123456789\n")
    rc, out, err = finish(procs.hil("command", "stop", "--secret-file", str(wrong), *ep))
    assert rc == 1
    assert out.startswith("stop: refused (unauthorised): missing or wrong HMAC signature")
    assert "[answer not authenticated: wrong secret?]" in out
    env_none = {k: v for k, v in os.environ.items() if k != "HIL_COMMAND_SECRET"}
    for args, message in [
        (["command", "stop", *ep], "no command secret"),
        (["command", "set-targets", *ep], "needs --qr-des and/or --gamma-des"),
        (["command", "set-targets", "--qr-des", "1,2,3", *ep], "--qr-des needs 7"),
        (["command", "set-targets", "--gamma-des", "abc", *ep], "--gamma-des: 'abc' is not"),
        (["command", "jump", *ep], "invalid choice: 'jump'"),
    ]:
        p = procs.start(
            ["-m", "hil.cli", *args],
            env=env_none if "no command secret" in message else env_secret,
        )
        rc, out, err = finish(p)
        assert rc == 2 and err.count("\n") == 1 and message in err, (args, err)
    good = tmp_path / "good.secret"
    good.write_text(SECRET + "\n")
    rc, out, err = finish(procs.hil("command", "stop", "--secret-file", str(good), *ep))
    assert rc == 0 and out == "stop: accepted: stopping\n", err
    rc, _, err = finish(loop)
    assert rc == 0, err
    s = read_json(stats)
    assert s["final_gamma_des"] == pytest.approx(math.pi / 8)
    assert s["final_qr_des"] == pytest.approx([math.pi / 4, math.pi / 2, 0, 0, 0, 0, -math.pi / 4])
