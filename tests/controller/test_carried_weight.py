"""The disturbance observers (arm, masses), the weight the arm's reveals and the filter the
masses follow."""

from __future__ import annotations

import numpy as np
import pytest

from controller.carried_weight import DisturbanceObserver, ShiftFollower, carried_weight
from controller.dynamics import PlatformDynamics
from controller.equilibrium import equilibrium_state
from controller.robust import RobustDampingController
from description.names import QM, QR
from description.params import SystemParams
from hil.config import DEFAULT_LAW_GAINS, Config, config_from_mapping
from hil.daemon.factory import build_controller

PAPER_QR = np.array([np.pi / 4, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0])


def test_the_observer_learns_a_constant_extra_acceleration_in_its_time_constant() -> None:
    """Each joint accelerates by what the law asks (minus the estimate) plus d: d_hat -> d."""
    obs = DisturbanceObserver(tau=0.1)
    d = np.array([0.5, -2.0, 0.0, 1.0, 0.0, 0.0, 3.0])  # [rad/s^2]
    v = np.zeros(7)
    obs.start(v)
    dt, history = 0.005, []
    for _ in range(200):  # 1 s
        d_hat = obs.estimate(v)
        a_cmd = -d_hat  # the law takes the estimate out of the reference
        obs.xi += dt * obs.derivative(a_cmd, d_hat)
        v = v + dt * (a_cmd + d)
        history.append(d_hat)
    h = np.array(history)
    # first order: 63 % after tau (within the step's discretization), 99 % after 5 tau
    np.testing.assert_allclose(h[19], 0.63 * d, atol=0.03 * np.abs(d).max())
    np.testing.assert_allclose(h[100], d, atol=0.01 * np.abs(d).max())
    # and the joint stops accelerating: the rate stays where the transient left it
    assert np.abs(v).max() < 0.1 * 3.0 + 1e-9


def test_a_vertical_force_at_the_flange_reads_as_its_mass() -> None:
    """d = (M^-1 J_z^T F_z)_r for a weight F_z = -m g is read back as m, shifting the CoM by
    m r / (M + m) towards the flange in the platform's frame."""
    dyn = PlatformDynamics(SystemParams())
    q = equilibrium_state(np.array([-0.4, 0.4]), PAPER_QR, 0.0)
    dyn.compute(q, np.zeros(12))
    r, J_z = dyn.flange(q)
    m = 1.3
    d = dyn.solve_mass(J_z * (-m * dyn.params.gravity))[QR]
    mass, shift = carried_weight(dyn, q, d)
    assert mass == pytest.approx(m, rel=1e-9)
    total = dyn.params.total_mass
    np.testing.assert_allclose(shift, m * r[:2] / (total + m), rtol=1e-9)
    # the flange is 0.5-1 m out from the CoM at this pose: about a centimetre per kilogram
    assert 0.005 < float(np.hypot(*shift)) / m < 0.02


def test_the_lever_does_not_turn_with_the_tilt() -> None:
    dyn = PlatformDynamics(SystemParams())
    q = equilibrium_state(np.array([-0.4, 0.4]), PAPER_QR, 0.0)
    tilted = q.copy()
    tilted[:2] += [0.02, -0.015]
    np.testing.assert_allclose(dyn.flange(tilted)[0], dyn.flange(q)[0], atol=1e-12)


def test_a_pose_that_hides_the_weight_from_the_joints_reads_none() -> None:
    """The arm hanging straight down: no joint lifts the flange, so no weight is seen."""
    dyn = PlatformDynamics(SystemParams())
    q = equilibrium_state(np.array([0.0, 0.0]), np.zeros(7), 0.0)
    dyn.compute(q, np.zeros(12))
    mass, shift = carried_weight(dyn, q, np.full(7, 0.3))
    assert mass == 0.0
    np.testing.assert_array_equal(shift, np.zeros(2))


def test_the_balancing_point_follows_a_step_without_overshoot() -> None:
    f = ShiftFollower(omega=3.0)
    target = np.array([0.06, -0.06])
    dt, xs = 0.005, []
    for _ in range(600):  # 3 s
        a = f.acceleration(target)
        f.z += dt * np.stack([f.z[1], a])
        xs.append(f.z[0].copy())
    x = np.array(xs)
    assert np.all(np.abs(x) <= np.abs(target) + 1e-12)  # critically damped: no overshoot
    # within 5 % by 4.74 / omega = 1.6 s
    np.testing.assert_allclose(x[int(1.6 / dt)], target, atol=0.05 * 0.06)


def test_the_law_holds_the_weight_while_the_arm_is_moved_on_purpose() -> None:
    """During a shaped move the model's inertia errors look like weight: the estimate holds;
    once the move is over the same disturbance reads as a weight."""
    law = build_controller(Config())
    assert isinstance(law, RobustDampingController) and law.arm_observer is not None
    tg = law.targets
    q = equilibrium_state(tg.qm_star, tg.qr_des, tg.gamma_des)
    qdot = np.zeros(12)
    dyn = law.dynamics
    dyn.compute(q, qdot)
    # the observer's state for the arm pulled as by 1 kg at the flange: d_hat = -xi / tau
    pull = dyn.solve_mass(dyn.flange(q)[1] * -dyn.params.gravity)[QR]
    law.update(0.0, 0.005, q, qdot)
    law.set_targets(law.targets_for(tg.qr_des + 0.05, tg.gamma_des))
    assert law.move_progress()[1] > 0.0
    law.arm_observer.xi[:] = -law.arm_observer.tau * pull
    law.update(0.005, 0.005, q, qdot)
    assert law.diagnostics().carried_mass == 0.0  # held at what it was before the move
    end = 0.005 + law.move_progress()[1] + 0.01
    law.update(end, 0.005, q, qdot)  # the gap restarts the observer: set it again
    law.arm_observer.xi[:] = -law.arm_observer.tau * pull
    law.update(end + 0.005, 0.005, q, qdot)
    assert law.move_progress()[1] == 0.0
    assert law.diagnostics().carried_mass == pytest.approx(1.0, rel=0.1)


def test_the_masses_observer_takes_its_estimate_out_and_replaces_their_integral() -> None:
    """With ``mass_dob_tau`` the masses' reference acceleration is the same law's less ``d_hat``
    (the law at rest, away from the rails' guard), and their integral neither acts nor learns."""
    gains = dict(DEFAULT_LAW_GAINS["robust"])
    with_obs = build_controller(config_from_mapping({"gains": {"robust": gains}}))
    without = build_controller(
        config_from_mapping({"gains": {"robust": {**gains, "mass_dob_tau": 0.0}}})
    )
    assert isinstance(with_obs, RobustDampingController) and with_obs.mass_observer is not None
    assert isinstance(without, RobustDampingController) and without.mass_observer is None
    tg = with_obs.targets
    q = equilibrium_state(tg.qm_star + 0.01, tg.qr_des, tg.gamma_des)  # 1 cm off: e integrates
    qdot = np.zeros(12)
    qdot[QM] = [0.002, -0.001]
    d_hat = np.array([0.03, -0.02])  # [m/s^2]: the rails pull the masses by this
    z = with_obs.state_vector()
    z[33:35] = qdot[QM] - with_obs.mass_observer.tau * d_hat
    with_obs.set_state_vector(z)
    out_obs, dz = with_obs.evaluate(q, qdot)
    out, dz_without = without.evaluate(q, qdot)
    np.testing.assert_allclose(out_obs.y_ddot_ref[1:3], out.y_ddot_ref[1:3] - d_hat, atol=1e-12)
    assert np.all(dz[9:11] == 0.0) and np.all(dz_without[9:11] != 0.0)  # the masses' integral
    assert with_obs.learned_torque()[1:3] @ d_hat < 0.0  # a hold keeps the observer's share
