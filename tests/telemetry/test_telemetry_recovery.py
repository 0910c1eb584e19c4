"""Recordings cut short (the recorder killed, the power cut): what mcap reads, and `recover`."""

from __future__ import annotations

import random
import struct
from pathlib import Path

import pytest
from mcap.reader import make_reader
from telemetry_fake_loop import fake_snapshot
from telemetry_helpers import Procs, finish

from hil.daemon.telemetry.snapshot import CycleSnapshot, state_message
from hil.operator.recording import McapRecorder, read_recording, recover

pytestmark = pytest.mark.timeout(120)

MESSAGE_OPCODE = 0x05
T0_NS = 1_700_000_000_000_000_000
DT_NS = 50_000_000  # 20 Hz


def _snapshot(k: int) -> CycleSnapshot:
    return fake_snapshot(0.05 * k, k, faults=(), counters={"cycles": k})


def _live_file(path: Path, n: int) -> bytes:
    """A recording in progress (never finished, as a killed recorder leaves it): its bytes."""
    rec = McapRecorder(path, "platform1")
    rec.add_config({"controller": {"rate_hz": 200.0}, "telemetry": {"platform_id": "platform1"}})
    for k in range(n):
        msg = state_message(_snapshot(k), "platform1", k, T0_NS / 1e9 + 0.05 * k)
        rec.write("hil/platform1/state", msg, T0_NS + k * DT_NS)
    rec.sync()
    return path.read_bytes()  # the recorder object is dropped unfinished, as by SIGKILL


def _message_ends(data: bytes) -> list[int]:
    """Byte offset just past each Message record (walking the opcode + length framing)."""
    ends, pos = [], 8  # past the magic
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        pos += 9 + length
        if opcode == MESSAGE_OPCODE:
            ends.append(pos)
    return ends


def _read_all(path: Path) -> list[tuple[str, int, bytes]]:
    """Every message as mcap's ordinary reader gives it: (topic, log time, data)."""
    with path.open("rb") as fh:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(fh).iter_messages()]


def test_an_unfinished_recording_is_unreadable_by_make_reader_and_recovered_whole(
    tmp_path: Path,
) -> None:
    live = tmp_path / "live.mcap"
    data = _live_file(live, 200)
    # no summary, no footer: mcap's ordinary reader refuses the file
    with live.open("rb") as fh, pytest.raises(Exception):  # noqa: B017 (mcap's own types)
        list(make_reader(fh).iter_messages())
    # the project's reader reads it up to its end and says it is incomplete
    rec = read_recording(live)
    assert len(rec.states) == 200 and rec.config is not None
    assert "never finished" in rec.damaged
    report = recover(live, tmp_path / "fixed.mcap")
    assert report.messages == 200 and not report.complete
    assert report.good_bytes == report.size == len(data)
    assert report.span_s == pytest.approx(199 * DT_NS / 1e9)
    got = _read_all(tmp_path / "fixed.mcap")
    assert [t for _, t, _ in got] == [T0_NS + k * DT_NS for k in range(200)]
    fixed = read_recording(tmp_path / "fixed.mcap")
    assert fixed.damaged == "" and fixed.config == rec.config
    assert [s.seq for s in fixed.states] == list(range(200))


def test_a_recording_cut_anywhere_is_recovered_up_to_its_last_whole_message(
    tmp_path: Path,
) -> None:
    data = _live_file(tmp_path / "live.mcap", 120)
    ends = _message_ends(data)
    assert len(ends) == 120
    full = _read_all_from_bytes(tmp_path, data)
    rng = random.Random(17)
    cuts = sorted({rng.randrange(9, len(data) + 1) for _ in range(150)} | set(ends[:3]))
    cut_file, fixed = tmp_path / "cut.mcap", tmp_path / "fixed.mcap"
    for cut in cuts:
        cut_file.write_bytes(data[:cut])
        try:
            report = recover(cut_file, fixed)
        except Exception as exc:  # only a cut inside the header leaves nothing to recover
            assert cut < ends[0], (cut, exc)
            continue
        expected = sum(1 for e in ends if e <= cut)  # every whole message record, no more
        assert report.messages == expected, cut
        got = _read_all(fixed)  # the ordinary reader reads the repaired file
        assert got == full[:expected], cut
        if expected:
            assert report.span_s == pytest.approx((expected - 1) * DT_NS / 1e9)
            assert read_recording(fixed).config is not None  # written before the messages


def _read_all_from_bytes(tmp_path: Path, data: bytes) -> list[tuple[str, int, bytes]]:
    whole = tmp_path / "whole.mcap"
    whole.write_bytes(data)
    recover(whole, tmp_path / "whole-fixed.mcap")
    return _read_all(tmp_path / "whole-fixed.mcap")


def test_a_zero_filled_tail_after_a_power_cut_is_recovered(tmp_path: Path) -> None:
    data = _live_file(tmp_path / "live.mcap", 50)
    ends = _message_ends(data)
    # a file system may extend the file before the data lands: the tail reads as zeros
    torn = data[: ends[39] + 100] + bytes(4096)
    (tmp_path / "torn.mcap").write_bytes(torn)
    report = recover(tmp_path / "torn.mcap", tmp_path / "fixed.mcap")
    # the 41st record's frame is whole, its data half zeros: left out, and counted
    assert report.messages == 40 and report.dropped == 1 and not report.complete
    assert len(_read_all(tmp_path / "fixed.mcap")) == 40


def test_a_finished_recording_is_compacted_and_reads_with_make_reader(tmp_path: Path) -> None:
    path = tmp_path / "done.mcap"
    live_size = len(_live_file(path, 300))
    rec = McapRecorder(path, "platform1")
    for k in range(300):
        msg = state_message(_snapshot(k), "platform1", k, T0_NS / 1e9 + 0.05 * k)
        rec.write("hil/platform1/state", msg, T0_NS + k * DT_NS)
    report = rec.close()
    assert report is not None and report.complete and report.messages == 300
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 300 and summary.statistics.chunk_count >= 1
    assert path.stat().st_size < live_size / 2  # zstd chunks
    assert not list(tmp_path.glob(".*compacting"))


def test_record_recover_cli(procs: Procs, tmp_path: Path) -> None:
    live = tmp_path / "run.mcap"
    data = _live_file(live, 80)
    ends = _message_ends(data)
    live.write_bytes(data[: ends[59] + 7])  # cut inside the 61st message
    rc, out, err = finish(procs.hil("record", "--recover", str(live)))
    assert rc == 0, err
    fixed = tmp_path / "run.recovered.mcap"
    assert out.splitlines()[0].startswith("recovered 60 messages (60 state) over 2.950 s")
    assert "the file ends inside a record" in out and f"wrote {fixed}" in out
    assert len(_read_all(fixed)) == 60
    # --export of the cut file reads what it can and says so on stderr
    rc, out, err = finish(
        procs.hil("record", "--export", str(live), "--csv", str(tmp_path / "a.csv"))
    )
    assert rc == 0 and "(60 rows)" in out
    assert "is incomplete" in err and "hil record --recover" in err

    header_only = tmp_path / "header.mcap"
    header_only.write_bytes(data[: ends[0] - 1500])  # magic, header, metadata, no message
    rc, _, err = finish(procs.hil("record", "--recover", str(header_only)))
    assert rc == 1 and "no whole message to recover" in err
    assert not (tmp_path / "header.recovered.mcap").exists()

    text = tmp_path / "notes.txt"
    text.write_text("not a recording\n")
    cases = [
        (["--recover", str(tmp_path / "missing.mcap")], "no such file"),
        (["--recover", str(text)], "not an MCAP file"),
        (["--recover", str(live), "--out", str(live)], "is the file to recover"),
        (["--recover", str(live), "--out", str(tmp_path)], "is a folder"),
        (["--recover", str(live), "--export", str(live)], "either --recover or --export"),
        (["--recover", str(live), "--duration", "3"], "--duration does not apply"),
    ]
    (tmp_path / "magic.mcap").write_bytes(data[:12])  # the magic, then a cut header
    cases.append((["--recover", str(tmp_path / "magic.mcap")], "no MCAP header"))
    for args, message in cases:
        rc, _out, err = finish(procs.hil("record", *args))
        assert rc == 2, (args, err)
        assert err.count("\n") == 1 and err.startswith("hil: error: "), (args, err)
        assert message in err, (args, err)
