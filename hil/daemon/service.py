"""`hil run`: the controller daemon. A loop read -> decide -> update -> write around the law.

- read: a snapshot of the inputs (`SensorHub`), assembled into (q, qdot);
- decide: the commander (`hil.daemon.commander.Commander`): the safety rules
  (`SafetyMonitor`) name the faults, `hil.daemon.decision` (pure functions) gives the state
  and the reaction: the law (`DampingController.update(t, period,
  q, qdot)`), the law on held inputs (a bridged gap), a gravity-compensated hold
  (`controller.hold.GravityHold`), or disabled zeros (the drives brake);
- update, write: the command frames (with the period's sequence counter), the controller
  heartbeat (on a fixed grid; `hil.daemon.writer.CommandWriter`), the systemd watchdog,
  telemetry; operator commands go to `hil.daemon.commands.CommandHandler`.

Timing: one scheduler per mode (`hil.daemon.scheduler_realtime`, on `drivers.realtime`,
shared with the plant process; `hil.daemon.scheduler_lockstep`). The loop reads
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
import signal
import time
from types import FrameType
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from controller.damping import ControlOutput, DampingController
from controller.robust import RobustDampingController
from drivers.can.protocol import CanProtocol
from drivers.realtime import RealtimeSettings, apply_realtime
from hil.config import Config, as_dict
from hil.daemon.commander import Commander
from hil.daemon.commands import CommandHandler
from hil.daemon.controlled_stop import ControlledStop
from hil.daemon.counters import CounterRegistry
from hil.daemon.cycle_snapshot import cycle_snapshot
from hil.daemon.events import command_event, transition_event
from hil.daemon.factory import build_controller
from hil.daemon.identifier import IdentifierWorker, realtime_policy
from hil.daemon.latency import LoopLatencies
from hil.daemon.lifecycle import Lifecycle, State
from hil.daemon.loop_timing import LoopTiming
from hil.daemon.notify import Notifier
from hil.daemon.scheduler_lockstep import LockstepScheduler
from hil.daemon.scheduler_realtime import RealtimeScheduler
from hil.daemon.sensors import SensorView, sensor_hub
from hil.daemon.status_text import status_line, transition_reason
from hil.daemon.telemetry.snapshot import CycleSnapshot, LifecycleEvent
from hil.daemon.writer import CommandWriter
from hil.telemetry.auth import redact

log = logging.getLogger("hil.daemon")

Vector = NDArray[np.float64]


class Telemetry(Protocol):
    """What the loop needs from telemetry (`hil.daemon.telemetry.publisher.TelemetryService`)."""

    def start(self) -> None: ...

    def close(self) -> None: ...

    def on_cycle(self, snap: CycleSnapshot) -> None: ...

    def on_event(self, ev: LifecycleEvent) -> None: ...

    def take_commands(self) -> list[Any]: ...


def assemble_state(view: SensorView) -> tuple[Vector, Vector] | None:
    """(q, qdot) (12,) each from the newest IMU and CAN feedback, or None if either is missing."""
    fb, imu = view.feedback, view.imu
    if fb is None or imu is None:
        return None
    q = np.concatenate([imu.angles, fb.qm, fb.qr])
    qdot = np.concatenate([imu.rates, fb.qm_dot, fb.qr_dot])
    return q, qdot


class ControllerService:
    """The daemon. Construct, then `run()` (blocks until stopped; returns the exit status).

    Its parts: the inputs (`hub`), the commander (`commander`: assessment and reaction), the
    law (`controller`), the writes (`writer`), the operator's commands (`commands`), one
    scheduler for its timing mode (`scheduler`) and the counters each part registered
    (`registry`).
    """

    def __init__(
        self,
        cfg: Config,
        notifier: Notifier | None = None,
        telemetry: Telemetry | None = None,
        timing: str = "realtime",
    ) -> None:
        s = cfg.safety
        self.cfg = cfg
        self.period = cfg.period
        self.timing_mode = timing
        self.controller: DampingController = build_controller(cfg)
        self.protocol = CanProtocol()
        self.hub = sensor_hub(cfg, self.protocol)
        self.notifier = notifier or Notifier()
        self.telemetry = telemetry
        self.lifecycle = Lifecycle()
        self.lifecycle.subscribe(self._on_transition)
        self.timing = LoopTiming(period_measured=self.period)
        self.controlled_stop = ControlledStop(s.stop_hold_s)
        self.stop_event = self.controlled_stop.event
        self.started = time.monotonic()
        self._ready_sent = False
        self.commands = CommandHandler(
            self.controller, self.protocol, self.hub, on_answer=self._on_command
        )
        self.commander = Commander(s, self.controller, self.commands, self.hub)
        self.writer = CommandWriter(self.hub, self.lifecycle, 1.0 / s.heartbeat_rate_hz)
        self.realtime = RealtimeSettings.of(cfg.controller)
        self.latencies = LoopLatencies()
        #: the online identifier beside the loop (None when [identification] is off)
        self.identifier: IdentifierWorker | None = (
            IdentifierWorker(
                cfg.identification, self.controller.dynamics, self.period, self.controller.targets
            )
            if cfg.identification.enabled
            else None
        )
        sched = (
            self.controller.schedule
            if isinstance(self.controller, RobustDampingController)
            else None
        )
        if sched is not None:
            log.info(
                "gain schedule: %d entries, margin %.1f %% of the wire (masses known to %g %%)%s",
                len(sched.config.entries),
                sched.margin * 100,
                sched.config.masses_known * 100,
                "" if sched.can_fly() else ": wider than every entry, the box's gains fly",
            )
        self.scheduler: LockstepScheduler | RealtimeScheduler = (
            LockstepScheduler(self, cfg.plant.lockstep_resend_s)
            if timing == "lockstep"
            else RealtimeScheduler(self)
        )
        self.registry = CounterRegistry()
        for source in (
            self.hub.counters,
            self.commander.counters,
            self.writer.counters,
            self.timing.counters,
            lambda: {"notify_errors": self.notifier.errors},
            lambda: {} if self.identifier is None else self.identifier.counters(),
            self.latencies.counters,
        ):
            self.registry.register(source)

    # ---- signals ------------------------------------------------------------------
    def install_signal_handlers(self) -> None:
        """SIGTERM and SIGINT stop the loop cleanly."""

        def handler(signum: int, frame: FrameType | None) -> None:
            del frame
            if not self.stop_event.is_set():
                log.info("received %s: stopping", signal.Signals(signum).name)
            self.stop_event.set()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def stop(self) -> None:
        """Ask the loop to end (any thread)."""
        self.stop_event.set()

    # ---- lifecycle hooks ----------------------------------------------------------
    def _on_transition(self, new: State, old: State, faults: tuple[str, ...], reason: str) -> None:
        if self.telemetry is not None:
            self.telemetry.on_event(transition_event(self._now_t(), new, old, faults, reason))
        self.notifier.status(self._status_line())

    def _on_command(self, op: str, accepted: bool, message: str) -> None:
        """An operator command was answered: one event (``targets`` when it changed them)."""
        if self.telemetry is not None:
            event = command_event(self._now_t(), self.lifecycle, op, accepted, message)
            self.telemetry.on_event(event)

    def _status_line(self) -> str:
        st, hub = self.lifecycle, self.hub
        waiting = hub.can_waiting_reason or hub.imu_waiting_reason
        return status_line(st.state, st.faults, self.controller.law.name, 1 / self.period, waiting)

    def _reason(self, state: State, faults: tuple[str, ...], t: float | None = None) -> str:
        starting = self._status_line() if state == State.STARTING else ""
        return transition_reason(state, faults, t, starting)

    def status(self) -> dict[str, Any]:
        """The current status (the telemetry queryable answers it)."""
        tg = self.controller.targets
        return {
            "state": self.lifecycle.state.value,
            "faults": list(self.lifecycle.faults),
            "law": self.controller.law.name,
            "rate_hz": 1.0 / self.period,
            "timing_mode": self.timing_mode,
            "uptime": time.monotonic() - self.started,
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
        """Every cumulative counter of the daemon, flat (each part registers its own)."""
        return self.registry.collect()

    def config_dict(self) -> dict[str, Any]:
        """The active configuration as plain data, its secrets shown as ``<redacted>``."""
        return redact(as_dict(self.cfg))

    def _now_t(self) -> float:
        return self.scheduler.now_t()

    # ---- one cycle ----------------------------------------------------------------
    def assess(
        self,
        view: SensorView,
        now: float,
        sample_fresh: bool = False,
        imu_age: float | None = None,
    ) -> tuple[State, tuple[str, ...]]:
        """The state the safety rules ask for, and the faults (`Commander.assess`)."""
        return self.commander.assess(view, now, sample_fresh, imu_age)

    def cycle(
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
            assessed = self.commander.assess(view, now, sample_fresh, imu_age)
        qs = assemble_state(view)
        act = self.commander.react(t, self.period, assessed, qs, self.controlled_stop.under_way)
        if act.fresh and self.identifier is not None and qs is not None:
            # fresh inputs only: an append, no work
            self.identifier.offer(self.timing.cycles, t, *qs, self.controller.targets)
        ctrl = self.controller
        ident = self.identifier
        if (
            ident is not None
            and isinstance(ctrl, RobustDampingController)
            and ident.feed(ctrl)
            and ctrl.schedule is not None
        ):
            log.info("gain schedule: %s", ctrl.schedule.describe())
        lc = self.lifecycle
        if act.state != lc.state or act.faults != lc.faults:  # the reason is only read on a change
            lc.set(act.state, self._reason(act.state, act.faults, t), act.faults)
        if act.state == State.RUNNING and not self._ready_sent:
            self._ready_sent = True
            self.notifier.ready(self._status_line())
            log.info("ready: buses up and sensors fresh")
        self._write(act.u, act.enable, now)
        self.latencies.measure(view)
        self._publish(t, qs, act.out, act.u)
        self.latencies.cycle_work.add(time.perf_counter() - work_started)

    def _write(self, u: Vector, enable: bool, now: float) -> None:
        self.writer.write(u, enable, now)
        self.notifier.pet_watchdog(now)
        self._notify_status()

    def _notify_status(self) -> None:
        """The status line to systemd (sent when it changed; nothing to build without it)."""
        if self.notifier.enabled:
            self.notifier.status(self._status_line())

    def _publish(
        self, t: float, qs: tuple[Vector, Vector] | None, out: ControlOutput | None, u: Vector
    ) -> None:
        """Hand the cycle to telemetry (`cycle_snapshot`)."""
        if self.telemetry is None:
            return
        extra = self.identifier.fields if self.identifier is not None else {}
        self.telemetry.on_cycle(
            cycle_snapshot(t, qs, out, u, self.controller, self.lifecycle, self.timing, extra)
        )

    # ---- what the schedulers call between cycles ------------------------------------
    def service_commands(self) -> None:
        """Apply the operator requests that telemetry validated (never blocks)."""
        if self.telemetry is not None:
            self.commands.apply_all(self.telemetry.take_commands())

    def enter(self, state: State, faults: tuple[str, ...]) -> None:
        """Set the lifecycle to `state` with `faults` (its reason said)."""
        self.lifecycle.set(state, self._reason(state, faults), faults)

    def keep_alive(self, now: float, status: bool = True) -> None:
        """The heartbeat when due, the watchdog, and with `status` the status line."""
        self.writer.heartbeat(now)
        self.notifier.pet_watchdog(now)
        if status:
            self._notify_status()

    def stop_done(self, t: float) -> bool:
        """Whether the controlled stop is over at controller time `t` [s] (`ControlledStop`)."""
        return self.controlled_stop.done(t, self.lifecycle.state in (State.RUNNING, State.HOLDING))

    # ---- start and stop -------------------------------------------------------------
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
            self.scheduler.run()
        finally:
            self._shutdown()
        return 0

    def _shutdown(self) -> None:
        """Safe stop: zero commands on the bus, STOPPING=1, links closed."""
        self.lifecycle.set(State.STOPPING, "stop requested", ())
        self.notifier.stopping("stopping: sending zero commands")
        self.writer.heartbeat(time.monotonic(), force=True)
        for _ in range(3):
            self.writer.write_stop()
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
