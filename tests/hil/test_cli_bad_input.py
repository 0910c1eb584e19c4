"""Bad input and bad endings of `hil`: a config with a byte-order mark, a campaign stopped by
SIGTERM, a Dask scheduler without this project.

The config case runs in-process; the SIGTERM case starts ``hil campaign`` as a process (its
pool's workers and semaphores are what is judged); the Dask case starts a scheduler whose
interpreter cannot import this project (``python -S`` with only the site-packages on its path,
on 127.0.0.1).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest

from hil.cli import main
from hil.config import load_config
from tests.waiting import wait_until

BOM = b"\xef\xbb\xbf"
CAMPAIGN = (sys.executable, "-m", "hil.cli", "campaign")


def test_a_config_saved_with_a_utf8_byte_order_mark_is_read(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bom.toml"
    path.write_bytes(BOM + b'[controller]\nlaw = "pfl"\nqr_des = [0.5, 1.2, 0, 0, 0, 0, 0]\n')
    assert load_config(path).controller.law == "pfl"
    assert main(["equilibrium", "--config", str(path)]) == 0
    plain = tmp_path / "plain.toml"
    plain.write_bytes(path.read_bytes()[len(BOM) :])
    with_bom = capsys.readouterr().out
    assert main(["equilibrium", "--config", str(plain)]) == 0
    assert with_bom == capsys.readouterr().out and with_bom.startswith("q_m* = [")
    # only a leading mark is dropped: bad bytes after it are still named, at their offset
    path.write_bytes(BOM + b'[can]\nchannel = "v\xe9"\n')
    assert main(["equilibrium", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hil: error: {path}: config is not UTF-8 text (byte 21: b'\\xe9\"\\n')"]
    # a mark inside the text is no mark: invalid TOML, one line
    path.write_bytes(b"[controller]\n" + BOM + b'law = "pfl"\n')
    assert main(["equilibrium", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not valid TOML" in err[0]


def _children(pid: int) -> set[int]:
    """The pids whose parent is `pid` (from /proc)."""
    out = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out.add(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.timeout(120)
def test_a_campaign_stopped_by_sigterm_ends_its_workers_and_leaks_nothing(
    tmp_path: Path,
) -> None:
    out = tmp_path / "c"
    proc = subprocess.Popen(
        [*CAMPAIGN, "--runs", "8", "--workers", "2", "--duration", "30", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # the pool is up: two spawned workers and the resource tracker, children of ours
        kids = wait_until(
            lambda: k if len(k := _children(proc.pid)) >= 3 else None, 60, "the pool's workers"
        )
        t_term = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
        stopped = time.monotonic() - t_term
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    print(f"\ncampaign exited {stopped:.2f} s after SIGTERM; stderr: {err.strip()[-300:]}")
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "leaked semaphore" not in err and "Traceback" not in err, err
    assert (
        err.strip().splitlines()[-1]
        == "hil: campaign stopped by SIGTERM: workers ended, nothing written"
    )
    assert stopped < 10  # the workers are ended, not waited for (a run is seconds)
    # the workers are reaped by the campaign; the resource tracker ends once it has seen the
    # campaign's end (it has nothing left to clean up, or it would have warned above)
    assert kids is not None
    ended = wait_until(lambda: not any(_alive(k) for k in kids), 10, "the campaign's children")
    assert ended
    assert not (out / "campaign.csv").exists()


@pytest.mark.timeout(120)
def test_a_dask_scheduler_without_the_project_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("distributed")
    sched_file = tmp_path / "scheduler.json"
    code = (
        "import sys\n"
        "from distributed.cli.dask_scheduler import main\n"
        "sys.argv = ['dask-scheduler', '--host', '127.0.0.1', '--port', '0',\n"
        f"    '--dashboard-address', '127.0.0.1:0', '--scheduler-file', {str(sched_file)!r}]\n"
        "main()\n"
    )
    # -S: no site, so neither the editable install nor this checkout is importable there
    env = {**os.environ, "PYTHONPATH": sysconfig.get_paths()["purelib"]}
    sched = subprocess.Popen(
        [sys.executable, "-S", "-c", code],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        wait_until(lambda: sched_file.exists() and sched_file.stat().st_size > 0, 60, "scheduler")
        import json

        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        args = ["campaign", "--runs", "1", "--duration", "1", "--dask", address]
        rc = main([*args, "--out", str(tmp_path / "out")])
    finally:
        sched.terminate()
        sched.wait(timeout=20)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("hil:")]
    assert rc == 2, err
    assert lines == [
        f"hil: error: the Dask cluster at {address} cannot load this project's runs "
        "(No module named 'hil'): its scheduler and workers need pendulum-hil installed, "
        "as here (docs/campaign.md)"
    ], err
    assert "Traceback" not in err


def test_a_campaign_keeps_a_bounded_number_of_runs_in_flight() -> None:
    from concurrent.futures import Future, ThreadPoolExecutor

    from hil.desk.campaign import _stream

    in_flight = peak = 0

    def run(i: int) -> dict[str, int]:
        time.sleep(0.001)
        return {"index": i}

    with ThreadPoolExecutor(max_workers=4) as pool:

        def submit(i: int) -> Future[dict[str, int]]:
            nonlocal in_flight, peak
            in_flight += 1
            peak = max(peak, in_flight)
            return pool.submit(run, i)

        rows = []
        for row in _stream(submit, 200, window=8):  # type: ignore[arg-type]
            in_flight -= 1
            rows.append(row["index"])
    assert sorted(rows) == list(range(200))
    assert peak <= 8  # 200 runs, never more than the window submitted and not yet done
