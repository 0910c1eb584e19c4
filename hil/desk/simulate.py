"""The offline closed loop: the MuJoCo plant and the controller in one process, no buses.

The controller reads the plant's state each control period and its command is held for the
period (zero-order hold), exactly as the HIL chain does in lockstep but without wire
quantization. The platform's attitude and rates come through the configured IMU
(`hil.desk.offline_imu`: the virtual plant's bias, noise and latency model, seeded by
``plant.imu_seed``; with none of them the controller reads the exact state); masses and arm are
read exactly (or through the CAN encodings with ``wire``). `run_closed_loop` runs it in
memory (``hil campaign`` calls it); `simulate` also writes ``log.csv`` (the plant's ground
truth, never the measurements), ``run.json`` (what was run) and the paper-style figure.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from controller.damping import DampingController, Targets
from controller.robust import RobustDampingController, RobustDiagnostics
from description.names import NQ, NU, QP
from description.state_log import LOG_COLUMNS, RunTargets, StateLog, write_state_rows
from hil.config import Config
from hil.daemon.factory import build_controller
from hil.daemon.identifier import IdentifierWorker
from hil.desk.analysis import RunMetrics, analyse
from hil.desk.offline_imu import OfflineImu, imu_error_model, is_perfect
from hil.operator.figures import plot_run
from sim_bridge.plant import MujocoPlant, steps_per_period

Vector = NDArray[np.float64]

ProgressFn = Callable[[float, float], None]

# Where q, x_c, qdot and u sit in a row of LOG_COLUMNS.
_Q = slice(1, 1 + NQ)
_XC = slice(1 + NQ, 3 + NQ)
_QDOT = slice(3 + NQ, 3 + 2 * NQ)
_U = slice(3 + 2 * NQ, 3 + 2 * NQ + NU)


@dataclass(frozen=True)
class Scenario:
    """One run: how long, from where, to what.

    Attributes
    ----------
    duration
        Simulated time [s].
    gamma_des
        Yaw target [rad].
    qr_des : (7,)
        Arm targets [rad].
    initial_roll, initial_pitch
        Initial platform tilt [rad]; everything else starts at zero and at rest.
    payload_at, payload_mass
        A payload of `payload_mass` [kg] picked up at the arm's flange at `payload_at` [s]
        (`sim_bridge.plant.MujocoPlant.add_arm_payload`; the controller is not told); None: none.
    """

    duration: float
    gamma_des: float
    qr_des: tuple[float, ...]
    initial_roll: float = 0.0
    initial_pitch: float = 0.0
    payload_at: float | None = None
    payload_mass: float = 0.0

    def initial_state(self) -> Vector:
        q0 = np.zeros(12)
        q0[0] = self.initial_roll
        q0[1] = self.initial_pitch
        return q0


@dataclass(frozen=True)
class ClosedLoopRun:
    """One offline run, in memory.

    Attributes
    ----------
    law
        The law's name.
    log
        The plant's ground truth, one row per control period (the ``log.csv`` columns, full
        precision).
    measured : (N, 6)
        What the controller read of the platform at each row: roll, pitch, yaw [rad] and their
        rates [rad/s].
    targets
        What the controller drove to (q_m* on its own model).
    gains
        The law's gains.
    actuator_limits : (10,)
        The plant's actuator limits [N, N m], in the command's order.
    rail_travel
        The plant's rail travel [m].
    controller_saturations, plant_saturations
        Clamped commands, counted by the controller and by the plant.
    rail_guard_steps : (2,)
        Steps in which the rail guard acted, per mass.
    divergence_warnings
        Times MuJoCo found the state diverged and reset it (0 on a sane run).
    wall_time
        Wall-clock time of the loop [s].
    diagnostics
        The robust law's estimates and counters at the end (None under the paper's laws).
    """

    law: str
    log: StateLog
    measured: NDArray[np.float64]
    targets: RunTargets
    gains: dict[str, list[float]]
    actuator_limits: Vector
    rail_travel: float
    controller_saturations: int
    plant_saturations: int
    rail_guard_steps: list[int]
    divergence_warnings: int
    wall_time: float
    diagnostics: RobustDiagnostics | None = None


@dataclass(frozen=True)
class SimResult:
    """What `simulate` produced (`figure_path` None when it drew no figure)."""

    law: str
    out_dir: Path
    log_path: Path
    figure_path: Path | None
    targets: RunTargets
    metrics: RunMetrics
    wall_time: float
    controller_saturations: int
    plant_saturations: int


def write_run_info(path: Path, info: dict[str, object]) -> None:
    """Write ``run.json`` (targets and settings of a run) for later plotting."""
    path.write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")


def read_run_targets(path: Path) -> RunTargets | None:
    """Targets from a ``run.json`` beside a log, or None if there is none."""
    if not path.exists():
        return None
    data = json.loads(path.read_text(encoding="utf-8"))
    return RunTargets(
        gamma_des=float(data["gamma_des"]),
        qr_des=np.asarray(data["qr_des"], dtype=float),
        qm_star=np.asarray(data["qm_star"], dtype=float),
    )


def _divergence_warnings(plant: MujocoPlant) -> int:
    """How often MuJoCo found the state diverged (bad qpos, qvel or qacc) and reset it."""
    kinds = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL)
    return sum(
        int(plant.data.warning[int(k)].number) for k in (*kinds, mujoco.mjtWarning.mjWARN_BADQACC)
    )


def run_closed_loop(
    cfg: Config,
    law: str,
    scenario: Scenario,
    progress: ProgressFn | None = None,
    wire: bool = False,
) -> ClosedLoopRun:
    """Run `law` on `scenario` against the plant ``cfg.plant_model`` and keep it in memory.

    The controller uses ``cfg.model``; the IMU applies ``cfg.plant``'s error model
    (`hil.desk.offline_imu`). With `wire` the controller's inputs and outputs pass through the
    chain's wire encodings (`hil.desk.wire_loop.WireModel`), as in a lockstep HIL run; the IMU's
    errors apply before the MAVLink encoding.
    """
    ctrl = build_controller(cfg, law, np.asarray(scenario.qr_des), scenario.gamma_des)
    tg = ctrl.targets
    plant = MujocoPlant(cfg.plant_model, joint_damping=cfg.plant.joint_damping)
    plant.reset(scenario.initial_state())
    errors = imu_error_model(cfg.plant)
    imu = None if is_perfect(errors) else OfflineImu(errors)
    period = cfg.period
    n_sub = steps_per_period(period, plant.timestep)
    n_steps = round(scenario.duration / period)
    rows = np.empty((n_steps + 1, len(LOG_COLUMNS)))
    measured = np.empty((n_steps + 1, 6))
    started = time.monotonic()
    wire_model = None
    if wire:  # the codecs are imported only for the wire mode
        from hil.desk.wire_loop import wire_model as profile_wire

        wire_model = profile_wire(cfg)
    applied = np.zeros(NU)
    q_in, v_in = np.empty(NQ), np.empty(NQ)
    sensed = imu is not None or wire_model is not None  # the controller reads other than the truth
    readings: list[tuple[float, ...]] = []  # the IMU's, without the wire (rows of `measured`)
    com_xy = plant.data.subtree_com[0, :2]
    pick_up = scenario.payload_at
    identify = scheduling_identifier(cfg, ctrl)
    for k in range(n_steps + 1):
        t = k * period
        if pick_up is not None and t >= pick_up:
            plant.add_arm_payload(scenario.payload_mass)
            pick_up = None
        row = rows[k]
        q, v = row[_Q], row[_QDOT]  # the truth, read straight into the log row
        plant.read_state(q, v)
        reading = None if imu is None else imu.read(plant)
        if wire_model is not None:
            sample = None if reading is None else reading.sample
            q_in, v_in = wire_model.sense(plant, applied, sample)
            measured[k, :3], measured[k, 3:] = q_in[QP], v_in[QP]
        elif reading is not None:
            angles, rates = reading.angles, reading.rates
            q_in[:] = q
            v_in[:] = v
            q_in[0], q_in[1], q_in[2] = angles  # QP, entry by entry (cheaper than a slice)
            v_in[0], v_in[1], v_in[2] = rates
            readings.append(angles + rates)
        else:
            q_in, v_in = q, v  # a perfect IMU: `measured` is the truth, copied after the loop
        command = ctrl.update(t, period, q_in, v_in)
        if identify is not None:
            identify(k, t, q_in, v_in)
        u = command.u if wire_model is None else wire_model.actuate(command.u)
        applied = plant.apply(u)
        row[0] = t
        row[_XC] = com_xy  # the plant's CoM (`MujocoPlant.centre_of_mass`), a view
        row[_U] = applied
        if k == n_steps:
            break
        plant.step(n_sub)
        if progress is not None and k % 200 == 0:
            progress(t, scenario.duration)
    if progress is not None:
        progress(scenario.duration, scenario.duration)
    _fill_measured(measured, rows, sensed, readings)
    return _closed_loop_run(law, cfg, ctrl, tg, plant, rows, measured, started)


def scheduling_identifier(
    cfg: Config, ctrl: DampingController
) -> Callable[[int, float, Vector, Vector], None] | None:
    """What feeds the robust law's gain schedule in an offline loop: per cycle (counter, time
    [s], q and qdot (12,) as the controller read them) the identifier's step, run in the loop's
    own thread (compiled where numba is importable), and its estimate to the schedule; None
    without a schedule."""
    if not isinstance(ctrl, RobustDampingController) or ctrl.schedule is None:
        return None
    robust = ctrl
    ident = IdentifierWorker(cfg.identification, ctrl.dynamics, cfg.period, ctrl.targets)
    if cfg.identification.compiled:
        ident.compile_now()

    def step(cycle: int, t: float, q: Vector, qdot: Vector) -> None:
        ident.offer(cycle, t, q.copy(), qdot.copy(), robust.targets)
        ident.take_pending()
        ident.feed(robust)

    return step


def _fill_measured(
    measured: Vector, rows: Vector, sensed: bool, readings: list[tuple[float, ...]]
) -> None:
    """Complete `measured` after the loop: the truth's rows, or the IMU's `readings`.

    Parameters
    ----------
    measured : (N, 6)
        What the controller read: roll, pitch, yaw [rad] and their rates [rad/s]; filled
        here unless the loop wrote it through the wire.
    rows : (N, len(LOG_COLUMNS))
        The log rows of the run (the plant's ground truth).
    sensed
        Whether the controller read other than the truth (an IMU error model or the wire).
    readings
        The IMU's readings without the wire, one per row (empty when the wire wrote them).
    """
    if not sensed:
        measured[:, :3], measured[:, 3:] = rows[:, _Q][:, QP], rows[:, _QDOT][:, QP]
    elif readings:
        measured[:] = readings


def _closed_loop_run(
    law: str,
    cfg: Config,
    ctrl: DampingController,
    tg: Targets,
    plant: MujocoPlant,
    rows: Vector,
    measured: Vector,
    started: float,
) -> ClosedLoopRun:
    """The `ClosedLoopRun` of a finished loop: its log, targets, gains and counters.

    Parameters
    ----------
    law
        The law's name.
    cfg
        The run's configuration (the plant's rail travel [m]).
    ctrl, plant
        The controller and the plant, as the loop left them.
    tg
        The controller's targets when the loop began.
    rows : (N, len(LOG_COLUMNS))
        The log rows of the run (the plant's ground truth).
    measured : (N, 6)
        What the controller read: roll, pitch, yaw [rad] and their rates [rad/s].
    started
        `time.monotonic` when the loop began [s].
    """
    log = StateLog({name: rows[:, i].copy() for i, name in enumerate(LOG_COLUMNS)})
    return ClosedLoopRun(
        law=law,
        log=log,
        measured=measured,
        targets=RunTargets(gamma_des=tg.gamma_des, qr_des=tg.qr_des, qm_star=tg.qm_star),
        gains=ctrl.law.gains(),
        actuator_limits=plant.actuator_limits(),
        rail_travel=cfg.plant_model.rail_travel,
        controller_saturations=int(ctrl.saturation_counts.sum()),
        plant_saturations=plant.saturation.total,
        rail_guard_steps=[int(n) for n in ctrl.rail_guard_counts],
        divergence_warnings=_divergence_warnings(plant),
        wall_time=time.monotonic() - started,
        diagnostics=ctrl.diagnostics() if isinstance(ctrl, RobustDampingController) else None,
    )


def write_state_log(log: StateLog, path: Path, every: int = 1) -> int:
    """Write an in-memory `log` as a ``log.csv`` (`description.state_log` format) in one go.

    Every `every`-th row is written, from the first; returns the number written.
    """
    return write_state_rows(path, log.stack(LOG_COLUMNS), every)


def simulate(
    cfg: Config,
    law: str,
    scenario: Scenario,
    out_dir: str | Path,
    progress: ProgressFn | None = None,
    wire: bool = False,
    log_every: int = 1,
    figure: bool = True,
) -> SimResult:
    """Run `law` on `scenario` and write the log, run.json and figure into `out_dir`.

    See `run_closed_loop` for the loop, the IMU and `wire`. ``log.csv`` gets every
    `log_every`-th control period (1: all of them, the default), written once at the end;
    the figure and the metrics use every period of the run in memory. ``figure=False`` draws
    no figure (batch runs: drawing it costs about as much as a 20 s run's loop).
    """
    if isinstance(log_every, bool) or not isinstance(log_every, int) or log_every < 1:
        raise ValueError(f"log_every must be a positive whole number of periods, got {log_every!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = run_closed_loop(cfg, law, scenario, progress=progress, wire=wire)
    log_path = out / "log.csv"
    write_state_log(run.log, log_path, log_every)
    tg = run.targets
    p = cfg.plant
    write_run_info(
        out / "run.json",
        {
            "law": law,
            "gains": run.gains,
            "gamma_des": tg.gamma_des,
            "qr_des": tg.qr_des.tolist(),
            "qm_star": tg.qm_star.tolist(),
            "duration": scenario.duration,
            "initial_roll": scenario.initial_roll,
            "initial_pitch": scenario.initial_pitch,
            "rate_hz": cfg.controller.rate_hz,
            "wire": wire,
            "log_every": log_every,
            "imu": {
                "noise_rad": p.imu_noise_rad,
                "rate_noise_rad_s": p.imu_rate_noise_rad_s,
                "bias_rad": list(p.imu_bias_rad),
                "latency_s": p.imu_latency_s,
                "seed": p.imu_seed,
            },
            "controller_saturations": run.controller_saturations,
            "plant_saturations": run.plant_saturations,
            "rail_guard_steps": run.rail_guard_steps,
        },
    )
    figure_path = plot_run(run.log, out / f"{law}.png", f"law: {law}", tg) if figure else None
    return SimResult(
        law=law,
        out_dir=out,
        log_path=log_path,
        figure_path=figure_path,
        targets=tg,
        metrics=analyse(run.log, tg),
        wall_time=run.wall_time,
        controller_saturations=run.controller_saturations,
        plant_saturations=run.plant_saturations,
    )
