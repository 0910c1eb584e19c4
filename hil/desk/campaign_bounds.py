"""The uncertainty set of ``hil campaign``: bounds, their TOML table, one run's seeded plant.

Every run's plant is the configuration's plant (``cfg.plant_model``, i.e. ``[model]`` with
``[model.plant]`` applied) with its parameters and its IMU drawn uniformly within the bounds.
The controller keeps ``[model]``. Three kinds of bound, each a range ``[lo, hi]``:

- *factors* multiply the plant's value: ``arm_link_masses`` (each of the seven links draws its
  own factor, so the arm's mass and its centre of mass both change), ``mass_x``, ``mass_y``,
  ``platform_mass``, ``wire_length``;
- *offsets* add to it [m]: ``rail_height_x``, ``rail_height_y``, ``arm_mount_depth``;
- *IMU values* replace ``[plant]``'s: ``imu_noise_rad`` [rad], ``imu_rate_noise_rad_s``
  [rad/s], ``imu_bias_rad`` [rad] (each of roll, pitch, yaw draws its own bias) and
  ``imu_latency_s`` [s]; each run's ``imu_seed`` is drawn too. A zero-width range ``[v, v]``
  fixes a value.

The defaults are the project's campaign: +-10 % on the masses and the wire, +-1 cm on the rail
heights and the arm mount, IMU noise in [0, 1] mrad, bias in [-2, 2] mrad per axis, latency in
[0, 20] ms, plus gyro noise in [0, 1] mrad/s (a real IMU has both, so the campaign draws both).

Run ``index`` of a campaign with ``seed`` draws from ``numpy.random.SeedSequence([seed,
index])``, always the same number of uniforms in the same order, so a run is reproducible from
(seed, index) alone, whatever the number of runs, the order they ran in or the other bounds.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from msgspec.structs import replace

from description.errors import DescriptionError
from description.params import N_ARM
from hil.config import Config
from hil.errors import ConfigError

Range = tuple[float, float]

FACTOR_KEYS = ("arm_link_masses", "mass_x", "mass_y", "platform_mass", "wire_length")
#: IMU settings that cannot be negative.
NON_NEGATIVE_KEYS = ("imu_noise_rad", "imu_rate_noise_rad_s", "imu_latency_s")


@dataclass(frozen=True)
class CampaignBounds:
    """The ranges ``(lo, hi)`` of one campaign (meaning and units in the module notes)."""

    arm_link_masses: Range = (0.9, 1.1)
    mass_x: Range = (0.9, 1.1)
    mass_y: Range = (0.9, 1.1)
    platform_mass: Range = (0.9, 1.1)
    wire_length: Range = (0.9, 1.1)
    rail_height_x: Range = (-0.01, 0.01)
    rail_height_y: Range = (-0.01, 0.01)
    arm_mount_depth: Range = (-0.01, 0.01)
    imu_noise_rad: Range = (0.0, 1e-3)
    imu_rate_noise_rad_s: Range = (0.0, 1e-3)
    imu_bias_rad: Range = (-2e-3, 2e-3)
    imu_latency_s: Range = (0.0, 0.02)

    def as_dict(self) -> dict[str, Range]:
        """``{key: (lo, hi)}`` in declaration order."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def bounds_from_mapping(data: Mapping[str, Any], where: str = "campaign") -> CampaignBounds:
    """Validate a ``[campaign]`` table (keys of `CampaignBounds`, each ``[lo, hi]``).

    Raises
    ------
    ConfigError
        Naming ``campaign.key`` for an unknown key, a value that is not two finite numbers with
        lo <= hi, a factor that is not positive, or a negative noise or latency.
    """
    known = {f.name for f in fields(CampaignBounds)}
    values: dict[str, Range] = {}
    for key, value in data.items():
        name = f"{where}.{key}"
        if key not in known:
            raise ConfigError(f"{name}: unknown key (takes {', '.join(sorted(known))})")
        if (
            not isinstance(value, list | tuple)
            or len(value) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
            or not all(math.isfinite(v) for v in value)
        ):
            raise ConfigError(
                f"{name} must be a range [lo, hi] of two finite numbers, got {value!r}"
            )
        lo, hi = float(value[0]), float(value[1])
        if lo > hi:
            raise ConfigError(f"{name}: lo {lo:g} is above hi {hi:g}")
        if key in FACTOR_KEYS and lo <= 0:
            raise ConfigError(f"{name} is a factor and must be positive, got {lo:g}")
        if key in NON_NEGATIVE_KEYS and lo < 0:
            raise ConfigError(f"{name} must be >= 0, got {lo:g}")
        values[key] = (lo, hi)
    return CampaignBounds(**values)


def load_bounds(path: str | Path | None) -> CampaignBounds:
    """The bounds of the ``[campaign]`` table of TOML file `path`; the defaults when None."""
    if path is None:
        return CampaignBounds()
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read bounds {p}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    try:
        for key in data:
            if key != "campaign":
                raise ConfigError(f"{key}: unknown section (a bounds file has only [campaign])")
        table = data.get("campaign", {})
        if not isinstance(table, Mapping):
            raise ConfigError("campaign must be a table")
        return bounds_from_mapping(table)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


# ---- one run's plant -------------------------------------------------------------------------

#: Uniform draws per run, in this order (fixed, so (seed, index) alone decides a run).
DRAW_ORDER: tuple[tuple[str, int], ...] = (
    ("arm_link_masses", N_ARM),
    ("mass_x", 1),
    ("mass_y", 1),
    ("platform_mass", 1),
    ("wire_length", 1),
    ("rail_height_x", 1),
    ("rail_height_y", 1),
    ("arm_mount_depth", 1),
    ("imu_noise_rad", 1),
    ("imu_rate_noise_rad_s", 1),
    ("imu_bias_rad", 3),
    ("imu_latency_s", 1),
)


@dataclass(frozen=True)
class PlantDraw:
    """The draws of one run: factors, offsets and IMU values (module notes), per key.

    Attributes
    ----------
    seed, index
        Where the draw comes from (``SeedSequence([seed, index])``).
    values
        Per key of `CampaignBounds`, the drawn values: 7 for ``arm_link_masses``, 3 for
        ``imu_bias_rad``, 1 otherwise.
    imu_seed
        The run's IMU noise seed.
    """

    seed: int
    index: int
    values: Mapping[str, tuple[float, ...]]
    imu_seed: int


def draw_plant(bounds: CampaignBounds, seed: int, index: int) -> PlantDraw:
    """The draw of run `index` of a campaign with `seed` (uniform within `bounds`)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    ranges = bounds.as_dict()
    values: dict[str, tuple[float, ...]] = {}
    for key, count in DRAW_ORDER:
        lo, hi = ranges[key]
        u = rng.random(count)
        values[key] = tuple(float(lo + (hi - lo) * x) for x in u)
    return PlantDraw(seed, index, values, int(rng.integers(0, 2**31 - 1)))


def run_config(base: Config, draw: PlantDraw) -> Config:
    """`base` with its plant and IMU replaced by `draw` (the controller's model unchanged).

    Raises
    ------
    ConfigError
        If the drawn plant is not a valid system (e.g. a negative arm mount depth).
    """
    p, v = base.plant_model, draw.values
    try:
        plant_model = replace(
            p,
            arm_link_masses=tuple(
                m * f for m, f in zip(p.arm_link_masses, v["arm_link_masses"], strict=True)
            ),
            mass_x=p.mass_x * v["mass_x"][0],
            mass_y=p.mass_y * v["mass_y"][0],
            platform_mass=p.platform_mass * v["platform_mass"][0],
            wire_length=p.wire_length * v["wire_length"][0],
            rail_height_x=p.rail_height_x + v["rail_height_x"][0],
            rail_height_y=p.rail_height_y + v["rail_height_y"][0],
            arm_mount_depth=p.arm_mount_depth + v["arm_mount_depth"][0],
        )
    except DescriptionError as exc:
        raise ConfigError(f"campaign run {draw.index}: {exc}") from None
    bias = v["imu_bias_rad"]
    plant = replace(
        base.plant,
        imu_noise_rad=v["imu_noise_rad"][0],
        imu_rate_noise_rad_s=v["imu_rate_noise_rad_s"][0],
        imu_bias_rad=(bias[0], bias[1], bias[2]),
        imu_latency_s=v["imu_latency_s"][0],
        imu_seed=draw.imu_seed,
    )
    return replace(base, plant_model=plant_model, plant=plant)


def check_bounds(base: Config, bounds: CampaignBounds) -> None:
    """Raise `ConfigError` unless both corners of `bounds` give a valid plant for `base`."""
    for corner in (0, 1):
        values = {key: (bounds.as_dict()[key][corner],) * count for key, count in DRAW_ORDER}
        try:
            run_config(base, PlantDraw(0, -1, values, 0))
        except ConfigError as exc:
            side = "lower" if corner == 0 else "upper"
            msg = str(exc).replace("campaign run -1: ", "")
            raise ConfigError(f"campaign bounds: at their {side} ends, {msg}") from None
