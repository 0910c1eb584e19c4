"""One run of ``hil campaign``: draw the plant, run the offline closed loop in memory, judge it.

`run_one` is what a worker executes (a process of the local pool or a Dask worker): it needs
only picklable arguments and returns one result row, a flat ``{column: value}`` dict whose
columns are `COLUMNS` (values are numbers, booleans, strings, or None where there is no value,
e.g. the settling time of a run that ends unsettled). It writes no file.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.dynamics import PlatformDynamics
from controller.equilibrium import balancing_mass_position
from controller.errors import EquilibriumError
from description.params import N_ARM
from hil.config import Config
from hil.desk.analysis import Judgement, SettleLimits, judge, level_tilt
from hil.desk.campaign_bounds import CampaignBounds, draw_plant, run_config
from hil.desk.simulate import ClosedLoopRun, Scenario, run_closed_loop

Row = dict[str, Any]

#: The drawn scalar parameters of the plant (`SystemParams` fields) [kg, m].
PLANT_KEYS = (
    "mass_x",
    "mass_y",
    "platform_mass",
    "wire_length",
    "rail_height_x",
    "rail_height_y",
    "arm_mount_depth",
)
#: The sampled plant and IMU of a run, in CSV order (values of the plant, SI units).
PARAM_COLUMNS: tuple[str, ...] = (
    "index",
    "seed",
    *(f"arm_mass_{i}" for i in range(1, N_ARM + 1)),
    *PLANT_KEYS,
    "imu_noise_rad",
    "imu_rate_noise_rad_s",
    "imu_bias_roll",
    "imu_bias_pitch",
    "imu_bias_yaw",
    "imu_latency_s",
    "imu_seed",
)
#: What the run gave (hil.desk.analysis.judge; "final" = the last 10 s), in CSV order.
RESULT_COLUMNS: tuple[str, ...] = (
    "settled",
    "settling_time",
    "unstable",
    "unstable_reason",
    "end_stop",
    "qm_peak_x",
    "qm_peak_y",
    "mass_force_peak",
    "yaw_torque_peak",
    "arm_torque_peak",
    "final_tilt",
    "final_xc",
    "final_qm_err",
    "final_gamma_err",
    "final_qr_err",
    "qm_star_true_x",
    "qm_star_true_y",
    "controller_saturations",
    "plant_saturations",
    "error",
)
COLUMNS: tuple[str, ...] = (*PARAM_COLUMNS, *RESULT_COLUMNS)


def _num(x: float) -> float | None:
    """A finite float, or None."""
    v = float(x)
    return v if np.isfinite(v) else None


def true_balancing_point(
    cfg: Config, qr_des: NDArray[np.float64], gamma_des: float
) -> NDArray[np.float64]:
    """q_m* (2,) [m] of the TRUE plant ``cfg.plant_model``; NaN when it lies off the rails."""
    try:
        return balancing_mass_position(PlatformDynamics(cfg.plant_model), qr_des, gamma_des)
    except EquilibriumError:
        return np.full(2, np.nan)


def _params(cfg: Config, seed: int, index: int) -> Row:
    m, p = cfg.plant_model, cfg.plant
    row: Row = {"index": index, "seed": seed}
    row.update({f"arm_mass_{i}": v for i, v in enumerate(m.arm_link_masses, start=1)})
    for key in PLANT_KEYS:
        row[key] = float(getattr(m, key))
    row["imu_noise_rad"] = p.imu_noise_rad
    row["imu_rate_noise_rad_s"] = p.imu_rate_noise_rad_s
    row["imu_bias_roll"], row["imu_bias_pitch"], row["imu_bias_yaw"] = p.imu_bias_rad
    row["imu_latency_s"] = p.imu_latency_s
    row["imu_seed"] = p.imu_seed
    return row


def _results(j: Judgement, run: ClosedLoopRun, qm_true: NDArray[np.float64]) -> Row:
    peak = j.actuator_peak
    return {
        "settled": j.settled,
        "settling_time": j.settling_time,
        "unstable": j.unstable,
        "unstable_reason": j.unstable_reason,
        "end_stop": j.end_stop,
        "qm_peak_x": _num(j.qm_peak[0]),
        "qm_peak_y": _num(j.qm_peak[1]),
        "mass_force_peak": _num(peak[1:3].max()),
        "yaw_torque_peak": _num(peak[0]),
        "arm_torque_peak": _num(peak[3:].max()),
        "final_tilt": _num(j.final_tilt.max()),
        "final_xc": _num(j.final_xc),
        "final_qm_err": _num(j.final_qm_err.max()),
        "final_gamma_err": _num(j.final_gamma_err),
        "final_qr_err": _num(j.final_qr_err),
        "qm_star_true_x": _num(qm_true[0]),
        "qm_star_true_y": _num(qm_true[1]),
        "controller_saturations": run.controller_saturations,
        "plant_saturations": run.plant_saturations,
        "error": "",
    }


def run_one(
    base: Config, law: str, scenario: Scenario, bounds: CampaignBounds, seed: int, index: int
) -> Row:
    """Run `index` of the campaign `seed`: its plant drawn within `bounds`, `law` on `scenario`.

    A run that raises is a finding, not a crash of the campaign: its row has the exception in
    ``error``, ``settled`` false and no other results.
    """
    cfg = run_config(base, draw_plant(bounds, seed, index))
    row = _params(cfg, seed, index)
    qr = np.asarray(scenario.qr_des, dtype=float)
    qm_true = true_balancing_point(cfg, qr, scenario.gamma_des)
    try:
        run = run_closed_loop(cfg, law, scenario)
    except Exception as exc:  # the run's own failure is what the campaign reports
        row.update({c: None for c in RESULT_COLUMNS})
        row.update(settled=False, error=" ".join(f"{type(exc).__name__}: {exc}".split()))
        return row
    limits = SettleLimits(
        qm_star_true=qm_true,
        rail_travel=run.rail_travel,
        actuator_limits=run.actuator_limits,
        level_tilt=level_tilt(cfg.plant.imu_bias_rad, scenario.gamma_des),
    )
    row.update(_results(judge(run.log, run.targets, limits, run.divergence_warnings), run, qm_true))
    return row
