"""`hil run`: the controller daemon. A loop read -> decide -> update -> write around the law.

- read: a snapshot of the inputs (`SensorHub`), assembled into (q, qdot);
- decide: the safety rules (`SafetyMonitor`) name the faults, `hil.daemon.decision` (pure
  functions) gives the state and the reaction: the law (`DampingController.update(t, period,
  q, qdot)`), the law on held inputs (a bridged gap), a gravity-compensated hold
  (`controller.hold.GravityHold`), or disabled zeros (the drives brake);
- update, write: the command frames (with the period's sequence counter), the controller
  heartbeat (on a fixed grid), the systemd watchdog, telemetry; operator commands go to
  `hil.daemon.commands.CommandHandler`.

Timing (the scheduler is `drivers.realtime`, shared with the plant process). The loop reads
its sockets itself in both modes, while it waits (`hil.daemon.sensors.SensorHub.poll`: no
reader threads, no hand-off between threads). ``realtime`` runs one cycle per period of a
fixed grid on the monotonic clock; a cycle computes as soon as its sample set is complete (a
new IMU sample and a new feedback set of every node: the wait returns on the read that
completes it), at the latest `SAMPLE_DEADLINE` into its period on what it has; it counts
overruns (work longer than a period), deadline misses (cycles that started more than a period
late) and lost periods (``skipped_periods``: grid periods that never ran). ``lockstep`` (with
a lockstep plant) computes one command per plant sample and takes its time from the plant;
a sample whose feedback set the plausibility rules refuse is answered with the current
reaction, so the plant never waits for it. The IMU-to-command latency (a
sample's arrival to the send of the command computed on it) and each cycle's work
(``cycle_work_*_us``: rules, law, encoding and sending, telemetry hand-off) are in the
counters. The process's scheduling (``[controller] realtime_*``, ``lock_memory``) is set at
start. SIGTERM/SIGINT: a controlled stop, the hold for `safety.stop_hold_s`, then the
heartbeat says stopping and disabled zeros go out (the drives brake), then exit status 0.
"""

from __future__ import annotations

import gc
import logging
import math
import signal
import threading
import time
from dataclasses import dataclass
from types import FrameType
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from controller.damping import ControlOutput, DampingController
from controller.errors import ControllerError
from controller.hold import GravityHold
from controller.robust import RobustDampingController
from description.names import QR, YAW
from drivers.can.frames import NodeState
from drivers.can.protocol import CanProtocol
from drivers.can.sequence import next_seq
from drivers.realtime import PeriodGrid, RealtimeSettings, apply_realtime
from hil.config import Config, as_dict
from hil.daemon.commands import CommandHandler
from hil.daemon.decision import LockstepImuWait, classify, inputs_view, reaction_for
from hil.daemon.identifier import IdentifierWorker, realtime_policy
from hil.daemon.latency import LatencyStats
from hil.daemon.lifecycle import Lifecycle, State
from hil.daemon.notify import Notifier
from hil.daemon.opstate import arm_error, safe_to_manipulate, target_phase, yaw_error
from hil.daemon.policy import PLANT_LOST, FaultEpisode, PolicyLimits, Reaction
from hil.daemon.safety import SafetyLimits, SafetyMonitor
from hil.daemon.sensors import SensorView, sensor_hub
from hil.factory import build_controller
from hil.telemetry.auth import redact
from hil.telemetry.snapshot import CycleSnapshot, LifecycleEvent

log = logging.getLogger("hil.daemon")

Vector = NDArray[np.float64]

_HB_STATE = {
    State.STARTING: NodeState.BOOT,
    State.WAITING: NodeState.IDLE,
    State.RUNNING: NodeState.OPERATIONAL,
    State.HOLDING: NodeState.OPERATIONAL,
    State.FAULT: NodeState.FAULT,
    State.STOPPING: NodeState.STOPPING,
}

#: Lockstep: no new sample from the plant for this long is a lost plant (``plant_lost``,
#: braked) [s]. A live lockstep plant resends its sample every ``plant.lockstep_resend_s``
#: and pauses only briefly (its log, this machine's stalls), so a second is no pause.
LOCKSTEP_STALL_S = 1.0

#: Lockstep: how long a new feedback sample waits for its IMU message [s], when the previous
#: sample had one, and when it did not (an IMU already missing is not waited for long).
LOCKSTEP_IMU_GRACE_S = 0.05
LOCKSTEP_IMU_GRACE_MISSING_S = 0.005

#: Lockstep: how long a sample whose feedback set the plausibility rules refused (a second
#: sender, a corrupted frame whose resend conflicts) waits before it is answered anyway, with
#: the command of the current reaction (it never completes, and an unanswered sample stalls
#: the plant) [s].
LOCKSTEP_REFUSED_GRACE_S = 0.005

#: Real time: the cycle computes as soon as its sample set (a new IMU sample and a new
#: feedback set of every node) is complete; at the latest this far into its period (the
#: clock-grid fallback) on what it has [fraction of the period] ...
SAMPLE_DEADLINE = 0.9
#: ... and at least this long before the period ends, for the cycle's own work [s].
SAMPLE_DEADLINE_SLACK_S = 0.0005


class Telemetry(Protocol):
    """What the loop needs from telemetry (hil.telemetry.TelemetryService provides it)."""

    def start(self) -> None: ...

    def close(self) -> None: ...

    def on_cycle(self, snap: CycleSnapshot) -> None: ...

    def on_event(self, ev: LifecycleEvent) -> None: ...

    def take_commands(self) -> list[Any]: ...


@dataclass
class LoopTiming:
    """Counters of the loop's timing.

    Attributes
    ----------
    cycles
        Iterations so far.
    overruns
        Cycles whose work took longer than the period.
    deadline_misses
        Cycles that started more than one period after their deadline.
    skipped_periods
        Periods of the fixed grid that never ran (the loop woke too late for them): lost
        periods, counted, never resynchronised away.
    early_cycles
        Real time: cycles that computed before their deadline because their sample set was
        complete.
    resends
        Lockstep: commands sent again because the plant did not answer.
    bridged_cycles
        Cycles that ran the law on a held (late) input.
    hold_cycles
        Cycles of the gravity-compensated hold.
    brake_cycles
        Cycles that sent disabled zeros because of a fault (the drives brake).
    lockstep_imu_missing
        Lockstep: samples answered without an IMU message of their own.
    lockstep_refused_answered
        Lockstep: samples whose feedback set was refused, answered with the current reaction.
    """

    cycles: int = 0
    overruns: int = 0
    deadline_misses: int = 0
    skipped_periods: int = 0
    early_cycles: int = 0
    resends: int = 0
    bridged_cycles: int = 0
    hold_cycles: int = 0
    brake_cycles: int = 0
    lockstep_imu_missing: int = 0
    lockstep_refused_answered: int = 0


def assemble_state(view: SensorView) -> tuple[Vector, Vector] | None:
    """(q, qdot) (12,) each from the newest IMU and CAN feedback, or None if either is missing."""
    fb, imu = view.feedback, view.imu
    if fb is None or imu is None:
        return None
    q = np.concatenate([imu.angles, fb.qm, fb.qr])
    qdot = np.concatenate([imu.rates, fb.qm_dot, fb.qr_dot])
    return q, qdot


class ControllerService:
    """The daemon. Construct, then `run()` (blocks until stopped; returns the exit status)."""

    def __init__(
        self,
        cfg: Config,
        notifier: Notifier | None = None,
        telemetry: Telemetry | None = None,
        timing: str = "realtime",
    ) -> None:
        self.cfg = cfg
        self.period = cfg.period
        self.timing_mode = timing
        self.controller: DampingController = build_controller(cfg)
        self.protocol = CanProtocol()
        self.hub = sensor_hub(cfg, self.protocol)
        s = cfg.safety
        self.safety = SafetyMonitor(
            SafetyLimits(
                imu_timeout_s=s.imu_timeout_s,
                feedback_timeout_s=s.feedback_timeout_s,
                node_heartbeat_timeout_s=s.node_heartbeat_timeout_s,
                max_tilt_rad=s.max_tilt_rad,
                imu_frozen_samples=s.imu_frozen_samples,
                fault_hold_s=s.fault_hold_s,
                max_recoveries=s.max_recoveries,
                recovery_window_s=s.recovery_window_s,
            )
        )
        self.policy = PolicyLimits(bridge_s=s.bridge_s, hold_timeout_s=s.hold_timeout_s)
        self.hold = GravityHold(
            self.controller.dynamics,
            self.controller.limits,
            stiffness=s.hold_stiffness,
            damping=s.hold_damping,
        )
        self.episode = FaultEpisode()
        self._stop_hold_s = s.stop_hold_s
        self._stop_at: tuple[float, float] | None = None  # (controller t, monotonic) of stop
        self._hold_episodes = 0
        self.notifier = notifier or Notifier()
        self.telemetry = telemetry
        self.lifecycle = Lifecycle()
        self.lifecycle.subscribe(self._on_transition)
        self.timing = LoopTiming()
        self._stop = threading.Event()
        self._ready_sent = False
        self._actuated_before = False
        self._seq = 0
        self._hb_counter = 0
        self._next_hb = -math.inf
        self._hb_period = 1.0 / s.heartbeat_rate_hz
        self._started = time.monotonic()
        self._t_sim = 0.0
        self._last_frames: list[tuple[int, bytes]] = []  # the last commands, (id, payload)
        self._had_data = False
        self._controller_error: str | None = None
        self._controller_error_t = -math.inf  # controller time of the last failure [s]
        self._controller_error_hold_s = s.fault_hold_s
        self._plant_lost = False  # lockstep: no new sample for LOCKSTEP_STALL_S
        self._plant_lost_episodes = 0
        self.commands = CommandHandler(
            self.controller, self.protocol, self.hub, on_answer=self._on_command
        )
        self.realtime = RealtimeSettings.of(cfg.controller)
        self.latency = LatencyStats()  # IMU sample's arrival -> command sent
        self.set_latency = LatencyStats()  # the sample set complete (its last part) -> sent
        #: one cycle's work: the rules, the law (or hold), encoding and sending the commands and
        #: the telemetry hand-off (receiving and decoding happen in the waits between cycles)
        self.cycle_work = LatencyStats()
        self._latency_imu_count = 0  # imu_count of the newest IMU sample measured
        self._period_measured = self.period
        self._compute_time = 0.0
        self.commands_sent = 0
        #: the online identifier beside the loop (None when [identification] is off)
        self.identifier: IdentifierWorker | None = (
            IdentifierWorker(
                cfg.identification, self.controller.dynamics, self.period, self.controller.targets
            )
            if cfg.identification.enabled
            else None
        )

    # ---- signals ------------------------------------------------------------------
    def install_signal_handlers(self) -> None:
        """SIGTERM and SIGINT stop the loop cleanly."""

        def handler(signum: int, frame: FrameType | None) -> None:
            del frame
            if not self._stop.is_set():
                log.info("received %s: stopping", signal.Signals(signum).name)
            self._stop.set()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def stop(self) -> None:
        """Ask the loop to end (any thread)."""
        self._stop.set()

    # ---- lifecycle hooks ----------------------------------------------------------
    def _on_transition(self, new: State, old: State, faults: tuple[str, ...], reason: str) -> None:
        if self.telemetry is not None:
            self.telemetry.on_event(
                LifecycleEvent(
                    t=self._now_t(),
                    state=new.value,
                    previous=old.value,
                    faults=faults,
                    reason=reason,
                )
            )
        self.notifier.status(self._status_line())

    def _on_command(self, op: str, accepted: bool, message: str) -> None:
        """An operator command was answered: one event (``targets`` when it changed them)."""
        if self.telemetry is None:
            return
        st = self.lifecycle
        changed = op == "set_targets" and accepted
        self.telemetry.on_event(
            LifecycleEvent(
                t=self._now_t(),
                state=st.state.value,
                previous=st.state.value,
                faults=st.faults,
                reason=message,
                kind="targets" if changed else "command",
                op=op,
                accepted=accepted,
            )
        )

    def _status_line(self) -> str:
        st = self.lifecycle
        if st.state == State.RUNNING:
            return f"running: law {self.controller.law.name}, {1 / self.period:.0f} Hz"
        if st.state == State.FAULT:
            return "fault: " + ", ".join(st.faults)
        if st.state == State.STARTING:
            why = self.hub.can_waiting_reason or self.hub.imu_waiting_reason or "opening buses"
            return f"starting: {why}"
        if st.state == State.WAITING:
            return "waiting for sensors: " + ", ".join(st.faults)
        if st.state == State.HOLDING:
            return "holding: " + (", ".join(st.faults) or "stop requested")
        return str(st.state.value)

    def status(self) -> dict[str, Any]:
        """The current status (the telemetry queryable answers it)."""
        tg = self.controller.targets
        return {
            "state": self.lifecycle.state.value,
            "faults": list(self.lifecycle.faults),
            "law": self.controller.law.name,
            "rate_hz": 1.0 / self.period,
            "timing_mode": self.timing_mode,
            "uptime": time.monotonic() - self._started,
            "t": self._now_t(),
            "cycles": self.timing.cycles,
            "overruns": self.timing.overruns,
            "deadline_misses": self.timing.deadline_misses,
            "skipped_periods": self.timing.skipped_periods,
            "targets": {
                "gamma_des": tg.gamma_des,
                "qr_des": tg.qr_des.tolist(),
                "qm_star": tg.qm_star.tolist(),
            },
            "counters": self.counters(),
        }

    def counters(self) -> dict[str, int]:
        """Every cumulative counter of the daemon, flat."""
        out = self.hub.counters()
        out["saturations"] = int(self.controller.saturation_counts.sum())
        out["rail_guard_steps"] = int(self.controller.rail_guard_counts.sum())
        if isinstance(self.controller, RobustDampingController):
            # the robust law's own clamps and modes, counted (docs/control.md)
            d = self.controller.diagnostics()
            out["robust_stroke_limited"] = d.stroke_limited
            out["robust_integral_clamped"] = d.integral_clamped
            out["robust_swing_steps"] = d.swing_steps
            out["robust_observer_restarts"] = d.restarts
        out["fault_flapping_cycles"] = self.safety.flapping_cycles
        out["commands_sent"] = self.commands_sent
        out["lockstep_resends"] = self.timing.resends
        out["skipped_periods"] = self.timing.skipped_periods
        out["deadline_misses"] = self.timing.deadline_misses
        out["bridged_cycles"] = self.timing.bridged_cycles
        out["fault_episodes"] = self.episode.count
        out["hold_episodes"] = self._hold_episodes
        out["hold_cycles"] = self.timing.hold_cycles
        out["brake_cycles"] = self.timing.brake_cycles
        out["lockstep_imu_missing"] = self.timing.lockstep_imu_missing
        out["lockstep_refused_answered"] = self.timing.lockstep_refused_answered
        out["plant_lost_episodes"] = self._plant_lost_episodes
        out["lost_periods"] = self.timing.skipped_periods
        out["early_cycles"] = self.timing.early_cycles
        out["notify_errors"] = self.notifier.errors
        if self.identifier is not None:
            out.update(self.identifier.counters())
        out.update({f"imu_to_command_{k}_us": v for k, v in self.latency.percentiles_us().items()})
        out.update(
            {f"set_to_command_{k}_us": v for k, v in self.set_latency.percentiles_us().items()}
        )
        out.update({f"cycle_work_{k}_us": v for k, v in self.cycle_work.percentiles_us().items()})
        return out

    def config_dict(self) -> dict[str, Any]:
        """The active configuration as plain data, its secrets shown as ``<redacted>``."""
        return redact(as_dict(self.cfg))

    def _now_t(self) -> float:
        if self.timing_mode == "lockstep":
            return self._t_sim
        return time.monotonic() - self._started

    # ---- one cycle ----------------------------------------------------------------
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
            if self._controller_error is not None:
                faults.append("controller_error")
            if self.commands.stop_requested:
                # one name per cause: the operator's own ESTOP frame (and the drives' estop
                # state it causes) latch the bus's e-stop; that is the operator stop, not a
                # hardware e-stop, unless the latch was set before the stop
                if not self.commands.estop_before_stop:
                    faults = [f for f in faults if f != "estop"]
                faults.append("operator_stop")
            elif "estop" in faults and self.commands.stop_echo(now):
                # the drives have not yet answered the resume's CLEAR: still the operator stop
                faults = [("operator_stop" if f == "estop" else f) for f in faults]
            if self._plant_lost:
                faults.append(PLANT_LOST)
            faults += self.hub.drive_faults(now)
        state, found = classify(links_open, faults, self._had_data)
        if state == State.RUNNING:
            self._had_data = True
        return state, found

    def _cycle(
        self,
        now: float,
        t: float,
        view: SensorView,
        sample_fresh: bool = False,
        imu_age: float | None = None,
        assessed: tuple[State, tuple[str, ...]] | None = None,
    ) -> None:
        """read (done: `view`) -> update -> write, at controller time `t`.

        `assessed` is what `assess` gave for these arguments when the caller ran it already
        (the rules are stateful: evaluated once per cycle).
        """
        work_started = time.perf_counter()
        if assessed is None:
            assessed = self.assess(view, now, sample_fresh, imu_age)
        state, faults = assessed
        u = np.zeros(10)
        out: ControlOutput | None = None
        enable = False
        age = self.episode.age(bool(faults), t) if state in (State.RUNNING, State.FAULT) else 0.0
        reaction = reaction_for(state, faults, age, self.policy, stopping=self._stop_at is not None)
        qs = assemble_state(view)
        if faults == ("controller_error",) and qs is not None:
            self._retry_controller(t, qs)
        if reaction in (Reaction.ACT, Reaction.BRIDGE):
            assert qs is not None
            try:
                out = self.controller.update(t, self.period, *qs)
            except ControllerError as exc:
                self._controller_error = str(exc)
                self._controller_error_t = t
                log.error("control law failed: %s", exc)
                state, faults = State.FAULT, tuple(sorted({*faults, "controller_error"}))
                reaction = Reaction.BRAKE
            else:
                u, enable = out.u, True
                state = State.RUNNING
                self.hold.release()
                if reaction == Reaction.BRIDGE:
                    self.timing.bridged_cycles += 1
                    faults = ()  # bridged: the episode is counted, not a state change
                elif self.identifier is not None:  # fresh inputs only: an append, no work
                    self.identifier.offer(self.timing.cycles, t, *qs, self.controller.targets)
        elif reaction == Reaction.HOLD:
            assert qs is not None
            try:
                if not self.hold.holding:
                    self.hold.capture(qs[0], self._learned_torque())
                    self._hold_episodes += 1
                attitude_fresh = not any(f.startswith("imu_") for f in faults)
                u, enable = self.hold.update(*qs, attitude_fresh=attitude_fresh), True
            except ControllerError as exc:
                log.error("hold failed: %s", exc)
                reaction = Reaction.BRAKE
            else:
                state = State.HOLDING
                self.timing.hold_cycles += 1
        if reaction == Reaction.BRAKE:
            self.hold.release()
            if state in (State.RUNNING, State.FAULT, State.HOLDING):
                state = State.FAULT
                self.timing.brake_cycles += 1
        lc = self.lifecycle
        if state != lc.state or faults != lc.faults:  # the reason is only read on a change
            lc.set(state, self._reason(state, faults, t), faults)
        if state == State.RUNNING and not self._ready_sent:
            self._ready_sent = True
            self.notifier.ready(self._status_line())
            log.info("ready: buses up and sensors fresh")
        self._write(u, enable, now)
        self._measure_latency(view)
        self._publish(t, qs, out, u)
        self.cycle_work.add(time.perf_counter() - work_started)

    def _learned_torque(self) -> Vector | None:
        """What the law has learned of the model's error, as a command (10,) [N m, N], for the
        hold to keep (the robust law's integral action: a heavier arm, a payload); None for
        the paper's laws, which learn nothing."""
        if isinstance(self.controller, RobustDampingController):
            return self.controller.integral_torque()
        return None

    def _measure_latency(self, view: SensorView) -> None:
        """The latencies of the command just sent, if its IMU sample is new: from the IMU
        sample's arrival, and from the completion of its sample set (the later of the IMU
        sample and the feedback set): the latter is the loop's own share."""
        imu = view.imu
        if imu is not None and view.imu_count != self._latency_imu_count:
            self._latency_imu_count = view.imu_count
            sent = time.monotonic()
            self.latency.add(sent - imu.received_monotonic)
            done = imu.received_monotonic
            if view.feedback_completed is not None:
                done = max(done, view.feedback_completed)
            self.set_latency.add(sent - done)

    def _retry_controller(self, t: float, qs: tuple[Vector, Vector]) -> None:
        """While braked for ``controller_error`` alone: evaluate the law again (its state
        untouched, nothing applied). The fault clears once the law has evaluated without error
        for `SafetyLimits.fault_hold_s` since its last failure; the next cycle acts again."""
        try:
            self.controller.evaluate(*qs)
        except ControllerError as exc:
            if str(exc) != self._controller_error:
                log.error("control law failed: %s", exc)
            self._controller_error = str(exc)
            self._controller_error_t = t
            return
        if t - self._controller_error_t >= self._controller_error_hold_s:
            log.warning(
                "control law recovered (%s): controller_error cleared", self._controller_error
            )
            self._controller_error = None

    def _reason(self, state: State, faults: tuple[str, ...], t: float | None = None) -> str:
        at = "" if t is None else f" at t = {t:.3f} s"
        if state == State.STARTING:
            return self._status_line()
        if state == State.RUNNING:
            return "inputs fresh, actuating" + at
        if state == State.HOLDING:
            why = ", ".join(faults) or "stop requested"
            return f"{why}: holding arm and masses{at}"
        if PLANT_LOST in faults:
            # the cause first: the stale inputs that come with it are its consequences
            others = ", ".join(f for f in faults if f != PLANT_LOST)
            lost = f"{PLANT_LOST} (no sample from the lockstep plant for {LOCKSTEP_STALL_S:g} s)"
            return lost + (f", {others}" if others else "") + at
        return ", ".join(faults) + at

    def _write(self, u: Vector, enable: bool, now: float) -> None:
        # The heartbeat goes first, so a drive that sees our first command has seen us alive.
        self._heartbeat(now, force=enable and not self._actuated_before)
        self._actuated_before = self._actuated_before or enable
        frames = self.hub.command_frames(u, self._seq, enable)
        if self.hub.send(frames):
            self.commands_sent += 1
        self._last_frames = frames if self.hub.resends_commands else []
        self._seq = next_seq(self._seq)
        self.notifier.pet_watchdog(now)
        self._notify_status()

    def _notify_status(self) -> None:
        """The status line to systemd (sent when it changed; nothing to build without it)."""
        if self.notifier.enabled:
            self.notifier.status(self._status_line())

    def _heartbeat(self, now: float, force: bool = False) -> None:
        """The controller's heartbeat when due on its fixed grid (or now, with `force`).

        The grid is kept (next = previous + period), so the rate is the nominal one however
        late each cycle is; after a stall longer than a period the grid skips ahead instead of
        sending a burst.
        """
        if not force and now < self._next_hb:
            return
        if now - self._next_hb > self._hb_period or force:
            self._next_hb = now + self._hb_period
        else:
            self._next_hb += self._hb_period
        state = _HB_STATE[self.lifecycle.state]
        frame = self.hub.heartbeat_frame(state, self._hb_counter)
        self._hb_counter = next_seq(self._hb_counter)
        self.hub.send([frame])

    def _publish(
        self, t: float, qs: tuple[Vector, Vector] | None, out: ControlOutput | None, u: Vector
    ) -> None:
        """Hand the cycle to telemetry; `qs` is the cycle's (q, qdot) (its own arrays, made by
        `assemble_state` for this cycle: handed over without a copy), None when incomplete."""
        if self.telemetry is None:
            return
        q, qdot = qs if qs is not None else (np.full(12, np.nan), np.full(12, np.nan))
        tg = self.controller.targets
        self.telemetry.on_cycle(
            CycleSnapshot(
                t=t,
                cycle=self.timing.cycles,
                state=self.lifecycle.state.value,
                law=self.controller.law.name,
                q=q,
                qdot=qdot,
                xc=out.xc.copy() if out is not None else np.full(2, np.nan),
                xc_dot=out.xc_dot.copy() if out is not None else np.full(2, np.nan),
                y_ddot_ref=out.y_ddot_ref.copy() if out is not None else np.zeros(10),
                u=u.copy(),
                gamma_des=tg.gamma_des,
                qr_des=tg.qr_des.copy(),
                qm_star=tg.qm_star.copy(),
                period=self._period_measured,
                compute_time=self._compute_time,
                overruns=self.timing.overruns,
                deadline_misses=self.timing.deadline_misses,
                faults=self.lifecycle.faults,
                **self._operator_state(q, tg.gamma_des, tg.qr_des),
                **(self.identifier.fields if self.identifier is not None else {}),
            )
        )

    def _operator_state(self, q: Vector, gamma_des: float, qr_des: Vector) -> dict[str, Any]:
        """The motion phases, "safe to manipulate" and the law's estimates, as the
        `CycleSnapshot` fields of those names (`hil.daemon.opstate`)."""
        out: dict[str, Any] = {}
        move: tuple[float, float] | None = None
        settled = False
        ctl = self.controller
        if isinstance(ctl, RobustDampingController):
            d = ctl.diagnostics()
            move = ctl.move_progress()
            settled = not d.damping and not d.swing_mode
            out.update(
                law_balance_offset=d.balance_offset,
                law_balancing_point=d.qm_star,
                law_swing_amplitude=float(np.hypot(*d.swing_amplitude)),
                law_swing_floor=float(np.hypot(*d.swing_floor)),
                law_damping=d.damping,
                law_swing_mode=d.swing_mode,
            )
        yaw = target_phase(yaw_error(float(q[YAW]), gamma_des), move, settled)
        arm = target_phase(arm_error(q[QR], qr_des), move, settled)
        state, faults = self.lifecycle.state.value, self.lifecycle.faults
        out.update(
            yaw_phase=yaw.phase,
            yaw_progress=yaw.progress,
            yaw_time_left=yaw.time_left,
            arm_phase=arm.phase,
            arm_progress=arm.progress,
            arm_time_left=arm.time_left,
            safe_to_manipulate=safe_to_manipulate(state, faults, yaw, arm),
        )
        return out

    def _service_commands(self) -> None:
        """Apply the operator requests that telemetry validated (never blocks)."""
        if self.telemetry is not None:
            self.commands.apply_all(self.telemetry.take_commands())

    # ---- loops --------------------------------------------------------------------
    def run(self) -> int:
        """Run until stopped; returns the exit status (0 after a clean stop)."""
        log.info(
            "starting: law %s, %.0f Hz %s, CAN %s:%s, IMU %s",
            self.controller.law.name,
            1 / self.period,
            self.timing_mode,
            self.cfg.can.interface,
            self.cfg.can.channel,
            self.cfg.mavlink.url,
        )
        self.notifier.status("starting")
        apply_realtime(self.realtime, log, freeze=False)
        if (
            self.identifier is not None
            and not self.cfg.identification.realtime
            and realtime_policy()
        ):
            # a Python thread beside a real-time loop shares its GIL (docs/telemetry.md)
            log.info("identifier off: the loop runs under a real-time policy")
            self.identifier = None
        if self.identifier is not None:
            # after the loop's own scheduling: the worker runs at its priority (see there)
            self.identifier.start()
        # No reader threads: the loop reads its sockets itself (opening the links first), in
        # lockstep while it waits for the plant's next sample, in real time while it waits
        # for the period's sample set (so it computes the moment the set is complete).
        if self.telemetry is not None:
            try:
                self.telemetry.start()
            except Exception as exc:  # telemetry is never worth the control loop
                log.error("telemetry disabled: %s", str(exc).splitlines()[0])
                self.telemetry = None
        gc.collect()  # the start-up heap out of later collections (drivers.realtime)
        gc.freeze()
        try:
            if self.timing_mode == "lockstep":
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            self._shutdown()
        return 0

    def _stop_done(self, t: float) -> bool:
        """Whether the controlled stop is over (call once per cycle; False while not stopping).

        The stop holds for `safety.stop_hold_s` of controller time (at most that plus 1 s of
        wall time, for a lockstep plant that went away), and ends at once when the daemon is
        not actuating (nothing to hold).
        """
        if not self._stop.is_set():
            return False
        wall = time.monotonic()
        if self._stop_at is None:
            self._stop_at = (t, wall)
            if self.lifecycle.state in (State.RUNNING, State.HOLDING) and self._stop_hold_s > 0:
                log.info("controlled stop: holding for %.3f s, then brakes", self._stop_hold_s)
                return False
            return True
        if self.lifecycle.state not in (State.RUNNING, State.HOLDING):
            return True
        t0, wall0 = self._stop_at
        return t - t0 >= self._stop_hold_s - 1e-9 or wall - wall0 >= self._stop_hold_s + 0.2

    def _run_realtime(self) -> None:
        """One cycle per period of a fixed grid (`drivers.realtime.PeriodGrid`).

        A cycle computes as soon as its sample set is complete (PX4-style: a new IMU sample
        and a new feedback set of every node since the previous cycle; from half a period
        before its grid point on, so that it follows the sensors' phase), and at the latest
        `SAMPLE_DEADLINE` into its period (`SAMPLE_DEADLINE_SLACK_S` before its end) on
        what it has. Periods that never ran are lost periods (``skipped_periods``,
        ``lost_periods``).
        """
        deadline = min(SAMPLE_DEADLINE * self.period, self.period - SAMPLE_DEADLINE_SLACK_S)
        # A set that completes up to half a period before the grid point starts its cycle
        # then: the loop follows the sensors' phase (the grid stays the fallback).
        grid = PeriodGrid(self.period, deadline=max(0.0, deadline), early=self.period / 2)
        while not self._stop_done(time.monotonic() - self._started):
            # In the controlled stop the loop keeps its grid (the stop event is set by then).
            stop = None if self._stop.is_set() else self._stop
            now = grid.wait(stop, self.hub.wait_for_sample_set, self.hub.pump)
            self._period_measured = grid.started(now)
            view = self.hub.view()
            self.hub.sample_set_used(view)
            self._cycle(now, now - self._started, view)
            self._service_commands()
            self._compute_time = time.monotonic() - now
            if self._compute_time > self.period:
                self.timing.overruns += 1
            c = grid.counters
            self.timing.cycles = c.cycles
            self.timing.deadline_misses = c.late_starts
            self.timing.skipped_periods = c.lost_periods
            self.timing.early_cycles = c.early_starts

    def _run_lockstep(self) -> None:
        """One command per plant sample; see the module docstring of sim_bridge.process.

        A sample is new when its feedback seq differs from the one answered. Its IMU message
        (same plant step, stamped with the step's simulated time) normally comes with it; when
        it does not within `LOCKSTEP_IMU_GRACE_S`, the sample is answered without it: time
        advances by one period, the IMU's age is counted in simulated time, and the safety
        rules and the policy see a late IMU as in real time (bridge, then hold).
        """
        resend_after = self.cfg.plant.lockstep_resend_s
        answered: int | None = None  # seq of the sample last answered
        imu_time_used = -math.inf  # stamp of the IMU sample last used [s]
        imu_had = True  # the previous sample had its IMU message
        imu_wait = LockstepImuWait(LOCKSTEP_IMU_GRACE_S, LOCKSTEP_IMU_GRACE_MISSING_S)
        last_send = answered_at = time.monotonic()
        last_start = time.monotonic()
        while not self._stop_done(self._t_sim):
            version = self.hub.version  # read before the view: no change can slip between
            view = self.hub.view()
            now = time.monotonic()
            fb, imu = view.feedback, view.imu
            fresh = fb is not None and fb.seq is not None and fb.seq != answered and imu is not None
            if fresh and fb is not None and fb.seq is not None and imu is not None:
                self._plant_back()
                t_next = self._t_sim + self.period if answered is not None else imu.time_boot_s
                imu_new = imu.time_boot_s > max(imu_time_used, t_next - self.period / 2) + 1e-6
                if not imu_new and (
                    answered is None or imu_wait.keep_waiting(fb.seq, now, imu_had)
                ):
                    self._heartbeat(now)
                    self.notifier.pet_watchdog(now)
                    self.hub.wait_for_change(version, 0.002 if answered is not None else 0.01)
                    continue
                imu_age = max(0.0, t_next - imu.time_boot_s)
                assessed = self.assess(view, now, sample_fresh=True, imu_age=imu_age)
                state, faults = assessed
                if state in (State.STARTING, State.WAITING):
                    # Not ready: leave the sample unanswered (the plant holds and resends it),
                    # so that the run starts with the law's first command, as offline.
                    self.lifecycle.set(state, self._reason(state, faults), faults)
                    self._heartbeat(now)
                    self.notifier.pet_watchdog(now)
                    self._notify_status()
                    self.hub.wait_for_change(version, 0.01)
                    continue
                self._t_sim = max(t_next, imu.time_boot_s)  # the plant's simulated time
                self._period_measured = now - last_start
                last_start = now
                self._seq = fb.seq
                if not imu_new:
                    self.timing.lockstep_imu_missing += 1
                imu_had = imu_new
                self._cycle(now, self._t_sim, view, True, imu_age, assessed)
                self._service_commands()
                answered = fb.seq
                imu_wait.answered()
                imu_time_used = max(imu_time_used, imu.time_boot_s)
                last_send = answered_at = time.monotonic()
                self._compute_time = last_send - now
                self.timing.cycles += 1
                continue
            refused = self._refused_sample(view, answered, answered_at, now)
            if refused is not None and imu is not None:
                # Its feedback set never completes: answer it with the current reaction
                # (the feedback faults brake), or the plant waits for it forever.
                self._plant_back()
                self._t_sim += self.period
                self._seq = refused
                imu_age = max(0.0, self._t_sim - imu.time_boot_s)
                self._cycle(now, self._t_sim, view, sample_fresh=True, imu_age=imu_age)
                self._service_commands()
                answered = refused
                imu_wait.answered()
                imu_time_used = max(imu_time_used, imu.time_boot_s)
                last_send = answered_at = time.monotonic()
                self.timing.lockstep_refused_answered += 1
                self.timing.cycles += 1
                continue
            lost = answered is not None and now - answered_at > LOCKSTEP_STALL_S
            if lost and answered is not None and now - last_send > resend_after:
                # No new sample for LOCKSTEP_STALL_S (measured from the last answer, which
                # the resends do not move): the plant is lost. Brake: disabled zeros for the
                # sample answered last, so that a plant still waiting for that answer applies
                # the brakes, and the telemetry carries the fault.
                if not self._plant_lost:
                    self._plant_lost = True
                    self._plant_lost_episodes += 1
                self._seq = answered
                self._cycle(now, self._t_sim, view)
                last_send = now
            elif answered is not None and now - last_send > resend_after and self._last_frames:
                self.hub.send(self._last_frames)  # the plant may have lost a command frame
                self.timing.resends += 1
                last_send = now
            # Keep the lifecycle, heartbeat and watchdog alive while the plant has not sent
            # its first sample.
            if answered is None:
                state, faults = self.assess(view, now)
                if state != State.RUNNING:
                    self.lifecycle.set(state, self._reason(state, faults), faults)
            self._heartbeat(now)
            self.notifier.pet_watchdog(now)
            self._notify_status()
            self.hub.wait_for_change(version, 0.01)

    def _plant_back(self) -> None:
        """Lockstep: a new sample came; a lost plant is back (its fault clears)."""
        if self._plant_lost:
            self._plant_lost = False
            log.warning("the lockstep plant is back: %s cleared", PLANT_LOST)

    def _refused_sample(
        self, view: SensorView, answered: int | None, answered_at: float, now: float
    ) -> int | None:
        """Lockstep: the seq of the plant's next sample if its feedback set was refused.

        The plant publishes sample k + 1 once it has the command for k, so the next sample is
        ``answered + 1`` and its frames come after the answer (`answered_at`, monotonic [s]).
        It counts as refused when such a frame came, `LOCKSTEP_REFUSED_GRACE_S` passed since
        the answer, its set is not complete, and the plausibility rules refused a set (a
        conflicting repeat, an implausible set) since the answer. A set that is merely
        incomplete (a lost frame) is not: the plant resends it. A corrupted frame may carry
        any seq, hence the checks against the answer's time.
        """
        if answered is None or now - answered_at < LOCKSTEP_REFUSED_GRACE_S:
            return None
        seq = next_seq(answered)
        seen = self.hub.frame_seen(seq)
        if seen is None or seen < answered_at:
            return None
        if view.feedback is not None and view.feedback.seq == seq:
            return None  # complete: answered as a fresh sample
        c = view.checks
        refused_at = max(
            [*c.feedback_conflict.values(), *c.feedback_implausible.values()], default=-math.inf
        )
        return seq if refused_at >= answered_at else None

    def _shutdown(self) -> None:
        """Safe stop: zero commands on the bus, STOPPING=1, links closed."""
        self.lifecycle.set(State.STOPPING, "stop requested", ())
        self.notifier.stopping("stopping: sending zero commands")
        now = time.monotonic()
        self._heartbeat(now, force=True)
        for _ in range(3):
            frames = self.hub.stop_frames(self._seq)
            self.hub.send(frames)
            self._seq = next_seq(self._seq)
            time.sleep(min(self.period, 0.01))
        if self.telemetry is not None:
            try:
                self.telemetry.close()
            except Exception as exc:
                log.error("telemetry close failed: %s", str(exc).splitlines()[0])
        if self.identifier is not None:
            self.identifier.close()
        counters = {k: v for k, v in self.counters().items() if v}
        self.hub.stop()
        log.info(
            "stopped after %d cycles (%d overruns, %d deadline misses, %d lockstep resends)",
            self.timing.cycles,
            self.timing.overruns,
            self.timing.deadline_misses,
            self.timing.resends,
        )
        log.info("counters: %s", " ".join(f"{k}={v}" for k, v in sorted(counters.items())))
        self.notifier.close()
