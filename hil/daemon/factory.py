"""Builds the controller described by a `Config` (shared by simulate, tune and the daemon)."""

from __future__ import annotations

import numpy as np

from controller.damping import DampingController, OutputGains, Targets
from controller.dynamics import PlatformDynamics
from controller.equilibrium import equilibrium_state
from controller.errors import ControllerError
from controller.gain_schedule import GainSchedule
from controller.rail_guard import RailGuard
from controller.registry import make_law
from controller.robust import RobustDampingController, RobustLaw
from hil.config import Config
from hil.errors import ConfigError


def output_gains(cfg: Config) -> OutputGains:
    """The yaw and arm PD gains of `cfg`."""
    g = cfg.gains
    return OutputGains.from_values(g.D_gamma, g.K_gamma, list(g.D_r), list(g.K_r))


def build_controller(
    cfg: Config,
    law: str | None = None,
    qr_des: np.ndarray | None = None,
    gamma_des: float | None = None,
    dynamics: PlatformDynamics | None = None,
) -> DampingController:
    """The controller for `cfg` (law and targets overridable), with q_m* solved on its model.

    Raises
    ------
    ConfigError
        For an unknown law, bad gains, or targets outside the joint limits or the rails.
    """
    name = law or cfg.controller.law
    try:
        mass_law = make_law(name, cfg.law_gains.get(name, {}), where=f"gains.{name}")
        dyn = dynamics or PlatformDynamics(cfg.model)
        qr = np.asarray(cfg.controller.qr_des if qr_des is None else qr_des, dtype=float)
        gamma = cfg.controller.gamma_des if gamma_des is None else gamma_des
        guard = (
            RailGuard(
                travel=dyn.params.rail_travel,
                margin=cfg.controller.rail_margin_m,
                brake=cfg.controller.rail_brake_m_s2,
            )
            if cfg.controller.rail_guard
            else None
        )
        placeholder = Targets(gamma_des=0.0, qr_des=np.asarray(qr), qm_star=np.zeros(2))
        ctrl: DampingController
        if isinstance(mass_law, RobustLaw):
            ctrl = RobustDampingController(
                dyn,
                mass_law,
                output_gains(cfg),
                placeholder,
                rail_guard=guard,
                sample_period=cfg.period,
                arm_swing=cfg.arm_swing.settings(),
            )
        else:
            ctrl = DampingController(
                dyn,
                mass_law,
                output_gains(cfg),
                placeholder,
                use_com_form=cfg.controller.use_com_form,
                rail_guard=guard,
            )
        ctrl.set_targets(ctrl.targets_for(qr, gamma))
        if isinstance(ctrl, RobustDampingController):
            ctrl.schedule = gain_schedule(cfg, ctrl)
    except ControllerError as exc:
        raise ConfigError(str(exc)) from None
    return ctrl


def gain_schedule(cfg: Config, ctrl: RobustDampingController) -> GainSchedule | None:
    """The robust law's gain schedule on the identified wire (`controller.gain_schedule`), or
    None where it cannot fly: ``[schedule]`` off, no entries, or no identifier to feed it
    (``[identification]`` off)."""
    if not (cfg.schedule.enabled and cfg.schedule.entries and cfg.identification.enabled):
        return None
    from controller.robust_tuning import UncertaintySet

    box = UncertaintySet()  # the box the law's own gains are chosen for (docs/control.md)
    # what the identified wire cannot tell from the masses, as well as they are known
    known = UncertaintySet(relative=cfg.schedule.masses_known)
    tg = ctrl.targets
    q_eq = equilibrium_state(tg.qm_star, tg.qr_des, tg.gamma_des)
    model = ctrl.dynamics.params
    return GainSchedule(
        cfg.schedule.settings(prior=(box.wire_bound(-1.0), box.wire_bound(1.0))),
        model_wire=model.wire_length,
        margin=known.com_depth_margin(model, q_eq) + known.identifier_bias(model),
        box_gains=cfg.law_gains["robust"],
    )
