"""The documented gain procedure: eigenvalues of the closed loop linearized at the equilibrium."""

from __future__ import annotations

import numpy as np
import pytest

from controller.registry import make_law
from controller.tuning import (
    closed_loop_matrix,
    default_output_gains,
    linearized_rate,
    phi_pole_placement,
    slowest_modes,
    tune_proposed,
)
from hil.config import Config
from hil.daemon.factory import build_controller, output_gains


@pytest.fixture(scope="module")
def ctrl():  # type: ignore[no-untyped-def]
    return build_controller(Config(), law="proposed")


def test_default_gains_give_the_paper_behaviours_in_the_linearization(ctrl) -> None:  # type: ignore[no-untyped-def]
    cfg = Config()
    dyn, tg, og = ctrl.dynamics, ctrl.targets, output_gains(cfg)
    rates = {
        law: linearized_rate(dyn, make_law(law, cfg.law_gains[law]), og, tg)
        for law in cfg.law_gains
    }
    # proposed: exponentially stable, slowest decay about 0.25 1/s (settles in ~20-30 s).
    assert rates["proposed"] > 0.24
    # pfl: an undamped pair near the pendulum frequency (~1 rad/s): the masses swing forever.
    modes = slowest_modes(
        closed_loop_matrix(type(ctrl)(dyn, make_law("pfl", cfg.law_gains["pfl"]), og, tg)), 2
    )
    assert abs(modes[0].real) < 1e-4 and abs(abs(modes[0].imag) - 1.0) < 0.05
    # com-only: a zero eigenvalue (a continuum of equilibria: q_m drifts with x_c = 0).
    assert abs(rates["com-only"]) < 1e-3
    # pfl-pd: the masses' pair decays with a time constant of hours: no practical convergence.
    assert 0 <= rates["pfl-pd"] < 1e-3


def test_tuner_reproduces_the_default_proposed_gains(ctrl) -> None:  # type: ignore[no-untyped-def]
    cfg = Config()
    og = default_output_gains()
    res = tune_proposed(ctrl.dynamics, ctrl.targets, og)
    default_rate = linearized_rate(
        ctrl.dynamics, make_law("proposed", cfg.law_gains["proposed"]), og, ctrl.targets
    )
    assert res.rate == pytest.approx(0.2555, abs=0.005)
    # The rounded defaults keep the optimum's decay within 2 %.
    assert default_rate > 0.98 * res.rate
    g = res.gains
    assert min(g["D_c"], g["K_c"]) >= 10 * max(g["D_m"], g["K_m"]) * 0.999
    for name, value in cfg.law_gains["proposed"].items():
        assert value == pytest.approx(g[name], rel=0.05), name


def test_phi_pole_placement_uses_the_platform_inertia(ctrl) -> None:  # type: ignore[no-untyped-def]
    g = phi_pole_placement(ctrl.dynamics, ctrl.targets, omega=1.0, zeta=0.7)
    assert g["K_phi"][0] == pytest.approx(4527.6, rel=1e-3)
    assert g["D_phi"][0] == pytest.approx(1.4 * 4527.6, rel=1e-3)
    assert np.allclose(Config().law_gains["pfl"]["K_phi"], g["K_phi"][0], rtol=0.01)
