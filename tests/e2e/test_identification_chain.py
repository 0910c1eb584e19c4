"""The online identifier in the real daemon, seen through its telemetry.

Plant, daemon and recorder are processes in one private network namespace (lockstep: the
daemon's samples are the plant's, one for one). The plant hangs on a wire 5 % longer than the
model's, its IMU as noisy as the identifier's noise figures say (1 mrad, 2 mrad/s); the robust
law flies the paper's scenario (the arm's move from rest excites the swing).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from hil.desk.chain import Bench, hil_command
from hil.operator.recording import read_recording
from hil.telemetry.messages import State, Status

pytestmark = [pytest.mark.e2e, pytest.mark.usefixtures("netns_ok")]

ENDPOINT = "tcp/127.0.0.1:7447"
MODEL_WIRE = 10.0
TRUE_WIRE = 10.5  # +5 %
DURATION = 30.0


@pytest.mark.long
def test_the_identified_wire_length_reaches_the_plants_within_its_sigma(
    tmp_path: Path, write_config: Callable[..., Path]
) -> None:
    # the queue holds the whole run: a worker slower than the lockstep plant falls behind and
    # catches up, it loses nothing (drops and gaps are asserted to be 0 below)
    extra = (
        "[identification]\nenabled = true\nqueue_size = 10000\n"
        f"[model]\nwire_length = {MODEL_WIRE}\n[model.plant]\nwire_length = {TRUE_WIRE}\n"
    )
    cfg = write_config(mode="lockstep", telemetry=True, law="robust", extra=extra)
    cfg.write_text(
        cfg.read_text().replace(
            "[plant]\n", "[plant]\nimu_noise_rad = 0.001\nimu_rate_noise_rad_s = 0.002\n"
        )
    )
    rec = tmp_path / "rec.mcap"
    with Bench(tmp_path, private_netns=True) as bench:
        bench.start(
            "recorder",
            hil_command("record", "--connect", ENDPOINT, "--out", str(rec), "--timeout", "60"),
        )
        bench.start(
            "plant",
            hil_command(
                "plant", "--config", str(cfg), "--duration", str(DURATION), "--out", str(tmp_path)
            ),
        )
        bench.start("daemon", hil_command("run", "--config", str(cfg)))
        assert bench.wait("plant", timeout=120) == 0, bench.processes["plant"].log_text()[-2000:]
        assert bench.terminate("daemon") == 0, bench.processes["daemon"].log_text()[-2000:]
        assert bench.terminate("recorder") == 0
    recording = read_recording(rec)
    states = [s for s in recording.states if isinstance(s.ident_wire_length, float)]
    assert states, "no state message carried the identifier's estimates"
    last: State = max(states, key=lambda s: s.ident_samples)  # type: ignore[arg-type,return-value]
    samples = int(DURATION / 0.005)
    assert isinstance(last.ident_samples, int) and last.ident_samples > 0.8 * samples
    # labelled beside the model's figures
    assert last.model_wire_length == MODEL_WIRE
    assert isinstance(last.model_com_depth, list) and isinstance(last.ident_com_depth, list)
    est, sigma = last.ident_wire_length, last.ident_wire_length_sigma
    assert isinstance(est, float) and isinstance(sigma, float)
    # the plant's wire within two of the stated sigmas, and the estimate moved from the model's
    # figure towards it by more than one (measured: 10.237 +- 0.189 m, 1.4 sigma from the truth
    # and 1.25 from the model). The law settles the paper's scenario within 10 s and with the
    # swing goes the information: the estimate stops there (10.345 +- 0.137 m when the law took
    # 20 s; docs/control.md, "Online identification")
    assert abs(est - TRUE_WIRE) < 2.0 * sigma, (est, sigma)
    assert est - MODEL_WIRE > sigma, (est, sigma)
    assert sigma < 0.3  # it learnt: the prior is 1 m
    assert isinstance(last.ident_mass_share, list) and isinstance(last.model_mass_share, list)
    assert isinstance(last.ident_mass_share_sigma, list)
    for ax in range(2):  # the masses are as modelled: their share is the model's, within 3 sigma
        err = last.ident_mass_share[ax] - last.model_mass_share[ax]
        assert abs(err) < 3.0 * last.ident_mass_share_sigma[ax]
    # the worker lost nothing and the loop never waited for it: every plant sample was answered
    # (the plant log has all of them) and the worker took them all, none dropped, no gap
    status = [s for s in recording.messages.get("hil.status", []) if isinstance(s, Status)]
    counters = max(status, key=lambda s: s.counters.get("identify_samples", 0)).counters
    assert counters["identify_drops"] == 0 and counters["identify_gaps"] == 0, counters
    assert counters["identify_samples"] >= last.ident_samples
    truth_rows = len((tmp_path / "plant_log.csv").read_text().splitlines()) - 1
    assert truth_rows == samples
