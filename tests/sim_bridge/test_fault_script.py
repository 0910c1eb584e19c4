"""The fault script: parsing (one-line errors), and what each kind does to the plant's outputs."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.can.frames import Node
from sim_bridge.errors import PlantError
from sim_bridge.faults import (
    FAULT_KINDS,
    FAULT_NODES,
    FaultEvent,
    FaultInjector,
    load_fault_script,
    random_script,
    script_toml,
)
from sim_bridge.imu import ImuSample


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "faults.toml"
    path.write_text(text)
    return path


def test_a_script_round_trips_and_random_scripts_are_seeded(tmp_path: Path) -> None:
    events = (
        FaultEvent("imu_dropout", 1.0, 0.5),
        FaultEvent("gust", 2.0, 1.0, force=(10.0, -5.0, 0.0)),
        FaultEvent("heartbeat_loss", 3.0, 1.0, node="ARM"),
        FaultEvent("payload", 4.0, mass=2.0),
    )
    back = load_fault_script(_write(tmp_path, script_toml(events)))
    assert back == events and math.isinf(back[3].duration)
    assert random_script(7, 120.0) == random_script(7, 120.0) != random_script(8, 120.0)
    assert all(e.start <= 100.0 for e in random_script(7, 120.0))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[[fault]]\nkind = "meteor"\nstart = 1', "kind must be one of"),
        ('[[fault]]\nkind = "gust"', "start is missing"),
        ('[[fault]]\nkind = "gust"\nstart = 1\nforce = [1, 2]', "force must be a list of 3"),
        ('[[fault]]\nkind = "can_loss"\nstart = 1\nrate = 2', "rate must be within [0, 1]"),
        ('[[fault]]\nkind = "imu_dropout"\nstart = 1\nmass = 2', "takes no key 'mass'"),
        ('[[fault]]\nkind = "heartbeat_loss"\nstart = 1\nnode = "X"', "node must be one of"),
        ('[[fault]]\nkind = "drive_fault"\nstart = 1\nnode = "mass_x"\ncode = -1', "EMCY error"),
        ('[[fault]]\nkind = "drive_fault"\nstart = 1\nnode = "yaw"\ncode = 1.5', "EMCY error"),
        ("[[fault]\n", "fault script"),
        ("other = 1", "unknown key 'other'"),
    ],
)
def test_bad_scripts_are_one_line_errors(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(PlantError, match=None) as err:
        load_fault_script(_write(tmp_path, text))
    assert message in str(err.value) and "\n" not in str(err.value)


def _sample(t_ms: int) -> ImuSample:
    return ImuSample(t_ms, np.eye(3) * 1.0, np.array([0.1, 0.0, 0.0]))


def test_imu_faults() -> None:
    inj = FaultInjector(
        (
            FaultEvent("imu_dropout", 1.0, 1.0),
            FaultEvent("imu_freeze", 3.0, 1.0),
            FaultEvent("imu_bias", 5.0, 1.0, bias=(0.01, 0.0, 0.0)),
        )
    )
    inj.advance(0.5)
    assert inj.imu(_sample(500)) is not None
    inj.advance(1.5)
    assert inj.imu(_sample(1500)) is None
    inj.advance(3.0)
    first = inj.imu(_sample(3000))
    inj.advance(3.5)
    moved = ImuSample(3500, np.diag([1.0, -1.0, -1.0]), np.zeros(3))
    frozen = inj.imu(moved)
    assert first is not None and frozen is not None
    assert frozen.time_boot_ms == 3500 and np.array_equal(frozen.rotation, first.rotation)
    inj.advance(5.5)
    biased = inj.imu(_sample(5500))
    assert biased is not None and biased.rotation[2, 1] == pytest.approx(np.sin(0.01))
    assert inj.counters.imu_dropped == 1 and inj.counters.imu_frozen == 2


def test_can_faults() -> None:
    fb = can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False)
    hb = can.Message(arbitration_id=0x700 + int(Node.ARM), data=bytes(4), is_extended_id=False)
    inj = FaultInjector(
        (
            FaultEvent("can_loss", 1.0, 1.0, direction="tx"),
            FaultEvent("can_corrupt", 2.0, 1.0),
            FaultEvent("heartbeat_loss", 3.0, 1.0, node="ARM"),
            FaultEvent("can_delay", 4.0, 1.0, delay=0.5),
        )
    )
    inj.advance(1.5)
    assert inj.tx([fb, hb], now=0.0) == [] and inj.rx(fb)
    inj.advance(2.5)
    out = inj.tx([fb], now=0.0)
    assert len(out) == 1 and sum(bin(b).count("1") for b in out[0].data) == 1
    inj.advance(3.5)
    assert inj.tx([fb, hb], now=0.0) == [fb]
    inj.advance(4.5)
    assert inj.tx([fb], now=10.0) == [] and inj.next_due() == 10.5
    assert inj.due(10.4) == [] and inj.due(10.5) == [fb]


def test_physical_faults() -> None:
    inj = FaultInjector(
        (FaultEvent("gust", 1.0, 1.0, force=(5.0, 0, 0)), FaultEvent("payload", 1.0, 2.0, mass=3.0))
    )
    inj.advance(1.0)
    f, m = inj.wrench()
    assert f[0] == 5.0 and not m.any() and inj.payload_change() == 3.0
    assert inj.payload_change() == 0.0
    inj.advance(3.5)
    assert not inj.wrench()[0].any() and inj.payload_change() == -3.0


_finite = st.floats(min_value=0.0, max_value=1e5, allow_nan=False)
_small = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
_triple = st.tuples(_small, _small, _small)


@st.composite
def _events(draw: st.DrawFn) -> FaultEvent:
    kind = draw(st.sampled_from(sorted(FAULT_KINDS)))
    return FaultEvent(
        kind,
        draw(_finite),
        draw(st.one_of(st.just(math.inf), _finite)),
        rate=draw(st.floats(min_value=0.0, max_value=1.0)),
        direction=draw(st.sampled_from(("tx", "rx", "both"))),
        delay=draw(st.floats(min_value=0.0, max_value=10.0)),
        bias=draw(_triple),
        node=draw(st.sampled_from(FAULT_NODES)),
        offset=draw(_small),
        force=draw(_triple),
        torque=draw(_triple),
        mass=draw(_small),
    )


def _only_own(ev: FaultEvent) -> FaultEvent:
    """The event with the parameters its kind does not take at their defaults."""
    base = FaultEvent(ev.kind, ev.start, ev.duration)
    return replace(base, **{k: getattr(ev, k) for k in FAULT_KINDS[ev.kind]})


@given(st.lists(_events(), max_size=6))
@settings(max_examples=60, deadline=None)
def test_any_script_round_trips(tmp_path_factory: pytest.TempPathFactory, events: list) -> None:  # type: ignore[type-arg]
    want = tuple(_only_own(e) for e in events)
    path = tmp_path_factory.mktemp("s") / "f.toml"
    path.write_text(script_toml(want))
    assert load_fault_script(path) == want


@given(st.text(max_size=200))
@settings(max_examples=100, deadline=None)
def test_any_text_is_a_script_or_one_line_error(
    tmp_path_factory: pytest.TempPathFactory, text: str
) -> None:
    path = tmp_path_factory.mktemp("t") / "f.toml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        load_fault_script(path)
    except PlantError as exc:
        assert "\n" not in str(exc)


def test_a_drive_fault_round_trips_and_each_profile_refuses_the_others_faults(
    tmp_path: Path,
) -> None:
    events = (
        FaultEvent("drive_fault", 2.0, 0.5, node="mass_x", code=0x2310),
        FaultEvent("drive_fault", 3.0, node="arm_j7", code=0),
        FaultEvent("heartbeat_loss", 4.0, 1.0, node="arm_j3"),
    )
    assert load_fault_script(_write(tmp_path, script_toml(events))) == events
    cia402_ids = {"mass_x": 0x703, "arm_j3": 0x707, "arm_j7": 0x70B}
    inj = FaultInjector(events)
    inj.check_profile("cia402", cia402_ids)
    inj.advance(4.5)
    beat, other = (
        can.Message(arbitration_id=i, data=b"\x05", is_extended_id=False) for i in (0x707, 0x703)
    )
    assert inj.tx([beat, other], 0.0) == [other]  # arm_j3's heartbeat is lost, mass_x's is not
    with pytest.raises(PlantError) as err:
        FaultInjector(events).check_profile("pendulum-hil", {"ARM": 0x704})
    assert str(err.value) == "fault[0] (drive_fault): not a fault of the pendulum-hil drive profile"
    dbc = (FaultEvent("heartbeat_loss", 1.0, node="ARM"),)
    with pytest.raises(PlantError, match=r"node ARM is not a drive of the cia402 profile"):
        FaultInjector(dbc).check_profile("cia402", cia402_ids)
    second = (FaultEvent("second_sender", 1.0, node="ARM", offset=0.1),)
    with pytest.raises(PlantError, match="not a fault of the cia402 drive profile"):
        FaultInjector(second).check_profile("cia402", cia402_ids)
