"""MCAP recordings without zenoh: the configuration metadata, and files of the earlier format."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from mcap.writer import Writer

from hil.config import Config, as_dict
from hil.daemon.telemetry.snapshot import CycleSnapshot, state_message
from hil.operator.recording import (
    McapRecorder,
    flatten_config,
    read_recording,
    unflatten_config,
)
from hil.telemetry.messages import State

pytestmark = pytest.mark.timeout(30)


def test_the_configuration_metadata_is_the_config_answer_flattened(tmp_path: Path) -> None:
    config = as_dict(Config())
    config["telemetry"]["command_secret"] = "<redacted>"
    flat = flatten_config(config)
    assert all(isinstance(v, str) for v in flat.values())  # MCAP metadata holds strings
    assert flat["controller.rate_hz"] == "200.0"
    assert flat["telemetry.platform_id"] == '"platform1"'
    assert flat["telemetry.listen"] == '["tcp/127.0.0.1:7447"]'
    back = unflatten_config(flat)
    assert back == json.loads(json.dumps(config))  # tuples come back as lists
    with McapRecorder(tmp_path / "c.mcap", "platform1") as rec:
        rec.add_config(config)
    got = read_recording(tmp_path / "c.mcap")
    assert got.metadata["hil.config"] == flat and got.config == back
    assert set(got.config) == set(config)  # the sections handed over, none added


def test_empty_tables_and_nan_survive_the_flattening() -> None:
    config: dict[str, Any] = {"a": {}, "b": {"x": math.nan, "y": {"z": [1, 2]}}, "c": "s"}
    flat = flatten_config(config)
    assert flat == {"a": "{}", "b.x": "null", "b.y.z": "[1,2]", "c": '"s"'}
    assert unflatten_config(flat) == {"a": {}, "b": {"x": None, "y": {"z": [1, 2]}}, "c": "s"}
    with pytest.raises(ValueError, match=r"b\.x: "):
        unflatten_config({"b.x": "not json"})


def _old_state_json(t: float) -> dict[str, Any]:
    """A state as the recorder of the hand-written schema wrote it (json.dumps of the dict)."""
    q = [0.01 * k for k in range(12)]
    q[4] = None  # NaN, recorded as null
    return {
        "schema": "hil.state",
        "version": 1,
        "platform": "p1",
        "seq": int(t * 10),
        "wall_time": 1.7e9 + t,
        "t": t,
        "cycle": int(t * 200),
        "state": "running",
        "law": "proposed",
        "q": q,
        "qdot": [0.0] * 12,
        "xc": [1e-3, None],
        "xc_dot": [0.0, 0.0],
        "phi": q[0:2],
        "phi_dot": [0.0, 0.0],
        "gamma_des": 0.2,
        "qr_des": [0.1] * 7,
        "qm_star": [0.0, 0.0],
        "y_ddot_ref": [0.0] * 10,
        "u": [1.0] * 10,
        "faults": [],
    }


def test_a_recording_of_the_earlier_format_still_reads(tmp_path: Path) -> None:
    path = tmp_path / "old.mcap"
    config = {"controller": {"rate_hz": 200.0}, "telemetry": {"platform_id": "p1"}}
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="hil-telemetry", library="pendulum-hil telemetry v1")
        w.add_metadata("hil.recording", {"platform": "p1", "schema_version": "1"})
        w.add_metadata("hil.config", {"json": json.dumps(config)})
        sid = w.register_schema(name="hil.state", encoding="jsonschema", data=b"{}")
        ch = w.register_channel(topic="hil/p1/state", message_encoding="json", schema_id=sid)
        for k in range(5):
            msg = _old_state_json(0.1 * k)
            data = json.dumps(msg, separators=(",", ":")).encode()
            w.add_message(channel_id=ch, log_time=k, publish_time=k, sequence=k, data=data)
        finish: Any = w.finish
        finish()
    rec = read_recording(path)
    assert rec.invalid == 0 and rec.platform == "p1" and rec.config == config
    assert len(rec.states) == 5 and rec.law == "proposed"
    s = rec.states[2]
    assert s.t == pytest.approx(0.2) and math.isnan(s.q[4]) and math.isnan(s.xc[1])
    assert rec.state_log().t.size == 5


def test_recorded_states_read_back_equal(tmp_path: Path) -> None:
    z = np.zeros
    snap = CycleSnapshot(
        t=0.5,
        cycle=100,
        state="running",
        law="robust",
        q=np.full(12, math.nan),
        qdot=z(12),
        xc=z(2),
        xc_dot=z(2),
        y_ddot_ref=z(10),
        u=z(10),
        gamma_des=0.0,
        qr_des=z(7),
        qm_star=z(2),
        period=0.005,
        compute_time=1e-4,
        overruns=0,
        deadline_misses=0,
    )
    msg = state_message(snap, "p1", 0, 1.7e9)
    with McapRecorder(tmp_path / "s.mcap", "p1") as rec:
        rec.write("hil/p1/state", msg, 1)
    back = read_recording(tmp_path / "s.mcap").states
    assert len(back) == 1 and all(math.isnan(v) for v in back[0].q)

    # every other field as sent
    def finite(m: State) -> State:
        return msgspec.structs.replace(m, q=[0.0] * 12, phi=[0.0] * 2)

    assert finite(back[0]) == finite(msg)
