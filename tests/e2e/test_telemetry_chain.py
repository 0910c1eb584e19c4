"""Telemetry of the real daemon in a running chain: record, plot, query, commands.

Plant, daemon, recorder, viewer and command client are separate processes in one private
network namespace; zenoh runs on its 127.0.0.1.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from description.state_log import read_state_log
from hil.desk.chain import Bench, hil_command
from hil.operator.recording import read_recording
from hil.telemetry.messages import Lifecycle

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

SECRET = "correct horse battery staple"
ENDPOINT = "tcp/127.0.0.1:7447"


def run_tool(
    bench: Bench, name: str, *args: str, env: dict[str, str] | None = None
) -> tuple[int, str]:
    proc = bench.start(name, hil_command(*args, "--connect", ENDPOINT), env=env)
    rc = bench.wait(name, timeout=60)
    assert rc is not None, f"{name} hung"
    return rc, proc.log_text()


def command_chain_config(
    write_config: Callable[..., Path], tmp_path: Path, state_rate_hz: float
) -> Path:
    """A lockstep chain with telemetry and the signed command channel; the secret in a file.

    The rate limit has its own tests (tests/telemetry); here the tools, which start in
    0.06 s, send their requests back to back.
    """
    cfg = write_config(mode="lockstep", telemetry=True)
    text = cfg.read_text().replace(
        "[telemetry]\nenabled = true\n",
        f'[telemetry]\nenabled = true\ncommands_enabled = true\ncommand_secret = "{SECRET}"\n'
        f"state_rate_hz = {state_rate_hz}\ncommand_rate_limit_hz = 100.0\n",
    )
    cfg.write_text(text.replace("[plant]\n", "[plant]\nlockstep_resend_s = 0.2\n"))
    (tmp_path / "secret").write_text(SECRET + "\n")
    return cfg


def test_a_subscriber_records_the_daemons_stream_and_commands_are_checked(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = command_chain_config(write_config, tmp_path, state_rate_hz=200.0)
    (tmp_path / "wrong").write_text("not the secret at all\n")
    rec = tmp_path / "rec.mcap"
    with Bench(tmp_path, private_netns=True) as bench:
        bench.start(
            "recorder",
            hil_command(
                "record",
                "--connect",
                ENDPOINT,
                "--out",
                str(rec),
                "--csv",
                str(tmp_path / "rec.csv"),
                "--timeout",
                "60",
            ),
        )
        bench.start(
            "plant",
            hil_command("plant", "--config", str(cfg), "--duration", "30", "--out", str(tmp_path)),
        )
        bench.start("daemon", hil_command("run", "--config", str(cfg)))
        # The viewer attaches to the running daemon and sees it running the proposed law.
        rc, out = run_tool(bench, "viewer", "telemetry", "--once", "--timeout", "60")
        assert rc == 0, out
        assert "running" in out and "proposed" in out
        # Unauthorised: refused, nothing applied.
        rc, out = run_tool(
            bench,
            "cmd_wrong",
            "command",
            "set-targets",
            "--gamma-des",
            "0.5",
            "--secret-file",
            str(tmp_path / "wrong"),
        )
        assert rc == 1 and "refused" in out, out
        # Out of the joint limits: refused by the channel's validation, with the reason.
        rc, out = run_tool(
            bench,
            "cmd_limits",
            "command",
            "set-targets",
            "--qr-des",
            "0,3,0,0,0,0,0",
            "--secret-file",
            str(tmp_path / "secret"),
        )
        assert rc == 1 and "outside the joint limit" in out, out
        # A good request: accepted, the loop applies it and answers with the new q_m*.
        rc, out = run_tool(
            bench,
            "cmd_good",
            "command",
            "set-targets",
            "--gamma-des",
            "0.2",
            "--secret-file",
            str(tmp_path / "secret"),
        )
        assert rc == 0 and "accepted" in out and "q_m*" in out, out
        assert bench.wait("plant", timeout=240) == 0
        assert bench.terminate("daemon") == 0
        # the recorder writes what it received before its stop signal (its inbox is drained)
        assert bench.terminate("recorder") == 0
    truth = read_state_log(tmp_path / "plant_log.csv")
    # The yaw went to the commanded 0.2 rad (it was 0 before the command).
    assert truth["gamma"][-1] == pytest.approx(0.2, abs=5e-3)
    assert np.min(truth["gamma"][:100]) > -0.01 and np.max(truth["gamma"][:100]) < 0.01
    # The recording holds what the daemon saw: every state at 200 Hz, the plant's truth
    # through the wire (float32 attitude, 1 um / 1 urad CAN positions).
    recorded = read_state_log(tmp_path / "rec.csv")
    assert len(recorded) > 0.9 * len(truth)
    idx = np.searchsorted(truth.t, recorded.t)
    ok = (idx < len(truth)) & (np.abs(truth.t[np.minimum(idx, len(truth) - 1)] - recorded.t) < 1e-6)
    assert ok.mean() > 0.9
    i = idx[ok]
    for col, tol in (
        ("alpha", 1e-5),
        ("beta", 1e-5),
        ("gamma", 1e-5),
        ("qm_x", 2e-6),
        ("q2", 2e-6),
    ):
        np.testing.assert_allclose(recorded[col][ok], truth[col][i], atol=tol, err_msg=col)
    recording = read_recording(rec)
    assert recording.state_log().t.size == len(recorded)
    # The command the loop applied is an event of its own (the refused ones never reached
    # it: the channel answered them), and the yaw's phase went from moving to arrived.
    events = [e for e in recording.messages.get("hil.lifecycle", []) if isinstance(e, Lifecycle)]
    commands = [e for e in events if e.kind != "transition"]
    assert [(e.kind, e.op, e.accepted) for e in commands] == [("targets", "set_targets", True)]
    assert "gamma_des 0.2000 rad" in commands[0].reason
    after = [s for s in recording.states if s.t > commands[0].t]  # the cycles after it
    phases = [s.yaw_phase for s in after]
    assert phases[0] == "moving" and "arrived" in phases[phases.index("moving") :]
    assert not any(s.safe_to_manipulate for s in recording.states)  # this law knows no swing
    # And the paper-style figure from the recording.
    rc_plot = Bench(tmp_path / "plot", private_netns=False)
    with rc_plot as plot_bench:
        plot_bench.start("plot", hil_command("plot", str(rec), "--out", str(tmp_path / "rec.png")))
        assert plot_bench.wait("plot", timeout=120) == 0
    assert (tmp_path / "rec.png").stat().st_size > 20_000


def test_an_operator_stop_is_one_fault_and_its_commands_are_events(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    cfg = command_chain_config(write_config, tmp_path, state_rate_hz=50.0)
    secret = ("--secret-file", str(tmp_path / "secret"))
    rec = tmp_path / "rec.mcap"
    with Bench(tmp_path, private_netns=True) as bench:
        bench.start(
            "recorder",
            hil_command("record", "--connect", ENDPOINT, "--out", str(rec), "--timeout", "60"),
        )
        bench.start(
            "plant",
            hil_command("plant", "--config", str(cfg), "--duration", "30", "--out", str(tmp_path)),
        )
        bench.start("daemon", hil_command("run", "--config", str(cfg)))
        rc, out = run_tool(bench, "viewer", "telemetry", "--once", "--timeout", "60")
        assert rc == 0 and "running" in out, out
        rc, out = run_tool(bench, "cmd_stop", "command", "stop", *secret)
        assert rc == 0 and "accepted" in out, out
        # the drives answer the operator's ESTOP frame with heartbeats in state estop, which
        # latch the daemon's e-stop: wait until it has (its status counts the latches)
        for k in range(60):
            rc, out = run_tool(bench, f"view{k}", "telemetry", "--once", "--counters")
            if "estop_latches=1" in out:
                break
        else:
            pytest.fail(f"the daemon never latched the drives' estop: {out}")
        assert "faults: operator_stop" in out, out
        rc, out = run_tool(bench, "cmd_resume", "command", "resume", *secret)
        assert rc == 0 and "accepted" in out, out
        assert bench.wait("plant", timeout=240) == 0
        assert bench.terminate("daemon") == 0
        assert bench.terminate("recorder") == 0
    events = [e for e in read_recording(rec).messages["hil.lifecycle"] if isinstance(e, Lifecycle)]
    assert [(e.kind, e.op, e.accepted) for e in events if e.kind != "transition"] == [
        ("command", "stop", True),
        ("command", "resume", True),
    ]
    stop_t = next(e.t for e in events if e.op == "stop")
    resume_t = next(e.t for e in events if e.op == "resume")
    during = [e for e in events if e.kind == "transition" and stop_t <= e.t < resume_t]
    # one fault, one event: running -> fault (operator_stop), no fault -> fault for the latch
    assert [(e.previous, e.state, e.faults) for e in during] == [
        ("running", "fault", ["operator_stop"])
    ]
    assert not any("estop" in e.faults for e in events)
