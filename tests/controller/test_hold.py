"""The hold keeps what the law learned: on a plant heavier than the model it does not sag."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from controller.dynamics import PlatformDynamics
from controller.equilibrium import equilibrium_state
from controller.errors import ControllerError
from controller.hold import GravityHold
from controller.robust import RobustDampingController
from description.params import SystemParams
from hil.config import Config
from hil.daemon.factory import build_controller
from sim_bridge.plant import MujocoPlant

Q0 = np.array([0.0, 0.0, 0.0, 0.3, -0.3, np.pi / 4, np.pi / 2, 0, 0, 0, 0, 0])


def _heavy_arm() -> SystemParams:
    p = SystemParams()
    # the demo's plant: 4 % more arm than the model (0.6 kg)
    return msgspec.structs.replace(p, arm_link_masses=tuple(1.04 * m for m in p.arm_link_masses))


def _held_drift(feedforward: np.ndarray | None) -> float:
    """Largest arm excursion [rad] over 1 s of the hold on the heavier plant."""
    model = SystemParams()
    plant = MujocoPlant(_heavy_arm())
    plant.reset(Q0)
    hold = GravityHold(PlatformDynamics(model), plant.actuator_limits())
    hold.capture(Q0, feedforward)
    worst = 0.0
    for _ in range(200):
        plant.apply(hold.update(plant.q(), plant.qdot()))
        plant.step(5)
        worst = max(worst, float(np.max(np.abs(plant.q()[5:] - Q0[5:]))))
    return worst


def test_the_learned_gravity_error_keeps_the_arm_where_it_was() -> None:
    # What a law that has learned the error hands over: the plant's gravity minus the model's.
    plant, dyn = MujocoPlant(_heavy_arm()), PlatformDynamics(SystemParams())
    plant.reset(Q0)
    error = np.zeros(10)
    error[3:] = plant.bias_forces()[5:] - dyn.gravity(Q0)[5:]
    assert np.max(np.abs(error)) > 1.0  # joint 2 carries ~2 N m more than the model says
    sag, held = _held_drift(None), _held_drift(error)
    print(f"\nheavier arm, 1 s of hold: {sag * 1e3:.2f} mrad, learned error kept {held * 1e3:.2f}")
    assert sag > 0.01  # the model's gravity alone: measured 23 mrad
    assert held < 1e-4  # with what the law learned: measured 0.03 mrad


def test_the_feedforward_is_checked_and_forgotten_on_release() -> None:
    hold = GravityHold(PlatformDynamics(SystemParams()), np.full(10, 100.0))
    with pytest.raises(ControllerError):
        hold.capture(Q0, np.full(10, np.nan))
    with pytest.raises(ControllerError):
        hold.capture(Q0, np.zeros(3))
    hold.capture(Q0, np.arange(10.0))
    assert hold.feedforward[9] == 9.0
    hold.release()
    assert not hold.feedforward.any()


def test_the_robust_law_hands_over_its_integral_as_a_torque_within_its_limit() -> None:
    law = build_controller(Config())
    assert isinstance(law, RobustDampingController)
    assert not law.learned_torque().any()  # nothing learned yet
    law.integral[0] = 1e-3  # [rad s] of yaw's error
    u = law.learned_torque()
    assert u[0] == pytest.approx(law._int_gain[0] * 1e-3) and u[0] < 0.0  # against the error
    assert np.count_nonzero(u) == 1
    law.integral[0] = 1e3  # far beyond what the integral may command
    assert law.learned_torque()[0] == pytest.approx(-law.robust.integral_limit * law.limits[0])


def test_the_robust_law_hands_over_what_its_arm_observer_learned() -> None:
    """The arm's share is the disturbance observer's (its integral is off): what the hold
    keeps is what the observer's estimate added to the law's command, joint coupling and all."""
    law = build_controller(Config())
    assert isinstance(law, RobustDampingController) and law.arm_observer is not None
    tg = law.targets
    q = equilibrium_state(tg.qm_star, tg.qr_des, tg.gamma_des)
    qdot = np.zeros(12)
    law.update(0.0, 0.005, q, qdot)
    law.arm_observer.xi[:] = 0.0
    without = law.evaluate(q, qdot)[0].u_raw
    law.arm_observer.xi[1] = 0.02  # the model expected joint 2 faster than it turned: pulled
    pulled = law.evaluate(q, qdot)[0].u_raw
    u = law.learned_torque()
    # the integrals learned next to nothing in one step: the hand-over is the observer's
    np.testing.assert_allclose(u, pulled - without, atol=1e-6)
    assert u[4] > 0.5  # joint 2 (y index 4): 0.84 N m against the pull
    assert np.abs(u[[3, 5, 6]]).max() > 0.01  # the coupling reaches the other joints
