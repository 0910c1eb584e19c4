"""The lockstep scheduler: one command per sample of a lockstep plant, on the plant's time."""

from __future__ import annotations

import math
import time

from drivers.can.sequence import next_seq
from drivers.mavlink.receiver import AttitudeSample
from hil.daemon.decision import LockstepImuWait
from hil.daemon.lifecycle import State
from hil.daemon.policy import LOCKSTEP_STALL_S
from hil.daemon.scheduling import DaemonLoop
from hil.daemon.sensors import SensorView

#: How long a new feedback sample waits for its IMU message [s], when the previous sample had
#: one, and when it did not (an IMU already missing is not waited for long).
LOCKSTEP_IMU_GRACE_S = 0.05
LOCKSTEP_IMU_GRACE_MISSING_S = 0.005

#: How long a sample whose feedback set the plausibility rules refused (a second sender, a
#: corrupted frame whose resend conflicts) waits before it is answered anyway, with the
#: command of the current reaction (it never completes, and an unanswered sample stalls the
#: plant) [s].
LOCKSTEP_REFUSED_GRACE_S = 0.005


class LockstepScheduler:
    """One command per plant sample; see the module docstring of sim_bridge.process.

    A sample is new when its feedback seq differs from the one answered. Its IMU message
    (same plant step, stamped with the step's simulated time) normally comes with it; when it
    does not within `LOCKSTEP_IMU_GRACE_S`, the sample is answered without it: time advances
    by one period, the IMU's age is counted in simulated time, and the safety rules and the
    policy see a late IMU as in real time (bridge, then hold). A sample whose feedback set
    the plausibility rules refuse is answered with the current reaction. No new sample for
    `LOCKSTEP_STALL_S` is a lost plant (braked); until then the last commands are resent
    every `resend_after`.

    Parameters
    ----------
    loop
        The daemon.
    resend_after
        How long the plant may leave a command unanswered before it is sent again [s].
    """

    def __init__(self, loop: DaemonLoop, resend_after: float) -> None:
        self.loop = loop
        self.t_sim = 0.0  # the plant's simulated time [s]
        self._resend_after = resend_after
        self._answered: int | None = None  # seq of the sample last answered
        self._imu_time_used = -math.inf  # stamp of the IMU sample last used [s]
        self._imu_had = True  # the previous sample had its IMU message
        self._imu_wait = LockstepImuWait(LOCKSTEP_IMU_GRACE_S, LOCKSTEP_IMU_GRACE_MISSING_S)
        self._last_send = self._answered_at = self._last_start = time.monotonic()

    def now_t(self) -> float:
        """Controller time [s]: the plant's simulated time."""
        return self.t_sim

    def run(self) -> None:
        """Answers the plant's samples until the controlled stop is over."""
        loop = self.loop
        hub = loop.hub
        self._last_send = self._answered_at = self._last_start = time.monotonic()
        while not loop.stop_done(self.t_sim):
            version = hub.version  # read before the view: no change can slip between
            view = hub.view()
            now = time.monotonic()
            fb, imu = view.feedback, view.imu
            seq = None if fb is None else fb.seq
            if seq is not None and seq != self._answered and imu is not None:
                loop.commander.plant_back()
                self._fresh(view, seq, imu, now, version)
                continue
            refused = self._refused_sample(view, now)
            if refused is not None and imu is not None:
                loop.commander.plant_back()
                self._answer_refused(view, refused, imu, now)
                continue
            self._idle(view, now, version)

    def _fresh(
        self, view: SensorView, seq: int, imu: AttitudeSample, now: float, version: int
    ) -> None:
        """A new sample: answer it once its IMU message is there (or late), and the daemon is
        ready; else wait for a change."""
        loop = self.loop
        period = loop.period
        first = self._answered is None
        t_next = imu.time_boot_s if first else self.t_sim + period
        imu_new = imu.time_boot_s > max(self._imu_time_used, t_next - period / 2) + 1e-6
        if not imu_new and (first or self._imu_wait.keep_waiting(seq, now, self._imu_had)):
            loop.keep_alive(now, status=False)
            loop.hub.wait_for_change(version, 0.01 if first else 0.002)
            return
        imu_age = max(0.0, t_next - imu.time_boot_s)
        assessed = loop.assess(view, now, sample_fresh=True, imu_age=imu_age)
        state, faults = assessed
        if state in (State.STARTING, State.WAITING):
            # Not ready: leave the sample unanswered (the plant holds and resends it), so that
            # the run starts with the law's first command, as offline.
            loop.enter(state, faults)
            loop.keep_alive(now)
            loop.hub.wait_for_change(version, 0.01)
            return
        self.t_sim = max(t_next, imu.time_boot_s)
        loop.timing.period_measured = now - self._last_start
        self._last_start = now
        loop.writer.seq = seq
        if not imu_new:
            loop.timing.lockstep_imu_missing += 1
        self._imu_had = imu_new
        loop.cycle(now, self.t_sim, view, True, imu_age, assessed)
        loop.service_commands()
        self._answered_now(seq, imu)
        loop.timing.compute_time = self._last_send - now
        loop.timing.cycles += 1

    def _answer_refused(self, view: SensorView, seq: int, imu: AttitudeSample, now: float) -> None:
        """Sample `seq`, whose feedback set never completes: answer it with the current
        reaction (the feedback faults brake), or the plant waits for it forever."""
        loop = self.loop
        self.t_sim += loop.period
        loop.writer.seq = seq
        imu_age = max(0.0, self.t_sim - imu.time_boot_s)
        loop.cycle(now, self.t_sim, view, sample_fresh=True, imu_age=imu_age)
        loop.service_commands()
        self._answered_now(seq, imu)
        loop.timing.lockstep_refused_answered += 1
        loop.timing.cycles += 1

    def _answered_now(self, seq: int, imu: AttitudeSample) -> None:
        self._answered = seq
        self._imu_wait.answered()
        self._imu_time_used = max(self._imu_time_used, imu.time_boot_s)
        self._last_send = self._answered_at = time.monotonic()

    def _idle(self, view: SensorView, now: float, version: int) -> None:
        """No sample to answer: brake a lost plant, resend when due, keep the daemon alive,
        and wait for a change."""
        loop = self.loop
        answered = self._answered
        resend_due = answered is not None and now - self._last_send > self._resend_after
        if resend_due and answered is not None and now - self._answered_at > LOCKSTEP_STALL_S:
            # No new sample for LOCKSTEP_STALL_S (measured from the last answer, which the
            # resends do not move): the plant is lost. Brake: disabled zeros for the sample
            # answered last, so that a plant still waiting for that answer applies the brakes,
            # and the telemetry carries the fault.
            loop.commander.plant_gone()
            loop.writer.seq = answered
            loop.cycle(now, self.t_sim, view)
            self._last_send = now
        elif resend_due and loop.writer.resend():  # the plant may have lost a command frame
            loop.timing.resends += 1
            self._last_send = now
        # Keep the lifecycle, heartbeat and watchdog alive while the plant has not sent its
        # first sample.
        if answered is None:
            state, faults = loop.assess(view, now)
            if state != State.RUNNING:
                loop.enter(state, faults)
        loop.keep_alive(now)
        loop.hub.wait_for_change(version, 0.01)

    def _refused_sample(self, view: SensorView, now: float) -> int | None:
        """The seq of the plant's next sample if its feedback set was refused.

        The plant publishes sample k + 1 once it has the command for k, so the next sample is
        ``answered + 1`` and its frames come after the answer (monotonic [s]). It counts as
        refused when such a frame came, `LOCKSTEP_REFUSED_GRACE_S` passed since the answer,
        its set is not complete, and the plausibility rules refused a set (a conflicting
        repeat, an implausible set) since the answer. A set that is merely incomplete (a lost
        frame) is not: the plant resends it. A corrupted frame may carry any seq, hence the
        checks against the answer's time.
        """
        answered, answered_at = self._answered, self._answered_at
        if answered is None or now - answered_at < LOCKSTEP_REFUSED_GRACE_S:
            return None
        seq = next_seq(answered)
        seen = self.loop.hub.frame_seen(seq)
        if seen is None or seen < answered_at:
            return None
        if view.feedback is not None and view.feedback.seq == seq:
            return None  # complete: answered as a fresh sample
        c = view.checks
        refused_at = max(
            [*c.feedback_conflict.values(), *c.feedback_implausible.values()], default=-math.inf
        )
        return seq if refused_at >= answered_at else None
