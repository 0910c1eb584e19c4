"""The daemon's commander: the faults of a cycle (assess) and what to do about them (react)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from controller.damping import ControlOutput, DampingController
from controller.errors import ControllerError
from controller.hold import GravityHold
from controller.robust import RobustDampingController
from hil.config import SafetyConfig
from hil.daemon.decision import classify, inputs_view, reaction_for
from hil.daemon.lifecycle import State
from hil.daemon.policy import PLANT_LOST, FaultEpisode, PolicyLimits, Reaction
from hil.daemon.safety import SafetyLimits, SafetyMonitor
from hil.daemon.sensors import SensorView

log = logging.getLogger("hil.daemon")

Vector = NDArray[np.float64]


class OperatorStop(Protocol):
    """What the commander needs of the operator's commands (`CommandHandler`)."""

    @property
    def stop_requested(self) -> bool: ...

    @property
    def estop_before_stop(self) -> bool: ...

    def stop_echo(self, now: float) -> bool: ...


class DriveFaults(Protocol):
    """What the commander needs of the drive profile (`hil.daemon.sensors.SensorHub`)."""

    def drive_faults(self, now: float) -> list[str]: ...


@dataclass(frozen=True)
class Action:
    """What one cycle sends, and the state it leaves the daemon in.

    Attributes
    ----------
    u
        The command (10,) [N m, N].
    enable
        Whether the drives are enabled (False: disabled zeros, the drives brake).
    out
        The law's output when the law ran (None otherwise).
    state, faults
        The lifecycle's state and faults after the cycle.
    fresh
        The law ran on fresh inputs (not bridged).
    """

    u: Vector
    enable: bool
    out: ControlOutput | None
    state: State
    faults: tuple[str, ...]
    fresh: bool = False


def safety_limits(s: SafetyConfig) -> SafetyLimits:
    """The safety rules' limits from ``[safety]``."""
    return SafetyLimits(
        imu_timeout_s=s.imu_timeout_s,
        feedback_timeout_s=s.feedback_timeout_s,
        node_heartbeat_timeout_s=s.node_heartbeat_timeout_s,
        max_tilt_rad=s.max_tilt_rad,
        imu_frozen_samples=s.imu_frozen_samples,
        fault_hold_s=s.fault_hold_s,
        max_recoveries=s.max_recoveries,
        recovery_window_s=s.recovery_window_s,
    )


class Commander:
    """Assesses each cycle's inputs (`assess`) and runs the reaction they call for (`react`):
    the law, the law on held inputs, the gravity-compensated hold, or the brakes.

    Parameters
    ----------
    safety
        The ``[safety]`` settings.
    controller
        The law.
    operator
        The operator's stop and resume.
    drives
        Names the drive profile's own faults.

    Attributes
    ----------
    controller_error
        The law's last failure while it lasts (the fault ``controller_error``), else None.
    plant_lost
        Lockstep: no new sample from the plant (the fault ``plant_lost``).
    """

    def __init__(
        self,
        safety: SafetyConfig,
        controller: DampingController,
        operator: OperatorStop,
        drives: DriveFaults,
    ) -> None:
        s = safety
        self.controller = controller
        self.safety = SafetyMonitor(safety_limits(s))
        self.policy = PolicyLimits(bridge_s=s.bridge_s, hold_timeout_s=s.hold_timeout_s)
        self.hold = GravityHold(
            controller.dynamics,
            controller.limits,
            stiffness=s.hold_stiffness,
            damping=s.hold_damping,
        )
        self.episode = FaultEpisode()
        self.controller_error: str | None = None
        self.plant_lost = False
        self._operator = operator
        self._drives = drives
        self._error_t = -math.inf  # controller time of the law's last failure [s]
        self._error_hold_s = s.fault_hold_s
        self._had_data = False
        self._plant_lost_episodes = 0
        self._hold_episodes = 0
        self._bridged_cycles = 0
        self._hold_cycles = 0
        self._brake_cycles = 0

    def assess(
        self,
        view: SensorView,
        now: float,
        sample_fresh: bool = False,
        imu_age: float | None = None,
    ) -> tuple[State, tuple[str, ...]]:
        """The state the safety rules ask for (`hil.daemon.decision.classify`), and the faults.

        Runs the (stateful) safety rules on `view` at monotonic time `now` [s]
        (`hil.daemon.decision.inputs_view`, where `sample_fresh` and `imu_age` are explained)
        and adds the daemon's own faults (``controller_error``, ``operator_stop``,
        ``plant_lost``). Under an operator stop the e-stop latch it caused is not also
        ``estop``.
        """
        links_open = view.can_open and view.imu_open
        faults: list[str] = []
        if links_open:
            faults += self.safety.evaluate(inputs_view(view, now, sample_fresh, imu_age))
            if self.controller_error is not None:
                faults.append("controller_error")
            op = self._operator
            if op.stop_requested:
                # one name per cause: the operator's own ESTOP frame (and the drives' estop
                # state it causes) latch the bus's e-stop; that is the operator stop, not a
                # hardware e-stop, unless the latch was set before the stop
                if not op.estop_before_stop:
                    faults = [f for f in faults if f != "estop"]
                faults.append("operator_stop")
            elif "estop" in faults and op.stop_echo(now):
                # the drives have not yet answered the resume's CLEAR: still the operator stop
                faults = [("operator_stop" if f == "estop" else f) for f in faults]
            if self.plant_lost:
                faults.append(PLANT_LOST)
            faults += self._drives.drive_faults(now)
        state, found = classify(links_open, faults, self._had_data)
        if state == State.RUNNING:
            self._had_data = True
        return state, found

    def react(
        self,
        t: float,
        period: float,
        assessed: tuple[State, tuple[str, ...]],
        qs: tuple[Vector, Vector] | None,
        stopping: bool,
    ) -> Action:
        """The reaction to `assessed` at controller time `t` [s], run: the law's command
        (its `period` [s]), the hold's, or disabled zeros.

        `qs` is the cycle's (q, qdot) (12,) each, None when incomplete; `stopping`: the
        controlled stop is under way.
        """
        state, faults = assessed
        age = self.episode.age(bool(faults), t) if state in (State.RUNNING, State.FAULT) else 0.0
        reaction = reaction_for(state, faults, age, self.policy, stopping=stopping)
        if faults == ("controller_error",) and qs is not None:
            self._retry_controller(t, qs)
        action: Action | None = None
        if reaction in (Reaction.ACT, Reaction.BRIDGE):
            assert qs is not None
            action = self._act(t, period, qs, faults, bridged=reaction == Reaction.BRIDGE)
            if action is None:  # the law failed: braked
                state, faults = State.FAULT, tuple(sorted({*faults, "controller_error"}))
        elif reaction == Reaction.HOLD:
            assert qs is not None
            action = self._hold(qs, faults)
        if action is not None:
            return action
        self.hold.release()  # braked (asked for, or the law or the hold failed)
        if state in (State.RUNNING, State.FAULT, State.HOLDING):
            state = State.FAULT
            self._brake_cycles += 1
        return Action(np.zeros(10), False, None, state, faults)

    def _act(
        self,
        t: float,
        period: float,
        qs: tuple[Vector, Vector],
        faults: tuple[str, ...],
        *,
        bridged: bool,
    ) -> Action | None:
        """The law's command (None when it failed: the fault ``controller_error``)."""
        try:
            out = self.controller.update(t, period, *qs)
        except ControllerError as exc:
            self.controller_error = str(exc)
            self._error_t = t
            log.error("control law failed: %s", exc)
            return None
        self.hold.release()
        if bridged:
            self._bridged_cycles += 1
            faults = ()  # bridged: the episode is counted, not a state change
        return Action(out.u, True, out, State.RUNNING, faults, fresh=not bridged)

    def _hold(self, qs: tuple[Vector, Vector], faults: tuple[str, ...]) -> Action | None:
        """The gravity-compensated hold's command (None when it failed)."""
        try:
            if not self.hold.holding:
                self.hold.capture(qs[0], self._learned_torque())
                self._hold_episodes += 1
            attitude_fresh = not any(f.startswith("imu_") for f in faults)
            u = self.hold.update(*qs, attitude_fresh=attitude_fresh)
        except ControllerError as exc:
            log.error("hold failed: %s", exc)
            return None
        self._hold_cycles += 1
        return Action(u, True, None, State.HOLDING, faults)

    def _learned_torque(self) -> Vector | None:
        """What the law has learned of the model's error, as a command (10,) [N m, N], for the
        hold to keep (the robust law's integral action and the arm's disturbance observer: a
        heavier arm, a payload); None for the paper's laws, which learn nothing."""
        if isinstance(self.controller, RobustDampingController):
            return self.controller.learned_torque()
        return None

    def _retry_controller(self, t: float, qs: tuple[Vector, Vector]) -> None:
        """While braked for ``controller_error`` alone: evaluate the law again (its state
        untouched, nothing applied). The fault clears once the law has evaluated without error
        for `SafetyLimits.fault_hold_s` since its last failure; the next cycle acts again."""
        try:
            self.controller.evaluate(*qs)
        except ControllerError as exc:
            if str(exc) != self.controller_error:
                log.error("control law failed: %s", exc)
            self.controller_error = str(exc)
            self._error_t = t
            return
        if t - self._error_t >= self._error_hold_s:
            log.warning(
                "control law recovered (%s): controller_error cleared", self.controller_error
            )
            self.controller_error = None

    def plant_gone(self) -> None:
        """Lockstep: the plant sent no new sample for the stall time (``plant_lost``)."""
        if not self.plant_lost:
            self.plant_lost = True
            self._plant_lost_episodes += 1

    def plant_back(self) -> None:
        """Lockstep: a new sample came; a lost plant is back (its fault clears)."""
        if self.plant_lost:
            self.plant_lost = False
            log.warning("the lockstep plant is back: %s cleared", PLANT_LOST)

    def counters(self) -> dict[str, int]:
        """The law's clamps and modes, the faults' episodes and the reactions' cycles."""
        ctl = self.controller
        out = {
            "saturations": int(ctl.saturation_counts.sum()),
            "rail_guard_steps": int(ctl.rail_guard_counts.sum()),
        }
        if isinstance(ctl, RobustDampingController):
            # the robust law's own clamps and modes, counted (docs/control.md)
            d = ctl.diagnostics()
            out["robust_stroke_limited"] = d.stroke_limited
            out["robust_integral_clamped"] = d.integral_clamped
            out["robust_swing_steps"] = d.swing_steps
            out["robust_observer_restarts"] = d.restarts
            out["robust_arm_swing_steps"] = d.arm_swing_steps
            out["robust_arm_swing_guarded"] = d.arm_swing_guarded
        out.update(
            fault_flapping_cycles=self.safety.flapping_cycles,
            bridged_cycles=self._bridged_cycles,
            fault_episodes=self.episode.count,
            hold_episodes=self._hold_episodes,
            hold_cycles=self._hold_cycles,
            brake_cycles=self._brake_cycles,
            plant_lost_episodes=self._plant_lost_episodes,
        )
        return out
