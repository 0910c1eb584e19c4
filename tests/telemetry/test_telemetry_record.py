"""End to end: ``hil record`` from a fake loop to MCAP and CSV, and ``hil plot`` of both."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from telemetry_fake_loop import synthetic
from telemetry_helpers import Procs, finish, free_port, stop, wait_stderr

from description.state_log import LOG_COLUMNS, Q_COLUMNS, QDOT_COLUMNS, U_COLUMNS, read_state_log
from hil.config import Config, as_dict
from hil.operator.recording import read_recording, unflatten_config
from tests.waiting import wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_record_export_and_plot_round_trip(procs: Procs, port: int, tmp_path: Path) -> None:
    procs.fake_loop(port, "--state-rate", "50", "--fault-every", "1.0")
    mcap_path, csv_path = tmp_path / "run" / "rec.mcap", tmp_path / "rec.csv"
    rc, out, err = finish(
        procs.hil(
            "record",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--out",
            str(mcap_path),
            "--csv",
            str(csv_path),
            "--duration",
            "3",
        ),
        timeout=60,
    )
    assert rc == 0, err
    assert f"wrote {mcap_path}" in out and f"wrote {csv_path}" in out
    assert "record:" in err  # progress on stderr

    # the MCAP file as Foxglove sees it: JSON messages with JSON Schemas, one channel a topic
    with mcap_path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert set(topics) >= {
            "hil/platform1/state",
            "hil/platform1/timing",
            "hil/platform1/lifecycle",
            "hil/platform1/status",
        }
        for ch in topics.values():
            if ch.topic.rsplit("/", 1)[1] in ("scene", "tf"):  # Foxglove's scene, protobuf
                assert ch.message_encoding == "protobuf"
                continue
            assert ch.message_encoding == "json"
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema"
            js = json.loads(schema.data)
            assert js["title"] == f"hil.{ch.topic.rsplit('/', 1)[1]}"
        counts = summary.statistics.channel_message_counts  # type: ignore[union-attr]
        n_state = counts[topics["hil/platform1/state"].id]
        assert 120 <= n_state <= 160, n_state  # 50 Hz for 3 s
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["hil.recording"]["platform"] == "platform1"
    # the configuration as MCAP metadata: one string entry per leaf, its JSON
    flat = meta["hil.config"]
    assert flat["controller.rate_hz"] == "200.0" and flat["telemetry.state_rate_hz"] == "50.0"
    assert flat["telemetry.listen"] == f'["tcp/127.0.0.1:{port}"]'

    rec = read_recording(mcap_path)
    # exactly the daemon's configuration: the sections of config/example.toml, none added
    assert rec.config is not None and rec.config == unflatten_config(flat)
    assert set(rec.config) == set(as_dict(Config()))
    assert rec.config["telemetry"]["state_rate_hz"] == 50.0
    assert rec.invalid == 0 and rec.platform == "platform1" and rec.law == "proposed"
    assert len(rec.states) == n_state and len(rec.messages["hil.lifecycle"]) >= 2

    # the CSV export has the log.csv columns and the fake loop's values
    log = read_state_log(csv_path)
    assert list(log.columns) == list(LOG_COLUMNS)
    assert len(log) == n_state
    assert np.all(np.diff(log.t) > 0)
    np.testing.assert_allclose(np.diff(log.t), 0.02, atol=1e-6)  # 50 Hz on controller time
    for i in range(0, len(log), 7):
        ref = synthetic(float(log.t[i]))
        row = {name: log[name][i] for name in LOG_COLUMNS}
        np.testing.assert_allclose([row[c] for c in Q_COLUMNS], ref["q"], rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(
            [row[c] for c in QDOT_COLUMNS], ref["qdot"], rtol=1e-8, atol=1e-9
        )
        np.testing.assert_allclose([row["xc"], row["yc"]], ref["xc"], rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose([row[c] for c in U_COLUMNS], ref["u"], rtol=1e-8, atol=1e-9)

    # the same data read straight from the MCAP file
    direct = rec.state_log()
    for name in LOG_COLUMNS:
        np.testing.assert_allclose(direct[name], log[name], rtol=1e-8, atol=1e-6)
    targets = rec.targets()
    assert targets is not None
    np.testing.assert_allclose(targets.qr_des, [np.pi / 4, np.pi / 2, 0, 0, 0, 0, 0])

    # plots of both
    rc, out, err = finish(procs.hil("plot", str(mcap_path)))
    assert rc == 0, err
    png = mcap_path.with_suffix(".png")
    assert png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 20_000
    assert f"({n_state} samples)" in out
    rc, _, err = finish(
        procs.hil("plot", str(csv_path), "--out", str(tmp_path / "c.png"), "--title", "from csv")
    )
    assert rc == 0, err
    assert (tmp_path / "c.png").read_bytes()[:8] == PNG_MAGIC

    # export an existing recording again
    again = tmp_path / "again.csv"
    rc, out, err = finish(procs.hil("record", "--export", str(mcap_path), "--csv", str(again)))
    assert rc == 0, err
    assert again.read_text() == csv_path.read_text()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_record_stops_cleanly_on_a_signal(
    procs: Procs, port: int, tmp_path: Path, sig: signal.Signals
) -> None:
    procs.fake_loop(port)
    out_path = tmp_path / "sig.mcap"
    p = procs.hil("record", "--connect", f"tcp/127.0.0.1:{port}", "--out", str(out_path))
    wait_stderr(p, "record: recording hil/platform1/* to ", 30.0)
    assert p.poll() is None
    p.send_signal(sig)
    rc, out, err = finish(p, timeout=20)
    assert rc == 0, err
    rec = read_recording(out_path)  # finished: the summary is there and it reads back
    n = sum(len(msgs) for msgs in rec.messages.values())
    assert out == f"wrote {out_path} ({n} messages)\n" and "Traceback" not in err
    assert rec.invalid == 0 and len(rec.messages["hil.status"]) >= 1  # the status answer


def test_record_and_plot_refuse_bad_arguments(procs: Procs, tmp_path: Path) -> None:
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("a,b\n1,2\n")
    cases = [
        (["record"], "--out FILE is required"),
        (
            ["record", "--out", str(tmp_path / "x.mcap"), "--duration", "-1"],
            "--duration must be a positive",
        ),
        (["record", "--out", str(tmp_path), "--duration", "1"], "is a folder"),
        (
            ["record", "--export", str(bad_csv), "--csv", str(tmp_path / "y.csv")],
            "not an MCAP file",
        ),
        (["record", "--export", str(bad_csv)], "--export needs --csv"),
        (
            ["record", "--out", str(tmp_path / "x.mcap"), "--connect", "localhost"],
            "--connect 'localhost' is not a zenoh endpoint",
        ),
        (["record", "--out", str(tmp_path / "x.mcap"), "--id", "a/b"], "not a plain key chunk"),
        (["plot", str(tmp_path / "missing.mcap")], "no such file"),
        (["plot", str(bad_csv)], "missing column 't'"),
        (["plot"], "the following arguments are required: FILE"),
    ]
    for args, message in cases:
        rc, _out, err = finish(procs.hil(*args))
        assert rc == 2, (args, err)
        assert err.count("\n") == 1 and err.startswith("hil: error: "), (args, err)
        assert message in err, (args, err)


def test_record_without_a_daemon_says_so(procs: Procs, tmp_path: Path) -> None:
    out_path = tmp_path / "none.mcap"
    rc, _out, err = finish(
        procs.hil(
            "record",
            "--connect",
            f"tcp/127.0.0.1:{free_port()}",
            "--out",
            str(out_path),
            "--timeout",
            "1",
        )
    )
    assert rc == 1 and "hil: error: no telemetry from platform 'platform1'" in err
    assert not out_path.exists()


def test_a_recorder_killed_mid_run_loses_at_most_about_a_second(
    procs: Procs, port: int, tmp_path: Path
) -> None:
    procs.fake_loop(port, "--state-rate", "20", "--fault-every", "1.0")
    path = tmp_path / "killed.mcap"
    p = procs.hil("record", "--connect", f"tcp/127.0.0.1:{port}", "--out", str(path), "--no-scene")
    wait_stderr(p, "record: recording hil/platform1/* to ", 30.0)
    # a few seconds on disk (about 1.4 kB a state at 20 Hz, plus timing, status, events; the
    # scene channels, which would multiply that, are left out)
    wait_until(lambda: path.stat().st_size > 120_000, 60.0, "4 s of recording on disk")
    killed_at = time.time()
    p.kill()  # SIGKILL: no handler runs, nothing is finished
    p.wait(10)
    with path.open("rb") as fh, pytest.raises(Exception):  # noqa: B017 (mcap's own types)
        list(make_reader(fh).iter_messages())  # never finished: no summary, no footer
    fixed = tmp_path / "fixed.mcap"
    rc, out, err = finish(procs.hil("record", "--recover", str(path), "--out", str(fixed)))
    assert rc == 0 and out.startswith("recovered "), err
    with fixed.open("rb") as fh:
        got = [(c.topic, m) for _, c, m in make_reader(fh).iter_messages()]
    states = [m for topic, m in got if topic == "hil/platform1/state"]
    assert len(states) >= 60
    # a kill loses what the recorder had not handed to the kernel yet: its write buffer
    # (8 KiB, a few states) and what it had not yet taken from zenoh; the fsync interval
    # (1 s) bounds what a power cut loses on top
    lost_s = killed_at - states[-1].publish_time / 1e9
    assert 0.0 <= lost_s < 0.75, lost_s
    seqs = [m.sequence for m in states]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # no gap before the cut
    rec = read_recording(fixed)
    assert rec.damaged == "" and rec.config is not None and rec.invalid == 0
    assert len(rec.messages["hil.lifecycle"]) >= 2


def test_a_recorder_started_before_the_daemon_records_its_configuration(
    procs: Procs, port: int, tmp_path: Path
) -> None:
    path = tmp_path / "early.mcap"
    p = procs.hil(
        "record", "--connect", f"tcp/127.0.0.1:{port}", "--out", str(path), "--timeout", "60"
    )
    wait_stderr(p, "record: subscribed to hil/platform1/* via ", 30.0)
    # as the demo does it: the loop moves only once the recorder says it records
    go = tmp_path / "go"
    loop = procs.fake_loop(port, "--state-rate", "20", "--wait-for", str(go))
    wait_stderr(p, "record: recording hil/platform1/* to ", 30.0)
    go.touch()
    # the configuration is asked for until answered, then written at once
    wait_until(lambda: b"hil.config" in path.read_bytes(), 30.0, "the config in the file")
    wait_until(lambda: read_recording(path).states, 30.0, "states in the file")
    rc, _out, err = stop(p)
    assert rc == 0, err
    rec = read_recording(path)
    assert rec.config is not None, err
    assert rec.config["telemetry"]["listen"] == [f"tcp/127.0.0.1:{port}"]
    assert rec.config["telemetry"]["command_secret"] == ""  # none set: shown empty
    assert len(rec.messages["hil.status"]) >= 1
    # the recording starts with the loop: the fake loop's first event and first state
    events = rec.messages["hil.lifecycle"]
    assert events[0].previous == "starting" and events[0].state == "running"  # type: ignore[attr-defined]
    assert rec.states[0].t < 0.2 and rec.states[0].seq == 0
    stop(loop)


def test_a_recorder_that_comes_later_still_records_the_events_it_missed(
    procs: Procs, port: int, tmp_path: Path
) -> None:
    # the fake loop publishes its first event (starting -> running) as its loop starts, long
    # before this recorder exists; only the events' history can bring it
    procs.fake_loop(port, "--state-rate", "20", "--fault-every", "2.0")
    path = tmp_path / "late.mcap"
    p = procs.hil("record", "--connect", f"tcp/127.0.0.1:{port}", "--out", str(path))
    wait_stderr(p, "record: recording hil/platform1/* to ", 30.0)
    wait_until(
        lambda: len(read_recording(path).messages.get("hil.lifecycle", [])) >= 3,
        30.0,
        "the first event and two fault toggles",
    )
    rc, _out, err = stop(p)
    assert rc == 0, err
    events = read_recording(path).messages["hil.lifecycle"]
    seqs = [e.seq for e in events]  # type: ignore[attr-defined]
    assert seqs == list(range(len(seqs))), seqs  # from the first, each once
    first = events[0]
    assert (first.previous, first.state, first.t) == ("starting", "running", 0.0)  # type: ignore[attr-defined]
    assert rec_started_after(first, path)


def rec_started_after(first: object, path: Path) -> bool:
    """Whether the recording's first state came after `first` was published (it was missed)."""
    states = read_recording(path).states
    return bool(states) and states[0].wall_time > first.wall_time  # type: ignore[attr-defined]
