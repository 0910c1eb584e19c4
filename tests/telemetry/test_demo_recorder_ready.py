"""The demo moves the chain only once its recorder says it records (`hil.desk.demo`)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from hil.desk.chain import Bench
from hil.desk.demo import RECORDER_READY, _wait_recorder_ready
from hil.errors import HilError

pytestmark = pytest.mark.timeout(60)


def _script(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_the_demo_waits_for_the_recorders_readiness_line(tmp_path: Path) -> None:
    # the line comes after a pause that the wait must sit out, not skip
    code = (
        "import sys, time; print('record: subscribed to hil/p/* via tcp/127.0.0.1:1', flush=True);"
        f"time.sleep(0.7); print({RECORDER_READY!r} + 'hil/p/* to x.mcap', flush=True);"
        "time.sleep(30)"
    )
    with Bench(tmp_path, private_netns=False) as bench:
        bench.start("recorder", _script(code))
        t0 = time.monotonic()
        _wait_recorder_ready(bench, timeout=20.0)
        waited = time.monotonic() - t0
        assert 0.6 < waited < 10.0, waited
        assert RECORDER_READY in bench.processes["recorder"].log_text()


def test_the_demo_stops_when_its_recorder_exits_or_stays_silent(tmp_path: Path) -> None:
    with Bench(tmp_path, private_netns=False) as bench:
        bench.start(
            "recorder", _script("import sys; print('hil: error: bad', flush=True); sys.exit(2)")
        )
        with pytest.raises(
            HilError, match=r"the recorder exited with status 2; see .*recorder\.log"
        ):
            _wait_recorder_ready(bench, timeout=20.0)
    with Bench(tmp_path / "silent", private_netns=False) as bench:
        bench.start("recorder", _script("import time; time.sleep(30)"))
        with pytest.raises(HilError, match=r"the recorder was not recording within 0\.5 s"):
            _wait_recorder_ready(bench, timeout=0.5)
