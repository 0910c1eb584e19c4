"""`hil identify`: the online identifier (`controller.identification`) run on a recording.

Reads a telemetry recording (MCAP, `hil record`: the state messages carry q and qdot as the
controller measured them, the IMU's attitude included, and the daemon's configuration) or a
state log (CSV, `hil plant` / `hil simulate`: the plant's truth, so the tilt is exact), feeds
every sample of ``[--from, --to]`` through `OnlineIdentifier` as the controller would, and
prints a ``[model]`` TOML table: the wire length and the two masses the estimates imply, each
with its 1-sigma as a comment, and the CoM offset, which no single key holds, as a comment.

The model (the prior, and the map from the estimates back to keys) is ``--config``'s
``[model]``, else the recording's own configuration, else the defaults. The operating point is
the arm pose and yaw at the end of the window, with the masses' reference at the model's
balancing point for it.

Light at import (``hil identify --help`` loads no numpy, pinocchio or MuJoCo).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.errors import UsageError

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from controller.dynamics import PlatformDynamics
    from controller.identification import Identified, PendulumModel
    from description.params import SystemParams
    from description.state_log import StateLog

#: Fewest samples in the window worth identifying from.
MIN_SAMPLES = 200
#: Shortest window [s]: a few swing periods' worth of a 10 m pendulum.
MIN_DURATION = 10.0

HELP = "estimate wire length, mass shares and CoM offset from a recording (MCAP or CSV)"


@dataclass(frozen=True)
class IdentifyRun:
    """`identify_log`'s result.

    Attributes
    ----------
    estimate
        At the end of the window.
    checkpoints
        At each requested time [s] inside the window, by that time.
    model
        The model's pendulum the estimator started from.
    t_from, t_to
        The window used [s].
    samples
        Samples in it.
    sample_period
        The median spacing of the samples [s].
    """

    estimate: Identified
    checkpoints: dict[float, Identified]
    model: PendulumModel
    t_from: float
    t_to: float
    samples: int
    sample_period: float


def identify_log(
    log: StateLog,
    params: SystemParams,
    measured: NDArray[np.float64] | None = None,
    t_from: float | None = None,
    t_to: float | None = None,
    checkpoints: tuple[float, ...] = (),
    attitude_noise: float = 1e-3,
    rate_noise: float = 2e-3,
    latency: float = 0.0,
) -> IdentifyRun:
    """Run `OnlineIdentifier` over a state log's window.

    Parameters
    ----------
    log
        ``log.csv`` columns (`description.state_log`): t, q, qdot of every joint.
    params
        The controller's model.
    measured : (N, 6), optional
        The IMU's roll, pitch, yaw and rates per row, as the controller read them
        (`hil.desk.simulate.ClosedLoopRun.measured`); the log's own q and qdot otherwise.
    t_from, t_to
        The window [s] (default: all of it).
    checkpoints
        Times [s] at which to keep the estimate as well.
    attitude_noise, rate_noise
        The IMU's noise figures [rad], [rad/s].
    latency
        The IMU's latency [s], matched by delaying the encoders.

    Raises
    ------
    UsageError
        The window is too short, or the samples are not in time order.
    """
    import numpy as np

    from controller.dynamics import PlatformDynamics
    from controller.identification import OnlineIdentifier, other_com
    from description.names import QM
    from description.state_log import Q_COLUMNS, QDOT_COLUMNS

    t = np.asarray(log.t, dtype=float)
    inside, lo, hi, n = _window(t, t_from, t_to)
    tt = t[inside]
    steps = np.diff(tt)
    if not np.all(steps > 0):
        raise UsageError("the samples are not in time order")
    dt = float(np.median(steps))
    q = log.stack(Q_COLUMNS)[inside]
    qd = log.stack(QDOT_COLUMNS)[inside]
    if measured is not None:
        meas = np.asarray(measured, dtype=float)[inside]
        q[:, :3], qd[:, :3] = meas[:, :3], meas[:, 3:]
    dyn = PlatformDynamics(params)
    qm_ref, model = _operating_point(dyn, q[-1])
    ident = OnlineIdentifier(
        model,
        dt,
        attitude_noise=attitude_noise,
        rate_noise=rate_noise,
        delay_samples=max(0, round(latency / dt)),
    )
    qm_ddot = np.gradient(qd[:, QM], tt, axis=0)
    e = q[:, QM] - qm_ref
    marks = sorted(c for c in checkpoints if lo <= c <= hi)
    kept: dict[float, Identified] = {}
    for k in range(n):
        w, w_dot = other_com(dyn, q[k], qd[k], qm_ref)
        ident.update(q[k, :2], qd[k, :2], e[k], qd[k, QM], qm_ddot[k], w, w_dot)
        while marks and tt[k] + 0.5 * dt >= marks[0]:
            kept[marks.pop(0)] = ident.estimate()
    return IdentifyRun(ident.estimate(), kept, model, float(tt[0]), float(tt[-1]), n, dt)


def _window(
    t: NDArray[np.float64], t_from: float | None, t_to: float | None
) -> tuple[NDArray[np.bool_], float, float, int]:
    """The samples of ``[t_from, t_to]`` (default: all of `t`): (mask, lo, hi, count).

    Parameters
    ----------
    t : (N,)
        The log's sample times [s].
    t_from, t_to
        The window's ends [s]; None: the log's first and last sample.

    Raises
    ------
    UsageError
        Fewer than `MIN_SAMPLES` samples, or a span under `MIN_DURATION` [s], in the window.
    """
    import numpy as np

    lo = float(t[0]) if t_from is None else t_from
    hi = float(t[-1]) if t_to is None else t_to
    inside = (t >= lo) & (t <= hi)
    n = int(np.count_nonzero(inside))
    if n < MIN_SAMPLES or (n and float(t[inside][-1] - t[inside][0]) < MIN_DURATION):
        span = float(t[inside][-1] - t[inside][0]) if n else 0.0
        raise UsageError(
            f"too short to identify: {n} samples over {span:.1f} s in [{lo:g}, {hi:g}] s "
            f"(at least {MIN_SAMPLES} samples over {MIN_DURATION:g} s)"
        )
    return inside, lo, hi, n


def _operating_point(
    dyn: PlatformDynamics, q_end: NDArray[np.float64]
) -> tuple[NDArray[np.float64], PendulumModel]:
    """The masses' reference (2,) [m] and the linear model at the window's last pose.

    Parameters
    ----------
    dyn
        The controller's model.
    q_end : (NQ,)
        The joint positions of the window's last sample [rad, m].

    Raises
    ------
    UsageError
        The model has no balancing point for the arm pose.
    """
    from controller.equilibrium import balancing_mass_position, equilibrium_state
    from controller.errors import ControllerError
    from controller.identification import PendulumModel
    from description.names import QR, YAW

    qr_end = q_end[QR]
    gamma_end = float(q_end[YAW])
    try:
        qm_ref = balancing_mass_position(dyn, qr_end, gamma_end)
    except ControllerError as exc:
        raise UsageError(f"no balancing point for the recording's arm pose: {exc}") from None
    model = PendulumModel.from_dynamics(dyn, equilibrium_state(qm_ref, qr_end, gamma_end))
    return qm_ref, model


def _load(path: Path) -> tuple[StateLog, dict[str, Any] | None]:
    """The state log of `path` and the recording's configuration (None for a CSV)."""
    from hil.operator.recording import is_mcap, read_recording
    from hil.telemetry.errors import TelemetryError

    if not path.is_file():
        raise UsageError(f"{path}: no such file")
    if is_mcap(path):
        try:
            rec = read_recording(path)
        except TelemetryError as exc:
            raise UsageError(str(exc)) from None
        if not rec.states:
            raise UsageError(f"{path}: the recording holds no state messages")
        return rec.state_log(), rec.config
    from description.state_log import read_state_log

    try:
        return read_state_log(path), None
    except UnicodeDecodeError:
        raise UsageError(f"{path}: neither an MCAP recording nor a CSV state log") from None
    except ValueError as exc:
        raise UsageError(f"{path}: not a state log ({exc})") from None


def model_table(run: IdentifyRun, params: SystemParams, source: str) -> list[str]:
    """The ``[model]`` TOML lines for `run`, with each estimate's 1-sigma as a comment."""
    est, m = run.estimate, run.model
    lines = [
        f"# hil identify {source}: t = {run.t_from:.2f} .. {run.t_to:.2f} s, {run.samples} "
        f"samples at {run.sample_period * 1e3:.1f} ms, {est.excited} of them excited",
        f"# residual ratio {est.residual_ratio:.2f} (1 when the IMU noise figures are right; "
        "the sigmas below are scaled by it when above)",
        "[model]",
        f"wire_length = {est.wire_length:.4f}  # 1-sigma {est.wire_length_sigma:.4f} m "
        f"(model {params.wire_length:g}); CoM depth x {est.com_depth[0]:.4f} +- "
        f"{est.com_depth_sigma[0]:.4f}, y {est.com_depth[1]:.4f} +- {est.com_depth_sigma[1]:.4f} m "
        f"(model {m.com_depth[0]:.4f})",
    ]
    for ax, key in enumerate(("mass_x", "mass_y")):
        lines.append(
            f"{key} = {est.masses[ax]:.4f}  # 1-sigma {est.masses_sigma[ax]:.4f} kg (model "
            f"{m.masses[ax]:g}), from its share of the CoM S = {est.mass_share[ax]:.5f} +- "
            f"{est.mass_share_sigma[ax]:.5f} m/m (model {m.mass_share[ax]:.5f}), the rest of "
            "the mass as modelled"
        )
    c, cs = est.offset * 1e3, est.offset_sigma * 1e3
    lines.append(
        f"# CoM offset c = [{c[0]:.2f}, {c[1]:.2f}] +- [{cs[0]:.2f}, {cs[1]:.2f}] mm at the IMU's "
        "level, masses at the model's balancing point: no single key (arm masses, rail heights, "
        "an IMU bias); the robust law's balance estimator finds it in flight"
    )
    return lines


def _finite(value: str, name: str, positive: bool = False) -> float:
    try:
        v = float(value)
    except ValueError:
        raise UsageError(f"{name} must be a number, got {value[:40]!r}") from None
    if not math.isfinite(v) or (positive and v <= 0) or (not positive and v < 0):
        raise UsageError(f"{name} must be {'positive' if positive else '>= 0'}, got {value[:40]!r}")
    return v


def cmd_identify(args: argparse.Namespace) -> int:
    """Run `hil identify` (`register`)."""
    from hil.config import config_from_mapping, load_config

    path = Path(args.file)
    t_from = None if args.t_from is None else _finite(args.t_from, "--from")
    t_to = None if args.t_to is None else _finite(args.t_to, "--to")
    if t_from is not None and t_to is not None and t_to <= t_from:
        raise UsageError(f"--to ({t_to:g} s) must be after --from ({t_from:g} s)")
    noise = _finite(args.attitude_noise, "--attitude-noise", positive=True)
    rate = _finite(args.rate_noise, "--rate-noise", positive=True)
    latency = _finite(args.latency, "--latency")
    log, recorded = _load(path)
    if args.config:
        params = load_config(args.config).model
    elif recorded:
        params = config_from_mapping(recorded).model
    else:
        params = load_config(None).model
    run = identify_log(
        log,
        params,
        t_from=t_from,
        t_to=t_to,
        attitude_noise=noise,
        rate_noise=rate,
        latency=latency,
    )
    print("\n".join(model_table(run, params, path.name)))
    return 0


def register(sub: Any) -> None:
    """Add `hil identify` to the subcommands."""
    p = sub.add_parser("identify", help=HELP)
    p.add_argument("file", metavar="FILE", help="an MCAP recording (hil record) or a state log CSV")
    p.add_argument("--from", dest="t_from", metavar="S", help="start of the window [s]")
    p.add_argument("--to", dest="t_to", metavar="S", help="end of the window [s]")
    p.add_argument(
        "--attitude-noise", default="1e-3", metavar="RAD", help="IMU attitude noise, 1-sigma (1e-3)"
    )
    p.add_argument(
        "--rate-noise", default="2e-3", metavar="RAD_S", help="IMU gyro noise, 1-sigma (2e-3)"
    )
    p.add_argument("--latency", default="0", metavar="S", help="IMU latency [s] (0)")
    p.add_argument("--config", metavar="FILE", help="TOML configuration whose [model] is the prior")
    p.set_defaults(func=cmd_identify)
