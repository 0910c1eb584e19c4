"""The online identifier in the daemon: a worker thread beside the loop, fed by a bounded queue.

`controller.identification.OnlineIdentifier` (an EKF per tilt axis on the CoM swing, the CoM
depth ``L_c``, the masses' share ``S`` and the CoM offset ``c``) estimates what makes the
model's CoM wrong. Here it runs on the cycles the loop acted on, without the loop paying for it:

- **the loop's side** (`IdentifierWorker.offer`, every acting cycle): an append of references
  to the cycle's own arrays to a bounded `collections.deque` (atomic under the GIL, no lock),
  every `IdentificationConfig.decimation`-th cycle; when the worker falls behind, the oldest
  samples are dropped and counted (``identify_drops``). The latest estimate comes back as a
  dict of `CycleSnapshot` fields that the worker replaces whole (`fields`); the loop reads the
  reference, nothing is computed on its side.
- **the worker thread** (``hil-identify``): per sample the model's arm and yaw CoM
  (`controller.identification.other_com`, pinocchio) and the filter step, then every
  `ESTIMATE_EVERY_S` of controller time the estimate with its 1-sigma. A sample that does not
  follow the previous one (a drop, a hold, a fault, lost periods) restarts the swing states
  (the parameters are kept: ``identify_gaps``). A change of the targets moves the operating
  point: the model's pendulum is linearized again there and the parameters' deviations from
  the model are carried over (the CoM offset starts again from its prior).
- **start-up**: the worker starts at once on the plain numpy filter step (no numba imported on
  the loop's path). With `IdentificationConfig.compiled`, a second thread
  (``hil-identify-compile``) compiles the numba step (13-21 s the first time, or loads it from
  numba's on-disk cache in under a second; ``NUMBA_CACHE_DIR`` says where), and the worker
  switches to it between two samples; the estimates are the same either way.
- **scheduling**: the worker is started from the loop's thread once its scheduling is set, so
  it runs at the loop's priority, as the telemetry publisher does: below it, a thread that holds
  the GIL can be preempted by any other load of the machine and the loop then waits for the
  GIL until that thread runs again (docs/telemetry.md, "Identified parameters"). It takes one
  sample at a time and yields the CPU and the GIL after each (`os.sched_yield`). Even so it
  costs a real-time loop lost periods under load, so the daemon runs it beside a SCHED_FIFO/RR
  loop (the deployed unit) only with `IdentificationConfig.realtime`; and then it never
  compiles in-process (a compile holds the GIL for seconds): plain numpy, said in a log line.
"""

from __future__ import annotations

import logging
import math
import os
import threading
from collections import deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.damping import Targets
from controller.dynamics import PlatformDynamics
from controller.equilibrium import equilibrium_state
from controller.identification import (
    Identified,
    OnlineIdentifier,
    PendulumModel,
    other_com,
)
from controller.robust import RobustDampingController
from description.names import QM
from hil.config import IdentificationConfig

Vector = NDArray[np.float64]

log = logging.getLogger("hil.daemon.identify")

#: The estimate (with its 1-sigma) is worked out this often, in controller time [s].
ESTIMATE_EVERY_S = 0.1
#: How long the worker waits for a sample before it looks again [s].
_POLL_S = 0.05
#: Parameter states of the filter (``L_c``, ``S``) carried over to a new operating point.
_CARRIED = slice(2, 4)


def realtime_policy() -> bool:
    """Whether the calling thread runs under a real-time policy (SCHED_FIFO, SCHED_RR)."""
    return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)


def estimate_fields(est: Identified, model: PendulumModel, compiled: bool) -> dict[str, Any]:
    """The `CycleSnapshot` fields of one estimate: each identified figure, its 1-sigma and the
    model's (`hil.telemetry.messages.State`, ``ident_*`` and ``model_*``)."""
    return {
        "ident_wire_length": float(est.wire_length),
        "ident_wire_length_sigma": float(est.wire_length_sigma),
        "model_wire_length": float(model.wire_length),
        "ident_com_depth": est.com_depth.tolist(),
        "ident_com_depth_sigma": est.com_depth_sigma.tolist(),
        "model_com_depth": model.com_depth.tolist(),
        "ident_mass_share": est.mass_share.tolist(),
        "ident_mass_share_sigma": est.mass_share_sigma.tolist(),
        "model_mass_share": model.mass_share.tolist(),
        "ident_masses": est.masses.tolist(),
        "ident_masses_sigma": est.masses_sigma.tolist(),
        "model_masses": model.masses.tolist(),
        "ident_offset": est.offset.tolist(),
        "ident_offset_sigma": est.offset_sigma.tolist(),
        "ident_samples": int(est.samples),
        "ident_excited": int(est.excited),
        "ident_residual_ratio": float(est.residual_ratio),
        "ident_compiled": compiled,
    }


class IdentifierWorker:
    """The identifier's thread and its queue (module docstring).

    Parameters
    ----------
    cfg
        ``[identification]``.
    dynamics
        The controller's model.
    period
        The control period [s]; the identifier's sample period is `decimation` of them.
    targets
        The targets at start: the first operating point.
    """

    def __init__(
        self,
        cfg: IdentificationConfig,
        dynamics: PlatformDynamics,
        period: float,
        targets: Targets,
    ) -> None:
        self.cfg = cfg
        self.dynamics = dynamics
        self.period = period
        self.sample_period = period * cfg.decimation
        # ---- shared with the loop (appends only on its side) ----
        self._queue: deque[tuple[int, float, Vector, Vector, Targets]] = deque(
            maxlen=cfg.queue_size
        )
        self._offered = 0
        #: the latest estimate as `CycleSnapshot` fields ({} before the first); replaced whole
        self.fields: dict[str, Any] = {}
        #: the latest estimate, its controller time [s] and the filter's generation (None
        #: before the first); replaced whole, for the loop to hand to the gain schedule (`feed`)
        self.latest: tuple[float, Identified, int] | None = None
        self._fed: tuple[float, Identified, int] | None = None
        self._carrying = False  # the controller read a weight at the flange (`feed`)
        # restarts from the prior: the loop asks for generation `_wanted`, the worker's filter
        # is generation `restarts`; an estimate of an older one is never fed
        self._wanted = 0
        self.restarts = 0
        # ---- the worker's own ----
        self._taken_seq = 0
        self.samples = 0
        self.drops = 0
        self.gaps = 0
        self.operating_points = 0
        self._ident = self._identifier(targets, None)
        self._targets = targets
        self._last_t = -math.inf
        self._last_qm_dot: Vector | None = None
        self._next_estimate = -math.inf
        self._compiled_ready = threading.Event()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    # ---- the loop's side ---------------------------------------------------------------

    def offer(self, cycle: int, t: float, q: Vector, qdot: Vector, targets: Targets) -> None:
        """Hand over one acting cycle's measurement (cycle counter, controller time [s], q and
        qdot (12,), the targets); never blocks, never computes. The arrays must not be
        modified afterwards (the loop makes new ones every cycle)."""
        if cycle % self.cfg.decimation:
            return
        self._offered += 1
        self._queue.append((self._offered, t, q, qdot, targets))

    def feed(self, ctrl: RobustDampingController) -> bool:
        """Hand the latest estimate, if new, to the controller's gain schedule (the loop's
        thread: the controller is its own); True when the schedule changed the gains.

        A weight picked up or set down at the flange (`RobustDampingController.carrying`)
        changes the CoM the filter models: it starts again from its prior."""
        if ctrl.carrying != self._carrying:
            self._carrying = ctrl.carrying
            self._wanted += 1
        latest = self.latest
        if latest is None or latest is self._fed or latest[2] < self._wanted:
            return False
        self._fed = latest
        t, est, _ = latest
        return ctrl.identified(t, est.wire_length, est.wire_length_sigma)

    def take_pending(self) -> None:
        """Work through the samples offered so far in the caller's thread (an offline loop
        that runs no worker thread)."""
        while self._queue:
            self._take(*self._queue.popleft())

    def compile_now(self) -> bool:
        """Switch to the compiled filter step in the caller's thread (seconds the first time;
        numba's cache after); False where numba is missing (the plain step goes on)."""
        try:
            return self._ident.use_compiled()
        except Exception as exc:  # numba missing or failing: the plain step goes on
            log.warning("identifier: no compiled filter step (%s): plain numpy", exc)
            return False

    def counters(self) -> dict[str, int]:
        """``identify_*`` counters for the daemon's status."""
        return {
            "identify_samples": self.samples,
            "identify_drops": self.drops,
            "identify_gaps": self.gaps,
            "identify_operating_points": self.operating_points,
            "identify_restarts": self.restarts,
            "identify_compiled": int(self._ident.compiled),
        }

    # ---- lifecycle -----------------------------------------------------------------------

    def start(self) -> None:
        """Start the worker thread, from the loop's thread once its scheduling is set (the
        worker inherits it); with `IdentificationConfig.compiled`, and only where that thread
        is not under a real-time policy, the compile thread too."""
        if self._threads:
            return
        self._stop.clear()
        threads = [threading.Thread(target=self._run, name="hil-identify", daemon=True)]
        if self.cfg.compiled and realtime_policy():
            log.info(
                "identifier: the loop runs under a real-time policy: the filter step runs as "
                "plain numpy (compiling it in this process would hold the GIL for seconds)"
            )
        elif self.cfg.compiled:
            threads.append(
                threading.Thread(target=self._compile, name="hil-identify-compile", daemon=True)
            )
        self._threads = threads
        for th in threads:
            th.start()

    def close(self, timeout_s: float = 1.0) -> None:
        """Stop the worker (a compile under way is left to finish in its daemon thread)."""
        self._stop.set()
        for th in self._threads:
            if th.name == "hil-identify":
                th.join(timeout_s)
        self._threads = []

    @property
    def compiled(self) -> bool:
        """Whether the filter step runs compiled now."""
        return self._ident.compiled

    # ---- the worker thread ---------------------------------------------------------------

    def _compile(self) -> None:
        """Compile (or load from numba's cache) the filter step, off the worker's samples."""
        try:
            probe = OnlineIdentifier(self._ident.model, self.sample_period, compiled=True)
        except Exception as exc:  # numba missing or failing: the plain step goes on
            log.warning("identifier: no compiled filter step (%s): plain numpy", exc)
            return
        if probe.compiled:
            self._compiled_ready.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                item = self._queue.popleft()
            except IndexError:
                self._stop.wait(_POLL_S if not self._queue else 0.0)
                continue
            try:
                self._take(*item)
            except Exception:  # never worth the daemon: the estimates stop, the loop goes on
                log.exception("identifier failed; it stops (the loop goes on)")
                self.fields = {}
                return
            # one sample at a time: the GIL and, at the loop's own priority on its CPU, the
            # CPU go back to the loop between two (sched_yield releases both)
            os.sched_yield()

    def _take(self, seq: int, t: float, q: Vector, qdot: Vector, targets: Targets) -> None:
        """One sample: the operating point, the gap check, the filter step, the estimate."""
        dropped = seq - self._taken_seq - 1
        self._taken_seq = seq
        self.drops += max(0, dropped)
        if self._compiled_ready.is_set() and not self._ident.compiled:
            self._ident.use_compiled()
            log.info("identifier: the filter step runs compiled now")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qdot))):
            self._last_t = -math.inf
            return
        if self.restarts < self._wanted:
            self.restarts = self._wanted
            compiled = self._ident.compiled
            self._ident = self._identifier(targets, None)
            if compiled:
                self._ident.use_compiled()  # loaded in this process already: no compile
            self._targets = targets
            self._last_t = -math.inf
        elif targets is not self._targets:
            self._ident = self._identifier(targets, self._ident)
            self._targets = targets
            self._last_t = -math.inf
        follows = abs(t - self._last_t - self.sample_period) < 0.5 * self.period
        if not follows and self._last_t > -math.inf:
            self.gaps += 1
            self._ident.restart_swing()
        qm_dot = qdot[QM]
        e_ddot = (
            (qm_dot - self._last_qm_dot) / self.sample_period
            if follows and self._last_qm_dot is not None
            else np.zeros(2)
        )
        self._last_t, self._last_qm_dot = t, qm_dot
        qm_ref = targets.qm_star
        w, w_dot = other_com(self.dynamics, q, qdot, qm_ref)
        self._ident.update(q[:2], qdot[:2], q[QM] - qm_ref, qm_dot, e_ddot, w, w_dot)
        self.samples += 1
        if t >= self._next_estimate or t < self._next_estimate - 2 * ESTIMATE_EVERY_S:
            self._next_estimate = t + ESTIMATE_EVERY_S
            ident = self._ident
            est = ident.estimate()
            self.fields = estimate_fields(est, ident.model, ident.compiled)
            self.latest = (t, est, self.restarts)

    def _identifier(self, targets: Targets, before: OnlineIdentifier | None) -> OnlineIdentifier:
        """A filter at the operating point of `targets` (the model's balancing point there),
        with `before`'s parameter deviations from its model carried over."""
        dyn = self.dynamics
        q0 = equilibrium_state(targets.qm_star, targets.qr_des, targets.gamma_des)
        model = PendulumModel.from_dynamics(dyn, q0)
        cfg = self.cfg
        ident = OnlineIdentifier(
            model,
            self.sample_period,
            attitude_noise=cfg.attitude_noise_rad,
            rate_noise=cfg.rate_noise_rad_s,
            delay_samples=max(0, round(cfg.imu_latency_s / self.sample_period)),
            compiled=False,
        )
        if before is None:
            return ident
        self.operating_points += 1
        if before.compiled:
            ident.use_compiled()  # loaded in this process already: no compile
        old = before.model
        ident.s[:, 2] = model.com_depth + (before.s[:, 2] - old.com_depth)
        ident.s[:, 3] = model.mass_share + (before.s[:, 3] - old.mass_share)
        ident.P[:, _CARRIED, _CARRIED] = before.P[:, _CARRIED, _CARRIED]
        ident.samples, ident.excited = before.samples, before.excited
        return ident  # the offset keeps its prior: it is not carried over
