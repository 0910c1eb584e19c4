"""The telemetry snapshot of one cycle: the state, the law's output and the operator's view."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.damping import ControlOutput, DampingController
from controller.robust import RobustDampingController
from description.names import QR, YAW
from hil.daemon.lifecycle import Lifecycle
from hil.daemon.loop_timing import LoopTiming
from hil.daemon.opstate import arm_error, safe_to_manipulate, target_phase, yaw_error
from hil.daemon.telemetry.snapshot import CycleSnapshot

Vector = NDArray[np.float64]


def cycle_snapshot(
    t: float,
    qs: tuple[Vector, Vector] | None,
    out: ControlOutput | None,
    u: Vector,
    controller: DampingController,
    lifecycle: Lifecycle,
    timing: LoopTiming,
    extra: dict[str, Any],
) -> CycleSnapshot:
    """The cycle at controller time `t` [s], as telemetry sees it.

    Parameters
    ----------
    t
        Controller time [s].
    qs
        The cycle's (q, qdot) (12,) each (its own arrays, made for this cycle: handed over
        without a copy), None when incomplete.
    out
        The law's output (None when the law did not run).
    u
        The command sent (10,) [N m, N].
    controller, lifecycle, timing
        The law (targets, estimates), the daemon's state, the loop's timing.
    extra
        Further snapshot fields (the online identifier's).
    """
    q, qdot = qs if qs is not None else (np.full(12, np.nan), np.full(12, np.nan))
    tg = controller.targets
    return CycleSnapshot(
        t=t,
        cycle=timing.cycles,
        state=lifecycle.state.value,
        law=controller.law.name,
        q=q,
        qdot=qdot,
        xc=out.xc.copy() if out is not None else np.full(2, np.nan),
        xc_dot=out.xc_dot.copy() if out is not None else np.full(2, np.nan),
        y_ddot_ref=out.y_ddot_ref.copy() if out is not None else np.zeros(10),
        u=u.copy(),
        gamma_des=tg.gamma_des,
        qr_des=tg.qr_des.copy(),
        qm_star=tg.qm_star.copy(),
        period=timing.period_measured,
        compute_time=timing.compute_time,
        overruns=timing.overruns,
        deadline_misses=timing.deadline_misses,
        faults=lifecycle.faults,
        **operator_state(controller, lifecycle, q),
        **extra,
    )


def operator_state(
    controller: DampingController, lifecycle: Lifecycle, q: Vector
) -> dict[str, Any]:
    """The motion phases, "safe to manipulate" and the law's estimates at configuration `q`
    (12,), as the `CycleSnapshot` fields of those names (`hil.daemon.opstate`)."""
    out: dict[str, Any] = {}
    move: tuple[float, float] | None = None
    settled = False
    if isinstance(controller, RobustDampingController):
        d = controller.diagnostics()
        move = controller.move_progress()
        settled = not d.damping and not d.swing_mode and not d.arm_swing
        out.update(
            law_balance_offset=d.balance_offset,
            law_balancing_point=d.qm_star,
            law_swing_amplitude=float(np.hypot(*d.swing_amplitude)),
            law_swing_floor=float(np.hypot(*d.swing_floor)),
            law_damping=d.damping,
            law_swing_mode=d.swing_mode,
            law_carried_mass=d.carried_mass,
        )
        if controller.schedule is not None:
            out.update(law_schedule_wire=list(controller.schedule.flown_wire()))
        if controller.arm_swing is not None:
            out.update(
                law_arm_swing=d.arm_swing,
                law_arm_swing_share=d.arm_swing_share,
                law_arm_swing_allowed=d.arm_swing_allowed,
            )
    tg = controller.targets
    yaw = target_phase(yaw_error(float(q[YAW]), tg.gamma_des), move, settled)
    arm = target_phase(arm_error(q[QR], tg.qr_des), move, settled)
    out.update(
        yaw_phase=yaw.phase,
        yaw_progress=yaw.progress,
        yaw_time_left=yaw.time_left,
        arm_phase=arm.phase,
        arm_progress=arm.progress,
        arm_time_left=arm.time_left,
        safe_to_manipulate=safe_to_manipulate(lifecycle.state.value, lifecycle.faults, yaw, arm),
    )
    return out
