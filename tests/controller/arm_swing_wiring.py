"""A temporary wiring of `ArmSwingDamper` into the robust law, for the offline tests.

`ArmAssisted` is the robust controller with the damper's references in place of the law's arm
references ``ref[3:]`` before the PFL, and the damper advanced beside the law's swing estimate;
`install` makes `hil.simulate.run_closed_loop` build it. The arm's integral is frozen while
the damper's share is above zero (the joints are moved on purpose).
"""

from __future__ import annotations

from typing import Any

import numpy as np

import controller.robust as robust_module
from controller.arm_damping import ArmSwingConfig, ArmSwingDamper, arm_coupling
from controller.pfl import pfl_input
from controller.robust import RobustDampingController
from description.names import QR, YAW

_ARM_Y = slice(3, 10)  # the arm's entries of y = [gamma, q_m, q_r]


class ArmAssisted(RobustDampingController):
    arm_damper: ArmSwingDamper
    manipulating: bool = False

    def _command(self, q: Any, qdot: Any) -> Any:
        damper = self.arm_damper

        def pfl_with_arm(terms: Any, ref: Any, work: Any, nle: Any) -> Any:
            ref[_ARM_Y] = damper.reference(
                ref[_ARM_Y],
                q[QR],
                qdot[QR],
                self._final_out[1:],
                self.swing_estimate.h,
                float(q[YAW]),
                arm_coupling(terms),
            )
            return pfl_input(terms, ref, work, nle)

        setattr(robust_module, "pfl_input", pfl_with_arm)  # noqa: B010 (the module's global)
        try:
            out, step = super()._command(q, qdot)
        finally:
            setattr(robust_module, "pfl_input", pfl_input)  # noqa: B010
        if damper.share > 0.0:
            step.d_int[_ARM_Y] = 0.0
        return out, step

    def _advance(self, period: float, step: Any) -> None:
        super()._advance(period, step)
        self.arm_damper.advance(period, self.swing_estimate.h, self.manipulating)


def install(monkeypatch: Any, config: ArmSwingConfig, made: list[ArmAssisted]) -> None:
    """Make `run_closed_loop` build `ArmAssisted` with `config`; each one built goes to `made`."""
    import hil.simulate
    from hil.factory import build_controller

    def build(cfg: Any, law: Any = None, qr: Any = None, gamma: Any = None) -> Any:
        ctrl = build_controller(cfg, law, qr, gamma)
        ctrl.__class__ = ArmAssisted
        assert isinstance(ctrl, ArmAssisted)
        ctrl.arm_damper = ArmSwingDamper(cfg.model, config)
        made.append(ctrl)
        return ctrl

    monkeypatch.setattr(hil.simulate, "build_controller", build)


__all__ = ["ArmAssisted", "install", "np"]
