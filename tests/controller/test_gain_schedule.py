"""The robust law's gain schedule on the identified wire: each entry proven on its own box, the
selection (narrowest entry holding the interval, dwell before tightening, at once when the
interval leaves), bumpless switches, and a flight on a plant the model does not know."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from msgspec.structs import replace

from controller.gain_schedule import (
    DEFAULT_ENTRIES,
    GainSchedule,
    ScheduleConfig,
    ScheduleEntry,
)
from controller.robust import RobustDampingController
from controller.robust_tuning import UncertaintySet, analyse_over
from hil.config import config_from_mapping
from hil.daemon.factory import build_controller

WIRE = 10.0
DEFAULT_GAINS = dict(config_from_mapping({}).law_gains["robust"])


def _build_with(gains: Mapping[str, Any]) -> RobustDampingController:
    """The default controller with the robust law's `gains`."""
    cfg = config_from_mapping({})
    ctrl = build_controller(replace(cfg, law_gains={**cfg.law_gains, "robust": dict(gains)}))
    assert isinstance(ctrl, RobustDampingController)
    return ctrl


def _schedule(dwell: float = 10.0, margin: float = 0.003) -> GainSchedule:
    return GainSchedule(
        ScheduleConfig(entries=DEFAULT_ENTRIES, dwell=dwell),
        model_wire=WIRE,
        margin=margin,
        box_gains={"D": 1.0},
    )


@pytest.mark.parametrize("entry", DEFAULT_ENTRIES, ids=lambda e: f"wire{e.wire}")
def test_each_entry_is_stable_on_its_own_box(entry: ScheduleEntry) -> None:
    """The schedule's guarantee: an entry's gains hold on every plant of its box (its wire
    interval, every other parameter at +-10 %, rails and mount +-1 cm, 20 ms of latency)."""
    box = UncertaintySet(wire=entry.wire)
    cases = box.corners(_build_with(DEFAULT_GAINS).dynamics.params)
    report = analyse_over(_build_with, {**DEFAULT_GAINS, **entry.gains}, cases)
    rates = {a.case.name: round(a.rate, 4) for a in report.analyses}
    assert report.worst_rate > 0.005, rates  # 0.0128-0.0139 1/s worst (a combined corner)
    assert report.worst_jitter < 0.01  # < 1 cm of mass RMS per mrad of IMU noise


def test_the_narrow_entry_does_not_hold_on_the_whole_box() -> None:
    """Why the interval matters: on the +-10 % box the +-5 % entry's gains move the masses by
    more than the box's gains are held to per mrad of IMU noise (12.3 mm on combined+; within
    its interval 5.5 mm)."""
    entry = next(e for e in DEFAULT_ENTRIES if e.wire == (-0.05, 0.05))
    cases = UncertaintySet().corners(_build_with(DEFAULT_GAINS).dynamics.params)
    report = analyse_over(_build_with, {**DEFAULT_GAINS, **entry.gains}, cases)
    assert report.worst_jitter > 0.011
    noisiest = max(report.analyses, key=lambda a: a.mass_jitter_per_mrad)
    assert noisiest.case.name == "combined+"


def test_a_loose_estimate_keeps_the_box_gains() -> None:
    s = _schedule()
    for t in np.arange(0.0, 60.0, 0.1):
        assert not s.follow(float(t), 10.0, 0.5)  # +-15 % at 3 sigma: no entry holds it
    assert s.active is None
    assert s.gains() == {"D": 1.0}


def test_a_tight_estimate_takes_the_narrowest_entry_after_the_dwell() -> None:
    s = _schedule(dwell=10.0)
    changes = [t for t in np.arange(0.0, 30.0, 0.1) if s.follow(float(t), 10.05, 0.1)]
    assert len(changes) == 1
    assert changes[0] == pytest.approx(10.0, abs=0.11)
    e = DEFAULT_ENTRIES[s.active]  # type: ignore[index]
    assert e.wire == (-0.05, 0.05)
    lo, hi = s.interval  # type: ignore[misc]
    assert lo == pytest.approx(0.005 - 0.03 - 0.003) and hi == pytest.approx(0.005 + 0.033)
    assert s.gains()["K_c"] == e.gains["K_c"] and s.gains()["D"] == e.gains["D"]


def test_the_interval_stops_at_the_box() -> None:
    """A wire identified at the box's bound: the interval is cut there (the box is the prior),
    so the entry that ends at the bound holds it."""
    s = _schedule(dwell=0.0)
    assert s.follow(0.0, 9.0, 0.1)
    assert s.interval[0] == -0.1  # type: ignore[index]
    assert DEFAULT_ENTRIES[s.active].wire[0] == -0.1  # type: ignore[index]


def test_an_entry_is_left_at_once_when_the_interval_leaves_it() -> None:
    s = _schedule(dwell=5.0)
    for t in np.arange(0.0, 6.0, 0.1):
        s.follow(float(t), 10.0, 0.05)
    assert DEFAULT_ENTRIES[s.active].wire == (-0.05, 0.05)  # type: ignore[index]
    assert s.follow(6.0, 9.3, 0.05)  # the estimate moved: -7 % does not fit +-5 %
    assert DEFAULT_ENTRIES[s.active].wire[0] <= -0.085  # type: ignore[index]
    assert s.follow(6.1, 10.0, 0.6)  # and loosened: back to the box's gains at once
    assert s.active is None
    assert s.switches == 3


@pytest.mark.parametrize("bad", [(float("nan"), 0.1), (10.0, float("inf")), (10.0, -1.0)])
def test_a_bad_estimate_changes_nothing(bad: tuple[float, float]) -> None:
    s = _schedule(dwell=0.0)
    s.follow(0.0, 10.0, 0.05)
    before = s.active
    assert not s.follow(1.0, *bad)
    assert s.active == before


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(8.0, 12.0), st.floats(0.0, 1.0)),
        min_size=1,
        max_size=60,
    )
)
def test_the_flown_entry_always_holds_the_latest_interval(
    estimates: list[tuple[float, float]],
) -> None:
    s = _schedule(dwell=2.0)
    for k, (wire, sigma) in enumerate(estimates):
        s.follow(0.5 * k, wire, sigma)
        if s.active is not None:
            assert DEFAULT_ENTRIES[s.active].contains(*s.interval)  # type: ignore[misc]


def test_a_switch_is_bumpless() -> None:
    """The integrals' effort is the same just before and after the gains change."""
    ctrl = _build_with(DEFAULT_GAINS)
    ctrl.integral[:] = np.linspace(-0.2, 0.3, ctrl.integral.size)
    before = ctrl._int_gain * ctrl.integral
    entry = DEFAULT_ENTRIES[0]
    ctrl.use_gains({**DEFAULT_GAINS, **entry.gains})
    assert not np.allclose(ctrl._K_i, 0)
    np.testing.assert_allclose(ctrl._int_gain * ctrl.integral, before, rtol=1e-12, atol=1e-15)
    assert ctrl.law.gains()["K_c"] == [entry.gains["K_c"]] * 2


def test_the_factory_builds_a_schedule_only_where_the_identifier_feeds_it() -> None:
    off = build_controller(config_from_mapping({}))
    assert isinstance(off, RobustDampingController) and off.schedule is None
    on = build_controller(config_from_mapping({"identification": {"enabled": True}}))
    assert isinstance(on, RobustDampingController) and on.schedule is not None
    disabled = build_controller(
        config_from_mapping({"identification": {"enabled": True}, "schedule": {"enabled": False}})
    )
    assert disabled.schedule is None  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("known", "low", "high", "flies"),
    [
        # unweighed (the box's 10 %): the masses alone can bias the identified wire by 15 %
        (0.10, 0.14, 0.16, False),
        (0.02, 0.025, 0.032, True),
        (0.01, 0.012, 0.017, True),
    ],
)
def test_the_margin_is_what_the_masses_can_hide(
    known: float, low: float, high: float, flies: bool
) -> None:
    cfg = config_from_mapping(
        {"identification": {"enabled": True}, "schedule": {"masses_known": known}}
    )
    ctrl = build_controller(cfg)
    assert isinstance(ctrl, RobustDampingController) and ctrl.schedule is not None
    assert low < ctrl.schedule.margin < high
    assert ctrl.schedule.can_fly() is flies


@pytest.mark.parametrize(
    ("plant", "identified"),
    [
        # the identified wire of single-parameter plants (10 m wire; the paper's scenario, 60 s,
        # IMU 1 mrad and 2 mrad/s; docs/control.md): the bias the margin must cover
        ({"arm_link_masses": 0.9}, 10.717),
        ({"arm_link_masses": 1.1}, 9.505),
    ],
)
def test_the_identifier_bias_bound_covers_the_measured_bias(
    plant: dict[str, float], identified: float
) -> None:
    """`UncertaintySet.identifier_bias` over a box that holds one of these plants bounds its
    measured error, and is within 1.1 % of the wire of it."""
    from controller.robust_tuning import UncertaintySet
    from description.params import SystemParams

    ((_, factor),) = plant.items()
    bound = UncertaintySet(relative=abs(factor - 1.0)).identifier_bias(SystemParams())
    error = abs(identified / 10.0 - 1.0)
    # the bound is for the box's worst corner (the rest of the mass against the arm as well)
    assert error <= bound
    assert bound - error < 0.11


def test_a_weight_at_the_flange_flies_the_box_gains() -> None:
    cfg = config_from_mapping(
        {"identification": {"enabled": True}, "schedule": {"masses_known": 0.01, "dwell_s": 0.0}}
    )
    ctrl = build_controller(cfg)
    assert isinstance(ctrl, RobustDampingController) and ctrl.schedule is not None
    assert ctrl.identified(0.0, 10.0, 0.02)
    assert ctrl.schedule.active is not None
    ctrl._carried = 1.0  # what the arm's disturbance observer reads with 1 kg at the flange
    assert ctrl.carrying
    assert ctrl.identified(0.1, 10.0, 0.02)  # back to the box's gains
    assert ctrl.schedule.active is None
    assert ctrl.law.gains()["K_c"] == [DEFAULT_GAINS["K_c"]] * 2
    assert not ctrl.identified(0.2, 10.0, 0.02)  # and the estimate is not taken meanwhile


def test_an_estimate_cut_to_nothing_by_the_box_holds_no_entry() -> None:
    s = _schedule(dwell=0.0)
    assert s.follow(0.0, 9.0, 0.01)
    assert s.active is not None
    assert s.follow(1.0, 8.0, 0.01)  # 20 % short: outside the box the gains are proven on
    assert s.active is None


def test_a_weighed_platform_flies_the_entry_of_its_short_wire() -> None:
    """Offline, the paper's scenario on a 10 % shorter wire than the model's, its masses known
    to 1 %: the identifier's estimate takes the schedule to the entry that holds -10 % (at
    14.3 s; the platform settles at 17.8 s either way), once."""
    from hil.desk.simulate import Scenario, run_closed_loop

    cfg = config_from_mapping(
        {
            "model": {"plant": {"wire_length": 9.0}},
            "identification": {"enabled": True},
            "schedule": {"masses_known": 0.01},
        }
    )
    qr = (np.pi / 4, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0)
    run = run_closed_loop(cfg, "robust", Scenario(22.0, 0.0, qr, 0.0, 0.0))
    d = run.diagnostics
    assert d is not None
    assert d.schedule_switches == 1
    assert DEFAULT_ENTRIES[d.schedule_entry].wire == (-0.10, 0.0)
    assert run.gains["K_c"] == [DEFAULT_ENTRIES[0].gains["K_c"]] * 2
    tilt = run.log.stack(["alpha", "beta"])[run.log.t > 17.0]
    assert np.abs(tilt).max() < 1e-3  # level: 0.2 mrad
